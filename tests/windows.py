"""Real windows for the tests: a private Xvfb display, a scene run in a subprocess with ``--log``
(its per-frame stats, flushed every frame) and driven by xdotool, and waits that hold at any frame
rate (:meth:`Window.wait_for`, :meth:`Window.wait_ticks`). conftest.py's ``display`` fixture gives
each test module a :class:`Display` with the conditions of ``--window-particles`` and
``--window-delta``.
"""
import contextlib
import csv
import os
import select
import subprocess
import sys
import time

import pytest

from helpers import ticks_between

W, H = 400, 300  # window size in pixels
#: The frames a window's scene runs at most (``--frames``): only a bound on a scene a failed test left
#: running (every test quits its window), so far more than a test waits for at any frame rate: at
#: 2,000 frames/s, on a machine far faster than the 2-core VM, 100 s.
MAX_FRAMES = 200_000
#: How long a window's first frames may take: start-up and the first kernels' compiles (on a cold
#: Taichi cache the 3-D scenes took tens of seconds on the 2-core VM).
START_TIMEOUT = 180


class Display:
    """An X display (``name``, e.g. ":3") and the conditions its windows run in (conftest.py's
    ``--window-particles`` and ``--window-delta``: None, the test's own)."""

    def __init__(self, name: str, particles: int | None, delta: float | None):
        self.name, self.particles, self.delta = name, particles, delta


@contextlib.contextmanager
def xvfb():
    """A private Xvfb display (its name, e.g. ":3"). Xvfb picks a free display number itself and
    writes it to a pipe (``-displayfd``), so parallel test workers never race for the same one."""
    read_end, write_end = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(write_end), "-screen", "0", "1600x1000x24", "-nolisten", "tcp"],
                            pass_fds=(write_end,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write_end)
    number = b""
    deadline = time.time() + 10
    with os.fdopen(read_end, "rb", buffering=0) as pipe:
        while not number.endswith(b"\n") and time.time() < deadline and proc.poll() is None:
            if select.select([pipe], [], [], 0.2)[0]:
                chunk = pipe.read(16)
                if not chunk:
                    break
                number += chunk
    if not number.strip().isdigit():
        proc.kill()
        pytest.fail(f"Xvfb did not start (exit status {proc.poll()})")
    try:
        yield f":{int(number)}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


class Window:
    """A scene running in a real window of ``size`` pixels, with its stats log and its X window id.
    The display's conditions apply: its particle count replaces the test's ``--particles`` unless
    ``count`` (the count is what the test is about), its tick length is added unless the test gives
    one."""

    def __init__(self, display: Display, tmp_path, scene, *argv, count: bool = False, size: tuple = (W, H)):
        self.env = dict(os.environ, DISPLAY=display.name, PYTHONPATH=os.getcwd())
        self.env.pop("TQ_RENDERER", None)
        self.log = tmp_path / f"{scene}.csv"
        self.output = tmp_path / f"{scene}.out"
        argv = list(argv)
        if display.particles is not None and "--particles" in argv and not count:
            argv[argv.index("--particles") + 1] = str(display.particles)
        if display.delta is not None and "--delta" not in argv:
            argv += ["--delta", repr(display.delta)]
        self.proc = subprocess.Popen([sys.executable, "-m", f"scenes.{scene}", "--size", f"{size[0]}x{size[1]}",
                                      "--log", str(self.log), "--frames", str(MAX_FRAMES), "--out", str(tmp_path), *argv],
                                     env=self.env, stdout=open(self.output, "w"), stderr=subprocess.STDOUT)
        self.wait_rows(3, timeout=START_TIMEOUT)
        found = self.xdotool("search", "--name", scene.capitalize() if scene != "springs" else "Spring")
        self.id = found.split()[0]

    def xdotool(self, *args) -> str:
        return subprocess.run(["xdotool", *args], env=self.env, capture_output=True, text=True,
                              timeout=20).stdout

    def rows(self) -> list:
        with open(self.log) as fh:
            return list(csv.DictReader(fh))

    def wait_rows(self, n: int, timeout: float = 60) -> list:
        deadline = time.time() + timeout
        while time.time() < deadline:
            if self.proc.poll() is not None:
                pytest.fail(f"the scene exited early:\n{self.output.read_text()}")
            if self.log.exists():
                rows = self.rows()
                if len(rows) >= n:
                    return rows
            time.sleep(0.1)
        pytest.fail(f"no {n} frames within {timeout} s:\n{self.output.read_text()}")

    def settle(self, frames: int = 5, seconds: float = 0.1) -> dict:
        """The last stats row after at least ``frames`` more frames and ``seconds`` (frames may come
        far faster than X delivers xdotool's events: a few frames alone may be a few ms)."""
        start = time.time()
        rows = self.wait_rows(len(self.rows()) + frames)
        time.sleep(max(0.0, start + seconds - time.time()))
        return self.wait_rows(len(rows) + 1)[-1]

    def wait_for(self, what: str, check, timeout: float = 30) -> list:
        """The rows from now on up to the first for which ``check(row)`` holds, waiting for it at
        any frame rate (the frames a key or a move takes to show depend on the machine)."""
        start = len(self.rows())
        deadline = time.time() + timeout
        while time.time() < deadline:
            rows = self.wait_rows(start + 1, timeout=max(1.0, deadline - time.time()))[start:]
            for k, row in enumerate(rows):
                if check(row):
                    return rows[:k + 1]
            time.sleep(0.05)
        pytest.fail(f"not within {timeout} s: {what}; the last row: {self.rows()[-1]}")

    def wait_ticks(self, ticks: int, timeout: float = 60) -> list:
        """The rows from now on until the world has run at least ``ticks`` more ticks (however many
        frames that takes: frames may have none, one or a dozen)."""
        first = self.settle(1)
        return self.wait_for(f"{ticks} ticks", lambda row: ticks_between(first, row) >= ticks, timeout)

    def move(self, x: int, y: int) -> None:
        self.xdotool("mousemove", "--window", self.id, str(x), str(y))

    def click(self, button: int) -> None:
        self.xdotool("click", "--window", self.id, str(button))

    def key(self, name: str) -> None:
        self.xdotool("key", "--window", self.id, name)

    def quit(self) -> int:
        self.key("Escape")
        try:
            return self.proc.wait(timeout=30)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()


def renderer_or_skip(win: Window, renderer: str) -> None:
    out = win.output.read_text()
    if renderer == "ggui" and "GGUI unavailable" in out:
        win.quit()
        pytest.skip("GGUI needs Vulkan (apt-get install mesa-vulkan-drivers)")


def world_xy(px: int, py: int, row: dict, size=(W, H)) -> tuple:
    """Window pixel (from the top-left) -> world coordinates of the view a stats row logged."""
    x0, y0, w, h = (float(row[k]) for k in ("view_x0", "view_y0", "view_w", "view_h"))
    return x0 + px / size[0] * w, y0 + (1 - py / size[1]) * h


def window_gone(win) -> bool:
    return not subprocess.run(["xdotool", "search", "--pid", str(win.proc.pid)], env=win.env,
                              capture_output=True, text=True).stdout.split()


def esc_times(win) -> tuple:
    """Press esc; (seconds until the window is gone, until the process ended)."""
    win.key("Escape")  # (xdotool's own start-up is not counted: the key is in once it returns)
    start = time.perf_counter()
    gone = None
    while win.proc.poll() is None and time.perf_counter() - start < 20:
        if gone is None and window_gone(win):
            gone = time.perf_counter() - start
        time.sleep(0.01)
    return gone, time.perf_counter() - start


def press(win, x, y) -> dict:
    """Press the left button at (x, y) and return the row after it (the button still down)."""
    win.move(x, y)
    win.xdotool("mousedown", "--window", win.id, "1")
    return win.settle(3)


def release(win) -> dict:
    win.xdotool("mouseup", "--window", win.id, "1")
    return win.settle(3)
