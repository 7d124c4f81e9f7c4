"""Real windows under Xvfb, driven by xdotool: the scene runs in a subprocess with ``--log`` (its
per-frame stats, flushed every frame) and the test checks that mouse and keys changed the world:
the pointer charge flips with the buttons and follows the pointer, the fountain emits where the
pointer is and g switches gravity off; the panels after a resize, a move and a collapse (their
pixels read back with ImageMagick's import), small windows, the all-frame mode's stability line,
esc within 0.5 s and the start-up's message. GGUI needs Vulkan (software Vulkan in CI); the same test
runs the ti.GUI fallback window (forced with --renderer fallback), which needs only X11.
"""
import math
import os
import re
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from PIL import Image

from helpers import frame_costs, rows_since, stalls, tick_length
from windows import Window, esc_times, press, release, renderer_or_skip, world_xy

pytestmark = [pytest.mark.gui,
              pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")),
                                 reason="needs Xvfb and xdotool (apt-get install xvfb xdotool)")]


@pytest.mark.parametrize("renderer", ["ggui", "fallback"])
def test_charges_pointer_charge_flips_with_the_mouse(display, tmp_path, renderer):
    from scenes.charges import Charges

    win = Window(display, tmp_path, "charges", "--particles", "100", "--renderer", renderer, "--no-hud")
    renderer_or_skip(win, renderer)
    try:
        x, y = world_xy(300, 220, win.rows()[-1])
        win.move(300, 220)
        row = win.wait_for("the pointer charge at the pointer", lambda r: rows_since([r], pointer_x=x, pointer_y=y))[-1]
        assert float(row["pointer_charge"]) == 0.0
        s = Charges.default_pointer_charge

        def charge(q):
            return lambda r: float(r["pointer_charge"]) == q

        win.click(3)  # right button: negative
        win.wait_for("a negative charge after the right button", charge(-s))
        win.click(1)  # left button: positive
        win.wait_for("a positive charge after the left button", charge(s))
        win.key("c")  # c uncharges (GGUI windows report letters, not digits)
        win.wait_for("no charge after c", charge(0.0))
        win.key("x")
        win.wait_for("a negative charge after x", charge(-s))
        win.key("space")  # pause: the clock stops
        paused = win.wait_for("paused after space", lambda r: r["paused"] == "1")[-1]
        assert win.settle()["time"] == paused["time"]
    finally:
        assert win.quit() == 0


def test_fountain_emits_at_the_pointer(display, tmp_path):
    """Over the frames since the pointer moved (not in one frame: a frame without a tick emits
    nothing, and at few particles the rate is a few per second) the fountain emitted its rate x
    the simulated time they covered, every particle at the pointer: a frame's emitted particles
    are at most as far from it as the fastest launch flies in the ticks of their interval and
    of their own frame (its ticks and the previous frame's)."""
    from scenes.fountain import Fountain

    win = Window(display, tmp_path, "fountain", "--particles", "4000", "--no-hud")  # the panel covers 400x300
    renderer_or_skip(win, "ggui")
    try:
        for px, py in ((100, 200), (320, 150)):
            x, y = world_xy(px, py, win.rows()[-1])
            win.move(px, py)
            win.wait_for(f"the pointer at {px}, {py}", lambda row: rows_since([row], pointer_x=x, pointer_y=y))
            rate, delta = float(win.rows()[-1]["rate"]), tick_length(win.rows()[-1])
            win.wait_ticks(int(20 / (rate * delta)) + 2)  # enough simulated time for 20 particles
            rows = win.rows()
            since = rows_since(rows, pointer_x=x, pointer_y=y)
            assert len(since) >= 2, "the pointer left its place"
            at = len(rows) - len(since)  # the first frame at the pointer: it emits for the frame before
            covered = float(rows[-2]["tick_time"]) - float(rows[at - 2]["tick_time"])
            emitted = sum(int(row["emitted_now"]) for row in since)
            assert emitted >= 10 and abs(emitted - rate * covered) <= 1, (emitted, rate * covered)
            for i in range(at, len(rows)):
                if int(rows[i]["emitted_now"]):
                    flight = float(rows[i]["tick_time"]) - float(rows[i - 2]["tick_time"])
                    reach = (Fountain.speed_range[1] + 9.81 * flight) * flight + 0.05  # (+ the 1 cm scatter)
                    off = np.hypot(float(rows[i]["emit_x"]) - x, float(rows[i]["emit_y"]) - y)
                    assert off <= reach, f"frame {rows[i]['frame']}: emitted {off:.2f} m from the pointer"
        assert win.rows()[-1]["gravity"] == "1"
        win.key("g")
        win.wait_for("gravity off after g", lambda row: row["gravity"] == "0")
    finally:
        assert win.quit() == 0


def test_fountain_follows_simulated_time_when_the_tick_cap_binds(display, tmp_path):
    """20 us ticks, at most 12 a frame: real time needs 4,167 frames/s, far more than 20,000 particles
    get on any machine (about 260 on the 2-core test machine), so the cap drops time (slow motion);
    the emission still is rate x simulated seconds."""
    from scenes.fountain import Fountain

    win = Window(display, tmp_path, "fountain", "--particles", "20000", "--delta", "0.00002", count=True)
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
    assert float(rows[-1]["rate"]) == float(rows[-1]["rate_max"]) < Fountain.default_rate  # the pool's cap
    assert emitted / simulated == pytest.approx(float(rows[-1]["rate"]), rel=0.1)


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


def scaled(column, factor, high=None):
    """The column changed by ``factor``, stopping at the ``high`` column's value (the range's end)."""
    def check(before, after):
        want = float(before[column]) * factor
        if high is not None:
            want = min(want, float(before[high]))
        return after[column] != before[column] and float(after[column]) == pytest.approx(want, rel=1e-6)
    return check


def stepped(column, step):
    return lambda before, after: float(after[column]) == pytest.approx(float(before[column]) + step, abs=1e-6)


def effects(name: str) -> dict:
    """key -> check(row before, row after) of its documented effect; 'p' and 'esc' are checked apart."""
    import taichi_quantum as tq
    from scenes.charges import Charges

    common = {"space": flips("paused"), "r": lambda b, a: int(a["resets"]) == int(b["resets"]) + 1,
              "g": flips("gravity"), "i": flips("interpolated"), "h": flips("hud")}
    if name == "fountain":
        # the rate starts at its maximum (the pool's capacity over the longest flight): down comes first
        return common | {"down": scaled("rate", 1 / 1.5), "[": scaled("rate", 1 / 1.5),
                         "up": scaled("rate", 1.5, "rate_max"), "]": scaled("rate", 1.5, "rate_max"),
                         "c": flips("colour")}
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
    # the fountain's rate keys need a pool with a range of rates (at 40 particles only the floor, 100 /s)
    win = Window(display, tmp_path, name, "--particles", "300" if name != "fountain" else "3000",
                 count=name == "fountain")
    renderer_or_skip(win, "ggui")
    try:
        for key in keys:
            if key == "esc":
                continue
            before = win.settle(2)
            if name == "charges" and key in "zx+-c0" and checks[key](before, before):
                win.key("x" if key in "z+c0" else "z")  # first a different charge, so the key must act
                before = win.wait_for("a different charge first", lambda r: not checks[key](r, r))[-1]
            win.key(XDOTOOL.get(key, key))
            if key == "p":
                after = win.wait_for("p's notice", lambda r: r["notice"].startswith("screenshot saved: "))[-1]
                assert any(f.name.startswith(f"{name}_screenshot_") for f in tmp_path.iterdir()), "p saved no PNG"
                assert str(tmp_path) in after["notice"]
            else:
                win.wait_for(f"the effect of key {key!r} (before: {before})", lambda r: checks[key](before, r))
    finally:
        assert win.quit() == 0  # esc


def test_the_panel_moves_collapses_and_takes_its_own_clicks(display, tmp_path):
    """Springs at its default 960x600: a click on the panel is the widgets' (no particle grabbed);
    the panel dragged by its title bar stays where it is let go, the view moves beside it and the
    scene takes the clicks where the panel was; the arrow collapses it to its title bar and opens
    it again; the first switch to midpoint says it compiles."""
    win = Window(display, tmp_path, "springs", "--size", "960x600")
    renderer_or_skip(win, "ggui")
    try:
        home = win.settle()
        x, y, w, h = (float(home[k]) for k in ("panel_x", "panel_y", "panel_w", "panel_h"))
        assert (x, y, w) == (6, 6, 350) and home["collapsed"] == "0"
        assert press(win, 200, 150)["dragged"] == "-1"  # on the panel's text
        release(win)
        press(win, 150, 14)  # the title bar: drag it right and down
        for px, py in ((250, 100), (400, 250), (500, 400)):
            win.move(px, py)
            win.settle(1)
        moved = release(win)
        moved = win.settle(5)
        assert float(moved["panel_x"]) == pytest.approx(x + 350, abs=1)  # where it was let go,
        h = float(moved["panel_h"])
        heights = {float(r["panel_h"]) for r in win.rows()}  # (kept inside at the height it had when let go)
        assert any(abs(float(moved["panel_y"]) - min(y + 386, 600 - hh)) <= 1 for hh in heights)
        assert float(moved["panel_y"]) + h <= 601  # inside the window
        assert float(moved["view_x0"]) != float(home["view_x0"])  # the cloth moved beside the panel
        assert press(win, 200, 150)["dragged"] != "-1", "where the panel was is the scene's again"
        release(win)
        assert press(win, int(x + 350 + 100), int(float(moved["panel_y"]) + h / 2))["dragged"] == "-1"  # the panel's
        release(win)
        win.move(int(x + 350 + 10), int(float(moved["panel_y"]) + 9))  # the arrow at the left of its title bar
        win.click(1)
        assert win.settle(5)["collapsed"] == "1"
        win.click(1)
        assert win.settle(5)["collapsed"] == "0"
        win.key("3")  # the first switch to midpoint compiles: the window says so first
        win.settle(5)
        notices = [row["notice"] for row in win.rows() if row["integrator"] == "midpoint"]
        assert notices[0].startswith("compiling midpoint") and notices[-1] == ""
    finally:
        assert win.quit() == 0


def shot(win, path) -> np.ndarray:
    """The window's pixels now (ImageMagick's import), RGB."""
    subprocess.run(["import", "-window", win.id, str(path)], env=win.env, check=True, timeout=30)
    return np.asarray(Image.open(path).convert("RGB")).astype(int)


def near(img, rgb, tol=12) -> np.ndarray:
    return np.all(np.abs(img - np.asarray(rgb)) <= tol, axis=2)


NOTICE_RGB, TITLE_ACTIVE_RGB = (255, 217, 77), (41, 74, 122)  # the notice's text, ImGui's focused title bar


@pytest.mark.skipif(not shutil.which("import"), reason="needs ImageMagick's import (apt-get install imagemagick)")
def test_after_a_resize_a_notice_and_a_hud_click_show_every_label_whole(display, tmp_path):
    """The reported steps: springs, resize to 1150x680, p, click the HUD's title. The panels are
    sized in pixels of the new window: the HUD's title bar on screen is as wide as the panel the
    scene laid out (350 px), its longest line and every label fit that width, the notice shows its
    whole text; and the screenshot p saved shows the frame before the notice."""
    from scenes.panel import CHAR_PX, wrap

    win = Window(display, tmp_path, "springs", "--size", "800x600")
    renderer_or_skip(win, "ggui")
    try:
        win.xdotool("windowsize", win.id, "1150", "680")
        deadline = time.time() + 30
        while abs(float(win.settle(2)["view_w"]) / float(win.rows()[-1]["view_h"]) - 1150 / 680) > 1e-3:
            assert time.time() < deadline, "the view did not follow the resize"
        win.key("p")
        after_p = win.settle(3)
        assert after_p["notice"].startswith("screenshot saved: ")
        win.move(200, 12)  # the HUD's title bar
        win.click(1)
        row = win.settle(5)
        img = shot(win, tmp_path / "window.png")
    finally:
        assert win.quit() == 0
    assert img.shape[:2] == (680, 1150)
    x, y, w = (int(float(row[k])) for k in ("panel_x", "panel_y", "panel_w"))
    assert w == 350 and float(row["text_over"]) <= 0 and float(row["label_over"]) <= 0
    title = near(img[y + 2:y + 17], TITLE_ACTIVE_RGB, tol=6)
    columns = np.flatnonzero(title.any(axis=0))
    assert columns[0] <= x + 2 and columns[-1] >= x + w - 3, f"the title bar spans {columns[[0, -1]]}, not {x}..{x + w}"
    # the longest HUD line is drawn whole: white text out to its last character
    lines = wrap(row["hud_text"].split(" | "), w)
    longest = max(len(line) for line in lines)
    body = img[y + 25:y + 25 + 17 * len(lines), x:x + w]
    white = np.flatnonzero(near(body, (255, 255, 255), tol=40).any(axis=0))
    assert white[-1] >= 8 + CHAR_PX * longest - 10, "the longest line is cut"
    # the notice: yellow text, as wide as its whole message
    yellow = np.flatnonzero(near(img, NOTICE_RGB, tol=8).any(axis=0))  # (the pins are (255, 217, 51))
    message = after_p["notice"]
    assert float(row["message_over"]) <= 0 and len(yellow)
    assert yellow[-1] - yellow[0] >= CHAR_PX * min(len(message), (420 - 16) // CHAR_PX) - 12, "the notice is cut"
    # the screenshot shows what was on screen before p: no notice in it
    saved = sorted(tmp_path.glob("springs_screenshot_*.png"))
    assert len(saved) == 1
    assert not near(np.asarray(Image.open(saved[0]).convert("RGB")).astype(int), NOTICE_RGB, tol=8).any()


def test_a_small_window_folds_rare_rows_and_every_label_fits(display, tmp_path):
    """--size 480x360: the panel takes 42 % of the width (200 px), within the height, its labels
    short enough to show whole and the rarely used rows folded behind "all controls"."""
    win = Window(display, tmp_path, "springs", "--size", "480x360")
    renderer_or_skip(win, "ggui")
    try:
        row = win.settle(5)
    finally:
        assert win.quit() == 0
    assert float(row["panel_w"]) <= 0.45 * 480 and float(row["panel_h"]) <= 360 - 12
    assert float(row["text_over"]) <= 0 and float(row["label_over"]) <= 0 and int(row["folded"]) >= 3


def test_the_all_frame_mode_shows_the_step_and_its_stability(display, tmp_path):
    """i: one tick of the whole frame. The HUD's stability line stays, with z for the frame's own
    step (the frame's wall time), and says UNSTABLE for RK4 once z is over its limit (2.83), before
    the divergence alert: at the default stiffness z ~ 7 at 60 frames/s; where frames are so fast
    that z stays under the limit, the up key raises the stiffness (z grows as its square root)."""
    from scenes.springs import STIFFNESS, Springs

    win = Window(display, tmp_path, "springs", "--size", "800x600")  # the HUD's long lines
    renderer_or_skip(win, "ggui")

    def all_frame():
        return [r for r in win.rows() if r["interpolated"] == "0" and r["diverged"] == "0"]

    try:
        fixed = win.settle(3)
        omega = {fixed["stiffness"]: float(fixed["z"]) / tick_length(fixed)}  # z / step at each stiffness
        win.key("i")
        win.settle(10)
        for _ in range(round(math.log(STIFFNESS.high / Springs.default_stiffness) / math.log(1.25)) + 1):
            if any(r["stable"] == "0" for r in all_frame()) or win.rows()[-1]["diverged"] == "1":
                break
            win.key("Up")
            win.settle(10)
        rows = all_frame()
    finally:
        assert win.quit() == 0
    assert rows, "no frame of the all-frame mode before the divergence"
    for row in rows:
        # the step the HUD shows, at full precision (wall_ms is rounded to the microsecond, so a step
        # formatted from it can land on the other side of the HUD's rounding): it is the frame's wall time
        step = float(row["step_s"])
        assert step == pytest.approx(min(float(row["wall_ms"]) / 1e3, 0.25), abs=1e-6)
        assert float(row["z"]) == pytest.approx(omega.setdefault(row["stiffness"], float(row["z"]) / step) * step,
                                                rel=1e-3)
        line = f"z = w_max dt = {float(row['z']):.2f}: {'stable' if row['stable'] == '1' else 'UNSTABLE'}"
        assert line in row["hud_text"] and f"all-frame mode: dt = the frame, {step * 1e3:.1f} ms" in row["hud_text"]
    assert any(row["stable"] == "0" and "UNSTABLE" in row["hud_text"] for row in rows)
    assert all("slowed down" not in row["hud_text"] for row in rows)  # the step is the frame: no slow motion
    # nothing is dropped in the all-frame mode, from its first frame (the fixed mode's drops are not its own)
    assert all(float(row["dropped_per_s"]) == 0 and "ticks/s dropped" not in row["hud_text"] for row in rows)


@pytest.mark.timing
@pytest.mark.parametrize("name", ["fountain", "charges", "springs"])
def test_esc_closes_within_half_a_second(display, tmp_path, name):
    """Each scene at its default size and particle count: esc is read every frame, the window goes
    first and the runtime ends before the interpreter does; the window is gone within 0.5 s."""
    from scenes.catalog import SCENES

    win = Window(display, tmp_path, name, "--particles", str(SCENES[name].default_particles), count=True)
    renderer_or_skip(win, "ggui")
    win.wait_rows(30, timeout=120)
    gone, ended = esc_times(win)
    assert win.proc.returncode == 0
    assert gone is not None and gone < 0.5, f"the window went after {gone} s"
    assert ended < 1.5, f"the process ended {ended:.2f} s after esc"


@pytest.mark.timing
def test_an_overloaded_scene_keeps_reading_input(display, tmp_path):
    """8,000 charges summed exactly (theta 0): a tick costs tens of ms (hundreds on a loaded machine), so twelve a frame
    took seconds; a frame now runs the ticks that fit its 80 ms budget (one at least, the rest
    dropped and counted), so input is read every frame and esc acts within a frame."""
    from scenes.pacing import FRAME_BUDGET_S

    win = Window(display, tmp_path, "charges", "--particles", "8000", "--theta", "0", count=True)  # exact: overloaded
    renderer_or_skip(win, "ggui")
    rows = win.wait_rows(25, timeout=180)[10:]
    gone, _ = esc_times(win)
    assert win.proc.returncode == 0
    tick = sorted(float(r["sim_ms"]) / int(r["ticks"]) for r in rows)[len(rows) // 2] / 1e3
    cap = max(1, int(FRAME_BUDGET_S // tick))  # about what fits the budget, at the median tick cost
    assert all(int(r["tick_cap"]) <= max(2, 2 * cap) for r in rows), [r["tick_cap"] for r in rows]
    assert all(int(r["ticks"]) <= int(r["tick_cap"]) for r in rows) and float(rows[-1]["dropped_per_s"]) > 0
    # the HUD's frames/s is the frames drawn over the last second (the log's wall times say how many)
    last, span = rows[-1], 0.0
    drawn = 0
    for r in reversed(rows):
        if span + float(r["wall_ms"]) / 1e3 > 1.0 and drawn >= 2:
            break
        span += float(r["wall_ms"]) / 1e3
        drawn += 1
    assert float(last["fps"]) == pytest.approx(drawn / span, rel=0.35)
    walls = sorted(float(r["wall_ms"]) for r in rows)
    assert walls[len(walls) // 2] / 1e3 <= max(FRAME_BUDGET_S, tick) + 0.15, "frames longer than a tick needs"
    assert gone is not None and gone < 0.5 + walls[-1] / 1e3  # esc is read at the next frame, at most one frame late


@pytest.mark.timing
def test_20000_charges_in_a_window_use_the_tree_and_never_stall(display, tmp_path):
    """20,000 charges at the scene's default theta (the Coulomb tree) in a real window: the log's
    rows say the tree's theta, the HUD's energy (the tree's, 2-3 force evaluations) is measured in
    frames of the run, and no frame's CPU time is over 2.5x that of the frames with as many ticks
    (the pacer fits one, two or three ticks into a frame, as many as the machine's speed allows, so
    frames of different ticks do different work; CPU time: other programs on a loaded machine
    stretch the wall time, not this), and the HUD's frames/s are the frames drawn.
    Real time at 20,000 is the Coulomb tree's target, not asserted: on the 2-core test machine a frame
    simulates about 0.2 of its wall time (docs/benchmarks.md)."""
    from scenes.charges import SCENE_THETA

    win = Window(display, tmp_path, "charges", "--particles", "20000", count=True)
    renderer_or_skip(win, "ggui")
    rows = win.wait_rows(200, timeout=300)[10:]
    gone, _ = esc_times(win)
    assert win.proc.returncode == 0 and gone is not None
    assert all(float(r["theta"]) == SCENE_THETA for r in rows)
    assert any(float(r["energy_ms"]) > 0 for r in rows), "no energy measured in the run"
    assert not stalls(frame_costs(rows)), [f"frame {i}: {cost:.0f} ms of CPU, {ticks} ticks, bound {bound:.0f} ms"
                                           for i, ticks, cost, bound in stalls(frame_costs(rows))]
    span = sum(float(r["wall_ms"]) for r in rows[-12:]) / 1e3  # the frames/s of the last frames, from the log
    assert float(rows[-1]["fps"]) == pytest.approx(12 / span, rel=0.35)


@pytest.mark.skipif(not shutil.which("import"), reason="needs ImageMagick's import (apt-get install imagemagick)")
def test_the_start_up_says_what_it_does_before_the_first_frame(display, tmp_path):
    """A cold kernel cache: building and compiling take seconds; the window says so (a panel
    of white text in its middle) before the scene's first frame, not a black rectangle."""
    env_cache = tmp_path / "cache"
    win_env = dict(TI_OFFLINE_CACHE_FILE_PATH=str(env_cache))
    log = tmp_path / "springs.csv"
    env = dict(os.environ, DISPLAY=display.name, PYTHONPATH=os.getcwd(), **win_env)
    env.pop("TQ_RENDERER", None)
    proc = subprocess.Popen([sys.executable, "-m", "scenes.springs", "--size", "480x360", "--log", str(log),
                             "--out", str(tmp_path)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
    said = []
    try:
        deadline = time.time() + 120
        while not (log.exists() and log.read_text().count("\n") >= 2) and time.time() < deadline:
            ids = subprocess.run(["xdotool", "search", "--pid", str(proc.pid)], env=env, capture_output=True,
                                 text=True).stdout.split()
            if ids and not log.exists():
                path = tmp_path / f"start_{len(said)}.png"
                if subprocess.run(["import", "-window", ids[-1], str(path)], env=env, capture_output=True).returncode == 0:
                    img = np.asarray(Image.open(path).convert("RGB")).astype(int)
                    said.append(near(img[120:240, 60:420], (255, 255, 255), tol=40).sum())
            time.sleep(0.2)
        assert log.exists(), "no frame within 120 s"
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    assert said and max(said) > 50, f"before the first frame the window showed no text: {said}"


def test_a_resized_window_keeps_the_aspect_ratio(display, tmp_path):
    """After a resize the view widens with the window (round circles): the pointer maps to the
    world through the new view, and the box of walls stays where it was."""
    win = Window(display, tmp_path, "charges", "--particles", "100", "--no-hud")
    renderer_or_skip(win, "ggui")
    try:
        win.xdotool("windowsize", win.id, "600", "300")
        row = win.wait_for("the view after the resize",
                           lambda r: abs(float(r["view_w"]) / float(r["view_h"]) - 2) < 1e-6)[-1]
        x, y = world_xy(450, 150, row, size=(600, 300))
        win.move(450, 150)
        row = win.wait_for("the pointer after the move", lambda r: abs(float(r["pointer_x"]) - x) <= 0.02)[-1]
        assert float(row["view_w"]) / float(row["view_h"]) == pytest.approx(600 / 300, rel=1e-6)
        assert float(row["pointer_x"]) == pytest.approx(x, abs=0.02)
        assert float(row["pointer_y"]) == pytest.approx(y, abs=0.02)
        assert float(row["view_h"]) == pytest.approx(2.06)  # the box (2 m and a margin) fills the height
    finally:
        assert win.quit() == 0
