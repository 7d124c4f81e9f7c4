"""Real windows under Xvfb, driven by xdotool: the scene runs in a subprocess with ``--log`` (its
per-frame stats, flushed every frame) and the test checks that mouse and keys changed the world:
the pointer charge flips with the buttons and follows the pointer, the fountain emits where the
pointer is and g switches gravity off. GGUI needs Vulkan (software Vulkan in CI); the same test
runs the ti.GUI fallback window (forced with --renderer fallback), which needs only X11.
"""
import csv
import re
import os
import shutil
import subprocess
import sys
import time

import pytest

pytestmark = [pytest.mark.gui,
              pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")),
                                 reason="needs Xvfb and xdotool (apt-get install xvfb xdotool)")]

W, H = 400, 300  # window size in pixels


@pytest.fixture(scope="module")
def display():
    """A private Xvfb display for this module."""
    for number in range(97, 120):
        if not os.path.exists(f"/tmp/.X11-unix/X{number}") and not os.path.exists(f"/tmp/.X{number}-lock"):
            break
    proc = subprocess.Popen(["Xvfb", f":{number}", "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 10
    while not os.path.exists(f"/tmp/.X11-unix/X{number}"):
        if proc.poll() is not None or time.time() > deadline:
            pytest.skip("Xvfb did not start")
        time.sleep(0.1)
    yield f":{number}"
    proc.terminate()
    proc.wait(timeout=10)


class Window:
    """A scene running in a real window, with its stats log and its X window id."""

    def __init__(self, display, tmp_path, scene, *argv):
        self.env = dict(os.environ, DISPLAY=display, PYTHONPATH=os.getcwd())
        self.env.pop("TQ_RENDERER", None)
        self.log = tmp_path / f"{scene}.csv"
        self.output = tmp_path / f"{scene}.out"
        self.proc = subprocess.Popen([sys.executable, "-m", f"scenes.{scene}", "--size", f"{W}x{H}",
                                      "--log", str(self.log), "--frames", "20000", "--out", str(tmp_path), *argv],
                                     env=self.env, stdout=open(self.output, "w"), stderr=subprocess.STDOUT)
        self.wait_rows(3, timeout=120)
        found = self.xdotool("search", "--name", scene.capitalize() if scene != "springs" else "Spring")
        self.id = found.split()[0]

    def xdotool(self, *args) -> str:
        return subprocess.run(["xdotool", *args], env=self.env, capture_output=True, text=True,
                              timeout=20).stdout

    def rows(self) -> list:
        with open(self.log) as fh:
            return list(csv.DictReader(fh))

    def wait_rows(self, n: int, timeout: float = 30) -> list:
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

    def settle(self, frames: int = 5) -> dict:
        """The last stats row after at least ``frames`` more frames."""
        return self.wait_rows(len(self.rows()) + frames)[-1]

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


def world_xy(px: int, py: int, center, height) -> tuple:
    """Window pixel (from the top-left) -> world coordinates of a scene's view."""
    width = height * W / H
    return center[0] - width / 2 + px / W * width, center[1] - height / 2 + (1 - py / H) * height


@pytest.mark.parametrize("renderer", ["ggui", "fallback"])
def test_charges_pointer_charge_flips_with_the_mouse(display, tmp_path, renderer):
    from scenes.charges import Charges

    win = Window(display, tmp_path, "charges", "--particles", "100", "--renderer", renderer, "--no-hud")
    renderer_or_skip(win, renderer)
    try:
        win.move(300, 220)
        row = win.settle()
        x, y = world_xy(300, 220, Charges.view_center, Charges.view_height)
        assert float(row["pointer_x"]) == pytest.approx(x, abs=0.02)
        assert float(row["pointer_y"]) == pytest.approx(y, abs=0.02)
        assert float(row["pointer_charge"]) == 0.0
        win.click(3)  # right button: negative
        assert float(win.settle()["pointer_charge"]) == -Charges.default_pointer_charge
        win.click(1)  # left button: positive
        assert float(win.settle()["pointer_charge"]) == Charges.default_pointer_charge
        win.key("c")  # c uncharges (GGUI windows report letters, not digits)
        assert float(win.settle()["pointer_charge"]) == 0.0
        win.key("x")
        assert float(win.settle()["pointer_charge"]) == -Charges.default_pointer_charge
        win.key("space")  # pause: the clock stops
        paused = win.settle()
        assert paused["paused"] == "1" and win.settle()["time"] == paused["time"]
    finally:
        assert win.quit() == 0


def test_fountain_emits_at_the_pointer(display, tmp_path):
    from scenes.fountain import Fountain

    win = Window(display, tmp_path, "fountain", "--particles", "4000", "--no-hud")  # the panel covers 400x300
    renderer_or_skip(win, "ggui")
    try:
        for px, py in ((100, 200), (320, 150)):
            win.move(px, py)
            win.settle(3)
            row = win.settle()
            x, y = world_xy(px, py, Fountain.view_center, Fountain.view_height)
            # the particles emitted in that frame are, in the world, at the pointer (they flew <= 8 ticks)
            assert int(row["emitted_now"]) > 0
            assert float(row["emit_x"]) == pytest.approx(x, abs=0.4)
            assert float(row["emit_y"]) == pytest.approx(y, abs=0.4)
        assert win.settle()["gravity"] == "1"
        win.key("g")
        assert win.settle()["gravity"] == "0"
    finally:
        assert win.quit() == 0


def test_fountain_follows_simulated_time_when_the_tick_cap_binds(display, tmp_path):
    """0.2 ms ticks, at most 12 a frame: real time needs 417 frames/s, far more than 20,000 particles
    get here, so the cap drops time (slow motion); the emission still is rate x simulated seconds."""
    from scenes.fountain import Fountain

    win = Window(display, tmp_path, "fountain", "--particles", "20000", "--delta", "0.0002")
    renderer_or_skip(win, "ggui")
    try:
        rows = win.wait_rows(60)
        while sum(float(row["wall_ms"]) for row in rows[5:]) < 1600:  # > 1 s of frames: a full ratio window
            rows = win.settle(20) and win.rows()
    finally:
        assert win.quit() == 0
    # the HUD's slow-motion figure (also in the stats) is simulated time over wall time, last second
    window, back = 0.0, len(rows) - 1
    while window + float(rows[back]["wall_ms"]) / 1e3 <= 1.0:
        window += float(rows[back]["wall_ms"]) / 1e3
        back -= 1
    shown = (float(rows[-1]["time"]) - float(rows[back]["time"])) / window
    assert float(rows[-1]["sim_ratio"]) == pytest.approx(shown, rel=0.1)
    assert float(rows[-1]["sim_ratio"]) < 0.95 and float(rows[-1]["dropped_time"]) > 0
    rows = rows[5:]  # after the start-up frames
    simulated = float(rows[-2]["tick_time"]) - float(rows[0]["tick_time"])  # emission lags one frame
    wall = sum(float(row["wall_ms"]) for row in rows[1:]) / 1e3
    assert simulated < 0.9 * wall, "the tick cap did not bind: no slow motion to test"
    emitted = int(rows[-1]["emitted"]) - int(rows[1]["emitted"])
    assert emitted / simulated == pytest.approx(Fountain.default_rate, rel=0.1)


# -- every documented key works in the default (GGUI) window --------------------------------------
XDOTOOL = {"space": "space", "esc": "Escape", "up": "Up", "down": "Down", "left": "Left", "right": "Right",
           "[": "bracketleft", "]": "bracketright", "+": "plus", "-": "minus", ",": "comma", ".": "period"}


def documented_keys(scene_cls) -> list:
    """Every key the controls table (``--help``, README) documents, in order; mouse rows skipped."""
    from scenes.app import COMMON_CONTROLS

    keys = []
    for spec, _ in COMMON_CONTROLS + tuple(scene_cls.controls):
        for token in spec.split():
            token = token[:-1] if len(token) > 1 and token.endswith(",") else token
            if token in ("/", "or", "mouse", "LMB", "RMB", "MMB", "drag"):
                continue
            span = re.fullmatch(r"(\d)-(\d)", token)
            keys += [str(d) for d in range(int(span[1]), int(span[2]) + 1)] if span else [token]
    return keys


def flips(column):
    return lambda before, after: after[column] != before[column]


def scaled(column, factor):
    return lambda before, after: float(after[column]) == pytest.approx(float(before[column]) * factor, rel=1e-6)


def stepped(column, step):
    return lambda before, after: float(after[column]) == pytest.approx(float(before[column]) + step, abs=1e-6)


def effects(name: str) -> dict:
    """key -> check(row before, row after) of its documented effect; 'p' and 'esc' are checked apart."""
    import taichi_quantum as tq
    from scenes.charges import Charges

    common = {"space": flips("paused"), "r": lambda b, a: int(a["resets"]) == int(b["resets"]) + 1,
              "g": flips("gravity"), "i": flips("interpolated"), "h": flips("hud")}
    if name == "fountain":
        return common | {"down": scaled("rate", 1 / 1.5), "[": scaled("rate", 1 / 1.5), "up": scaled("rate", 1.5),
                         "]": scaled("rate", 1.5), "c": flips("colour")}
    damping = {"left": stepped("damping", -0.1), ",": stepped("damping", -0.1), "right": stepped("damping", 0.1),
               ".": stepped("damping", 0.1)}
    if name == "charges":
        s = Charges.default_pointer_charge
        charge = {k: (lambda q: lambda b, a: float(a["pointer_charge"]) == q)(q)
                  for k, q in (("z", s), ("+", s), ("x", -s), ("-", -s), ("c", 0.0), ("0", 0.0))}
        return common | charge | damping | {"w": flips("walls")}
    names = list(tq.INTEGRATORS)
    digits = {str(k + 1): (lambda n: lambda b, a: a["integrator"] == n)(n) for k, n in enumerate(names[:9])}
    return common | damping | digits | {
        "u": lambda b, a: int(a["resets"]) == int(b["resets"]) + 1 and a["stable"] == "1",
        "n": lambda b, a: a["integrator"] == names[(names.index(b["integrator"]) + 1) % len(names)],
        "b": lambda b, a: a["integrator"] == names[(names.index(b["integrator"]) - 1) % len(names)],
        "down": scaled("stiffness", 1 / 1.25), "[": scaled("stiffness", 1 / 1.25),
        "up": scaled("stiffness", 1.25), "]": scaled("stiffness", 1.25)}


@pytest.mark.parametrize("name", ["fountain", "charges", "springs"])
def test_every_documented_key_works_in_the_ggui_window(display, tmp_path, name):
    from scenes.catalog import SCENES

    keys = documented_keys(SCENES[name])
    checks = effects(name)
    assert set(keys) - {"p", "esc"} <= set(checks), "a documented key has no effect to check"
    win = Window(display, tmp_path, name, "--particles", "300" if name != "fountain" else "3000")
    renderer_or_skip(win, "ggui")
    try:
        for key in keys:
            if key == "esc":
                continue
            before = win.settle(2)
            if name == "charges" and key in "zx+-c0" and checks[key](before, before):
                win.key("x" if key in "z+c0" else "z")  # first a different charge, so the key must act
                before = win.settle(2)
            win.key(XDOTOOL.get(key, key))
            after = win.settle(3)
            if key == "p":
                assert any(f.name.startswith(f"{name}_screenshot_") for f in tmp_path.iterdir()), "p saved no PNG"
                assert after["notice"].startswith("screenshot saved: ") and str(tmp_path) in after["notice"]
            else:
                assert checks[key](before, after), f"key {key!r} had no effect: {before} -> {after}"
    finally:
        assert win.quit() == 0  # esc


def test_the_panel_stays_put_and_takes_its_own_clicks(display, tmp_path):
    """Springs at the default 800x600: a click on the panel is the widgets' (no particle grabbed),
    a dragged panel comes back where it was (hit-testing stays right), the scene takes the rest."""
    win = Window(display, tmp_path, "springs", "--size", "800x600")
    renderer_or_skip(win, "ggui")
    try:
        win.move(200, 150)  # on the panel's text
        win.xdotool("mousedown", "--window", win.id, "1")
        assert win.settle(3)["dragged"] == "-1"
        win.xdotool("mouseup", "--window", win.id, "1")
        win.move(150, 14)  # the panel's title bar: drag it to the middle of the window
        win.xdotool("mousedown", "--window", win.id, "1")
        win.settle(2)
        for x, y in ((250, 100), (400, 250), (500, 400)):
            win.move(x, y)
            win.settle(1)
        win.xdotool("mouseup", "--window", win.id, "1")
        win.settle(8)
        win.move(560, 450)  # where the dragged panel was let go: the scene's again
        win.xdotool("mousedown", "--window", win.id, "1")
        assert win.settle(3)["dragged"] != "-1", "the panel did not come back (or hit-testing is off)"
        win.xdotool("mouseup", "--window", win.id, "1")
        assert win.settle(3)["dragged"] == "-1"
        win.move(200, 150)  # and the panel is back at its place
        win.xdotool("mousedown", "--window", win.id, "1")
        assert win.settle(3)["dragged"] == "-1"
        win.xdotool("mouseup", "--window", win.id, "1")
        win.key("3")  # the first switch to midpoint compiles: the window says so first
        win.settle(5)
        notices = [row["notice"] for row in win.rows() if row["integrator"] == "midpoint"]
        assert notices[0].startswith("compiling midpoint") and notices[-1] == ""
    finally:
        assert win.quit() == 0


def test_a_resized_window_keeps_the_aspect_ratio(display, tmp_path):
    """After a resize the view widens with the window (round circles): the pointer maps to the
    world through the new aspect ratio."""
    from scenes.charges import Charges

    win = Window(display, tmp_path, "charges", "--particles", "100", "--no-hud")
    renderer_or_skip(win, "ggui")
    try:
        win.xdotool("windowsize", win.id, "600", "300")
        win.settle(5)
        win.move(450, 150)
        row = win.settle(5)
        width = Charges.view_height * 600 / 300  # the view's width follows the new window
        assert float(row["pointer_x"]) == pytest.approx(Charges.view_center[0] + (450 / 600 - 0.5) * width, abs=0.03)
        assert float(row["pointer_y"]) == pytest.approx(Charges.view_center[1], abs=0.03)
    finally:
        assert win.quit() == 0
