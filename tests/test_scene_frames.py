"""The scenes' frames off screen and their parts on the CPU backend: no frame over 2.5x
the median in any scene (charges at 8,000 included), the HUD's energy spread over frames and equal
to the world's, the wall-time bound on a frame's ticks, the figures of the HUD (paused, stopped,
the recent drop rate), one range for keys and sliders, the fountain's rate tied to its pool, the
panel model (move, collapse, resize, content), the view beside the panel, and the window's start
retried when GLFW ends the process.

Scenes run inside the test session's Taichi runtime (cpu, f64) with the fallback renderer and small
images; the window itself is tested in tests/test_gui.py.
"""
import math
import os
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from helpers import frame_costs, stalls
from scenes import app, cli, pacing, panel, render
from scenes.charges import Charges, PairEnergy
from scenes.fountain import Fountain
from scenes.input import InputState
from scenes.springs import DRAG_STIFFNESS, PIN_STIFFNESS, STIFFNESS, Springs

SCENES = {"fountain": Fountain, "charges": Charges, "springs": Springs}


class Recorder:
    """A scene and a renderer, run as several passes of the same frames (the same App settings)."""

    def __init__(self, scene_cls, out, *argv):
        self.args = cli.parse_args(scene_cls, ["--offscreen", "--out", str(out), "--size", "200x150",
                                               "--renderer", "fallback", *argv])
        self.renderer = render.make_renderer("fallback", scene_cls.title, self.args.size, True)
        self.scene = scene_cls(cli.options_from(self.args))
        self.scene_cls = scene_cls

    def run(self):
        a = app.App(self.scene, self.renderer, self.args, cli.script_from(self.args, self.scene_cls))
        assert a.run() == 0
        self.scene.reset()
        return a

    def close(self):
        self.scene.close()
        self.renderer.close()


@pytest.mark.timing
# -- no stalls ----------------------------------------------------------------------------------------
@pytest.mark.parametrize("name,particles,frames", [("fountain", 3000, 40), ("springs", 1000, 40),
                                                   ("charges", 2000, 20), ("charges", 8000, 10)])
def test_no_frame_takes_over_2_5x_the_median(tmp_path, name, particles, frames):
    """Every frame drawn and written, the scene's own input script: after a first pass (it
    compiles every kernel the frames use), two passes of the same frames. A frame's cost is the
    process's CPU time over it (other programs on a shared machine stretch the wall time, not
    this) and a frame slow in both passes (the faster of its two) is a stall of the scene. The
    charges' energy (all pairs, 2.2 s at 8,000 with the world's energy()) takes a share of the
    pairs each frame, so no frame stands out; the wall times are looked at too, more loosely."""
    rec = Recorder(SCENES[name], tmp_path, "--particles", str(particles), "--frames", str(frames), "--every", "1")
    try:
        rec.run()  # compiles
        runs = [rec.run().rows[1:] for _ in range(2)]
    finally:
        rec.close()
    for column, most in (("cpu_ms", 2.5), ("wall_ms", 4.0)):
        frame = np.minimum(*[[float(r[column]) for r in rows] for rows in runs])
        median = float(np.median(frame))
        assert frame.max() <= most * median, \
            f"{column}: frame {int(frame.argmax())} took {frame.max():.1f} ms, the median {median:.1f} ms"


@pytest.mark.timing
def test_the_windows_energy_share_never_stalls_a_frame():
    """In a window the charges' exact energy takes a share of about 15 % of the 80 ms frame budget
    each frame (timed pairs), however many charges: at 6,000 (18 million pairs, about 0.2 s in all
    on the 2-core test machine) no share costs over 2.5x that, the shares are not much smaller
    than the budget (the energy is fresh within twice the frames the wall time of all shares needs
    at the full share), and they add up to the world's energy of the snapshot. A share's cost is
    the smaller of its wall and its CPU time: other programs on the same core stretch the wall
    time, and a kernel on several threads the CPU time, but neither is the share's own stall. The
    cost of each frame and the frames to fresh are bounded, not the frames counted: a faster
    machine needs fewer."""
    scene = Charges(app.Options(particles=6000, integrator="semi_implicit_euler", delta=1 / 60, size=(200, 150),
                                extra={"theta": 0.0}))  # the exact sum (the tree's energy is one evaluation)
    try:
        meter = scene.energy_meter()
        meter.update(scene.world, False, offscreen=True)  # compiles the pair kernel (a share of 1M pairs)
        meter.forget()
        want = scene.world.energy()["total"]
        walls, cpus, fresh = [], [], False
        while not fresh and len(walls) < 5000:
            start, cpu = time.perf_counter(), time.process_time()
            fresh = meter.update(scene.world, False, offscreen=False)
            walls.append(time.perf_counter() - start)
            cpus.append(time.process_time() - cpu)
    finally:
        scene.close()
    share = PairEnergy.WINDOW_SHARE * pacing.FRAME_BUDGET_S
    cost = np.minimum(walls, cpus)
    assert fresh and cost.max() <= 2.5 * share, \
        f"a share took {cost.max() * 1e3:.1f} ms (frame {int(cost.argmax())} of {len(cost)}), " \
        f"the share {share * 1e3:.0f} ms"
    assert len(walls) <= 2 + 2 * sum(walls) / share, f"{len(walls)} frames for {sum(walls) * 1e3:.0f} ms of pairs"
    assert meter.value["total"] == pytest.approx(want, rel=1e-9)


def test_a_stall_is_judged_against_frames_of_the_same_ticks():
    """The window tests' stall check (tests/helpers.py): frames of 1, 2 and 3 ticks cost what their
    ticks cost and none is a stall, though every 3-tick one is over 2.5x the 1-tick median; a 1-tick
    frame at 10x is; a rare 4-tick frame is judged per tick from the 3-tick ones; each row's cost is
    the next row's CPU time (it holds this frame's ticks)."""
    rng = np.random.default_rng(7)
    costs = [(t, 5.0 + 50.0 * t * rng.uniform(0.9, 1.1)) for t in [1] * 30 + [2] * 20 + [3] * 10]
    one_tick = np.median([c for t, c in costs if t == 1])
    assert not stalls(costs) and min(c for t, c in costs if t == 3) > 2.5 * one_tick
    assert [i for i, *_ in stalls(costs + [(1, 600.0)])] == [60]
    assert not stalls(costs + [(4, 180.0)]) and stalls(costs + [(4, 600.0)])
    rows = [{"ticks": "1", "cpu_ms": "9"}, {"ticks": "3", "cpu_ms": "60"}, {"ticks": "0", "cpu_ms": "150"}]
    assert frame_costs(rows) == [(1, 60.0), (3, 150.0)]


def test_pair_energy_is_the_worlds_energy():
    """The charges' own energy (kinetic, the pairs' and the pointer's softened Coulomb potential,
    gravity's) against the world's energy(), the pointer charged and gravity on, in three shares."""
    scene = Charges(app.Options(particles=300, integrator="semi_implicit_euler", delta=1 / 60, size=(200, 150),
                                extra={"theta": 0.0}))
    try:
        scene.set_sign(-1)
        scene.pointer.position = (0.3, -0.2)
        scene.world.gravity_enabled = True
        scene.world.run(5)
        meter = PairEnergy(scene)
        meter.OFFSCREEN_PAIRS = 300 * 299 // 6  # a third of the pairs a frame
        updates = [meter.update(scene.world, False, offscreen=True) for _ in range(3)]
        want = scene.world.energy()
    finally:
        scene.close()
    assert updates == [False, False, True]
    for key in ("kinetic", "potential", "total"):
        assert meter.value[key] == pytest.approx(want[key], rel=1e-9)


# -- the wall-time bound and the HUD's figures --------------------------------------------------------
def test_the_pacer_fits_the_ticks_into_the_frame_budget():
    p = pacing.FramePacer(cap=12, budget_s=0.08)
    assert p.allowed() == 1  # no tick timed yet: one (the first may compile)
    for _ in range(5):
        p.record(ticks=2, sim_s=0.060, frame_s=0.080)  # 30 ms a tick, 20 ms the rest of a frame
    assert p.allowed() == 2  # (80 - 20) // 30
    p.record(ticks=1, sim_s=2.0, frame_s=2.1)  # one stall: the medians do not follow it
    assert p.allowed() == 2
    for _ in range(9):
        p.record(ticks=4, sim_s=0.002, frame_s=0.012)
    assert p.allowed() == 12  # cheap ticks: the scene's cap
    for _ in range(9):
        p.record(ticks=1, sim_s=0.002, frame_s=0.080)
    assert p.allowed() == 12  # slow drawing: the ticks still get their share of the budget (24 ms)
    for _ in range(9):
        p.record(ticks=1, sim_s=0.300, frame_s=0.320)
    assert p.allowed() == 1  # a tick over the budget: one a frame, never none


def test_a_frame_that_measures_the_energy_runs_fewer_ticks():
    """The energy is measured in some frames only (a tree share, a costly sum now and then): the pacer
    keeps it out of the rest-of-frame median and takes what the meter expects from that frame's
    ticks, so a frame of full ticks plus a measurement does not stall (charges at 20,000 reached
    2.5x the median frame so)."""
    p = pacing.FramePacer(cap=12, budget_s=0.08)
    for i in range(9):  # every third frame measured 25 ms of energy
        p.record(ticks=2, sim_s=0.060, frame_s=0.080 + (0.025 if i % 3 == 0 else 0.0), energy_s=0.025 if i % 3 == 0 else 0.0)
    assert p.rest_s == pytest.approx(0.020)  # the energy is not counted as drawing
    assert p.allowed() == 2  # (80 - 20) // 30
    assert p.allowed(energy_s=0.025) == 1  # (80 - 20 - 25) // 30
    assert p.allowed(energy_s=1.0) == 1  # never none


def test_a_costly_energy_is_measured_rarely_not_never():
    """The world's energy() in a window: every frame while cheap; a measurement over half of
    the frame budget makes it rare (every RETRY_S), and a cheap one again makes it frequent."""
    class World:
        tick_time, cost = 0.0, 0.0

        def energy(self):
            time.sleep(self.cost)
            return {"kinetic": 1.0, "potential": 1.0, "total": 2.0}

    world, meter = World(), pacing.EnergyMeter()
    assert meter.update(world, False, offscreen=False)  # the first (it compiles: its cost is left out)
    assert meter.update(world, False, offscreen=False)  # cheap: every frame
    world.cost = 0.05
    for _ in range(4):
        meter.wall = -math.inf  # long ago
        meter.update(world, False, offscreen=False)
    assert meter.skipped and not meter.update(world, False, offscreen=False)  # costly: not now
    meter.wall -= pacing.EnergyMeter.RETRY_S
    world.cost = 0.0
    assert meter.update(world, False, offscreen=False)  # but again after RETRY_S
    for _ in range(4):
        meter.wall = -math.inf
        meter.update(world, False, offscreen=False)
    assert not meter.skipped and meter.update(world, False, offscreen=False)


def test_recent_figures_cover_the_last_second():
    r = pacing.Recent()
    for k in range(121):  # 2 s at 60 frames/s, simulating half of real time, dropping the other half
        r.frame(k / 60)
        r.simulated(k / 60, k / 120, k / 120)
    assert r.fps == pytest.approx(60)
    assert r.ratio == pytest.approx(0.5) and r.dropped_per_s == pytest.approx(0.5)
    for k in range(121, 241):  # then a second at real time: no drops lately, the total stays
        r.frame(k / 60)
        r.simulated(k / 60, 1.0 + (k - 120) / 60, 1.0)
    assert r.ratio == pytest.approx(1.0) and r.dropped_per_s == pytest.approx(0.0, abs=1e-12)
    r.restart()
    assert r.ratio is None


def test_the_hud_tells_this_frames_figures(tmp_path):
    """Paused: no ticks a frame, no slow motion, the time stands; diverged: stopped, no slow
    motion line from the springs; the drop rate is the last second's, not a lifetime total."""
    rec = Recorder(Fountain, tmp_path, "--particles", "3000", "--frames", "20", "--every", "20", "--delta", "0.001",
                   "--size", "640x480")
    try:
        a = rec.run()  # 1 ms ticks, at most 12 of the 16.7 a frame: slow motion
        assert a.time_lines()[0].startswith("slow motion") and "ticks/s dropped (cap 12/frame)" in a.time_lines()[1]
        a.toggle_interpolation()  # i: the all-frame mode drops no ticks, and the fixed mode's drops are not its own
        a.args.frames = a.frame + 3
        assert a.run() == 0 and a.world.delta is None
        assert a.dropped_rate() == 0.0 and a.time_lines()[0].startswith("real time")
        assert not any("dropped" in x for x in a.time_lines())
        a.paused = True
        a.ticks = 0
        lines = a.hud_lines()
        assert "paused" in lines[2] and not any("slow motion" in x or "dropped" in x for x in lines)
        assert a.time_lines() == ["paused: no time passes"]
    finally:
        rec.close()
    rec = Recorder(Springs, tmp_path, "--frames", "400", "--every", "400", "--integrator", "euler", "--size", "640x480")
    try:
        a = app.App(rec.scene, rec.renderer, rec.args, cli.script_from(rec.args, Springs))
        assert a.run() == 1  # diverged
        lines = a.hud_lines()
        assert a.time_lines() == ["stopped: the simulation diverged"] and "stopped" in lines[2]
        assert not any("slowed down" in x or "slow motion" in x for x in lines)
        assert any(x.startswith("z = w_max dt = ") and "UNSTABLE" in x for x in lines)
    finally:
        rec.close()


# -- ranges: one for keys and sliders, stated -------------------------------------------------------------
class Slider:
    """A stand-in for a panel: records the slider's range and answers with ``answer``."""

    def __init__(self, answer=None):
        self.answer, self.seen = answer, None

    def slider_float(self, label, value, low, high, short=None, rare=False):
        self.seen = (label, value, low, high)
        return value if self.answer is None else self.answer


def test_stiffness_keys_and_slider_share_one_log_range(capsys):
    scene = Springs(app.Options(particles=150, integrator="rk4", delta=1 / 240, size=(200, 150)))
    try:
        for _ in range(60):  # up stops at the range's end, exactly
            scene.handle(InputState(pressed=("up",)), np.zeros(2), False)
        assert scene.stiffness == STIFFNESS.high == 10_000
        for _ in range(80):
            scene.handle(InputState(pressed=("[",)), np.zeros(2), False)
        assert scene.stiffness == STIFFNESS.low == 1
        ui = Slider()
        STIFFNESS.slider(ui, "springs 10^x", 300.0)
        assert ui.seen[1:] == (pytest.approx(math.log10(300)), 0.0, 4.0)  # a log10 slider over 1..10,000
        assert STIFFNESS.slider(Slider(answer=np.float32(math.log10(300))), "s", 300.0) == 300.0  # untouched
        assert STIFFNESS.slider(Slider(answer=3.0), "s", 300.0) == pytest.approx(1000.0)
        assert PIN_STIFFNESS.low < PIN_STIFFNESS.high and DRAG_STIFFNESS.low < DRAG_STIFFNESS.high
        assert "1-10,000 N/m, log scale (keys x1.25)" in " ".join(scene.hud(compact=True))  # the HUD says it
    finally:
        scene.close()
    with pytest.raises(SystemExit):
        cli.parse_args(Springs, ["--help"])
    assert "within 1-10,000 N/m" in capsys.readouterr().out.replace("\n", " ")  # and --help


def test_the_fountains_rate_is_tied_to_its_pool():
    """The longest flight in view (from the top, the fastest launch, with and without drag) sets
    the rate's maximum: capacity / flight, so no particle is recycled in mid-air; keys and the
    slider stop there, and the HUD says which."""
    scene = Fountain(app.Options(particles=100_000, integrator="euler", delta=1 / 240, size=(200, 150)))
    try:
        v, g, h = scene.speed_range[1], 9.81, scene.content[1][1]
        free_flight = (v + math.sqrt(v * v + 2 * g * h)) / g  # drag-free: up and down past the view
        assert scene.flight_s >= free_flight - 0.01
        assert scene.rates.high == pytest.approx(100_000 / scene.flight_s)
        assert scene.rate == Fountain.default_rate < scene.rates.high  # 30,000 fits a pool of 100,000
        for _ in range(3):  # two presses made 67,500 /s, all 100,000 in flight: now the pool's maximum
            scene.handle(InputState(pressed=("up",)), np.zeros(2), False)
        assert scene.rate == scene.rates.high
        assert scene.rates.slider(Slider(answer=6.0), "rate", scene.rate) == scene.rates.high
        hud = " ".join(scene.hud(compact=True))
        assert f"at most {scene.rates.high:,.0f}" in hud and "pool of 100,000" in hud
    finally:
        scene.close()
    small = Fountain(app.Options(particles=3000, integrator="euler", delta=1 / 240, size=(200, 150)))
    try:
        assert small.rate == small.rates.high == pytest.approx(3000 / small.flight_s)  # the default clamped
    finally:
        small.close()


# -- the panel and the view -------------------------------------------------------------------------------
SIZE = (960, 600)


def laid_out(model, size=SIZE, w=350, h=420):
    model.size_to(w, h, size)
    return model


CLOCK = [100.0]


def drive(model, steps, boxes=(), size=SIZE, apart=0.5):
    """Feed (x, y, pressed, held) steps to the model, ``apart`` seconds apart."""
    for x, y, pressed, held in steps:
        CLOCK[0] += apart
        model.pointer(x, y, pressed, held, CLOCK[0], boxes, size)


def test_the_panel_model_follows_a_drag_and_stays_inside():
    m = laid_out(panel.PanelModel())
    seat = m.seat
    assert m.rect == (6, 6, 350, 420) and m.home
    drive(m, [(100, 10, True, True), (300, 200, False, True), (500, 400, False, True)])
    assert m.dragging and (m.x, m.y) == (406, 396) and m.seat == seat  # ImGui moves it: no new panel mid-drag
    drive(m, [(500, 400, False, False)])
    assert not m.dragging and not m.home
    assert (m.x, m.y) == (406, 600 - 420) and m.seat == seat + 1  # made anew where let go, inside the window
    m.resized((700, 500))
    assert m.x + m.w <= 700 and m.y + m.h <= 500


def test_the_panel_model_collapses_with_the_arrow_or_a_double_click():
    m = laid_out(panel.PanelModel())
    drive(m, [(12, 10, True, True), (12, 10, False, False)])  # a click on the arrow
    assert m.collapsed and m.rect[3] == panel.TITLE_PX
    seat = m.seat
    m.size_to(350, 500, SIZE)  # the content grows while collapsed: no new panel (it would open)
    assert m.seat == seat and m.collapsed
    drive(m, [(12, 10, True, True), (12, 10, False, False)])
    assert not m.collapsed and m.seat == seat + 1 and m.h == 500  # open: now made at the new size
    clicks = [(200, 10, True, True), (200, 10, False, False), (201, 10, True, True), (201, 10, False, False)]
    drive(m, clicks, apart=0.2)
    assert not m.collapsed  # two clicks 0.4 s apart: slower than ImGui's double click (0.3 s)
    drive(m, clicks, apart=0.05)
    assert m.collapsed  # a double click on the title bar


def test_the_panel_model_leaves_widgets_and_resizes_alone():
    m = laid_out(panel.PanelModel())
    boxes = panel.hitboxes(3, [("slider", "springs 10^x")], 350)
    x, y, w, h = boxes[0]
    seat = m.seat
    drive(m, [(6 + x + 5, 6 + y + 5, True, True), (6 + x + 150, 6 + y + 5, False, True),
              (6 + x + 150, 6 + y + 5, False, False)], boxes)  # dragging the slider
    assert (m.x, m.y) == (6, 6) and m.seat == seat and m.home
    drive(m, [(6 + 349, 6 + 419, True, True), (6 + 450, 6 + 500, False, True), (6 + 450, 6 + 500, False, False)])
    assert m.rect == (6, 6, 350, 420) and m.seat == seat + 1  # the grip: made anew at its content's size


def test_labels_that_do_not_fit_take_their_short_form():
    wide, narrow = panel.PanelUI(None, 350), panel.PanelUI(None, 200)
    for ui in (wide, narrow):
        ui.slider_float("damping kept/s", 0.5, 0.0, 1.0, short="damping")
        ui.checkbox("fixed delta + interpolation (i)", True, short="fixed delta (i)")
        ui.button("reset (r)", rare=True)
    assert [label for _, label in wide.rows] == ["damping kept/s", "fixed delta + interpolation (i)", "reset (r)"]
    assert [label for _, label in narrow.rows] == ["damping", "fixed delta (i)", "reset (r)"]
    assert wide.widest_label() <= 0 and narrow.widest_label() <= 0
    folded = panel.PanelUI(None, 200, folded=True)
    assert folded.button("reset (r)", rare=True) is False and folded.rows == [] and folded.left_out == 1
    assert panel.panel_width(480) == 201 and panel.panel_width(1150) == 350 and panel.panel_width(300) == 190


@pytest.mark.parametrize("rect", [(6, 6, 350, 420), (6, 6, 350, 19), (500, 200, 350, 400), None])
def test_the_view_leaves_the_panel_free(rect):
    """The springs' cloth (its content rectangle) lands in the window beside the panel, wherever
    the panel is (home, collapsed, moved, hidden)."""
    (cx, cy), (cw, ch) = Springs.content
    free = panel.free_area(SIZE, rect, cw / ch)
    view = panel.View.fit(Springs.content[0], Springs.content[1], SIZE, free)
    corners = view.to_screen([(cx - cw / 2, cy - ch / 2), (cx + cw / 2, cy + ch / 2)]) * SIZE  # px, bottom-left
    low, high = corners.min(axis=0), corners.max(axis=0)
    assert np.all(low >= -1e-6) and np.all(high <= np.array(SIZE) + 1e-6)
    if rect is not None:
        x, y, w, h = rect
        panel_low, panel_high = np.array([x, SIZE[1] - y - h]), np.array([x + w, SIZE[1] - y])
        overlap = np.minimum(high, panel_high) - np.maximum(low, panel_low)
        assert np.any(overlap <= 1e-6), "the content is under the panel"
    assert view.width / view.height == pytest.approx(SIZE[0] / SIZE[1])  # round circles


def test_imgui_settings_of_our_panels_are_forgotten(tmp_path):
    ini = tmp_path / "imgui.ini"
    ini.write_text("[Window][Debug##Default]\nPos=60,60\n\n[Window][Spring network##hud3]\nPos=355,172\n"
                   "Collapsed=1\n\n[Window][notice##950,6,411,51]\nPos=1,1\n\n[Window][Other]\nPos=2,2\n")
    panel.forget_panels(str(ini))
    assert ini.read_text() == "[Window][Debug##Default]\nPos=60,60\n\n[Window][Other]\nPos=2,2\n"


# -- a window that cannot start ---------------------------------------------------------------------------
FAILING = textwrap.dedent("""
    import ctypes, os, sys
    from scenes.display import opening_window
    with opening_window(True):
        if os.environ.get("TQ_WINDOW_TRY", "1") in sys.argv[1].split(","):
            print("cannot initialize GLFW", flush=True)  # what Taichi prints before its exit()
            ctypes.CDLL(None).exit(1)
    print("opened at launch", os.environ.get("TQ_WINDOW_TRY", "1"), flush=True)
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's __cxa_atexit")
def test_a_window_that_cannot_start_is_tried_again_then_explained(tmp_path):
    """Taichi ends the process with exit(1) when GLFW cannot start; the command is launched again
    0.5 s later (the same arguments), three launches in all, then one line says what to do."""
    script = tmp_path / "open.py"
    script.write_text(FAILING)
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    env.pop("TQ_WINDOW_TRY", None)
    ok = subprocess.run([sys.executable, str(script), "1,2"], capture_output=True, text=True, env=env, timeout=120)
    assert ok.returncode == 0 and "opened at launch 3" in ok.stdout
    assert ok.stderr.count("GLFW could not start") == 2 and "launch 2 of 3" in ok.stderr
    bad = subprocess.run([sys.executable, str(script), "1,2,3"], capture_output=True, text=True, env=env, timeout=120)
    assert bad.returncode == 1 and "after 3 launches" in bad.stderr and "--renderer fallback" in bad.stderr
    fine = subprocess.run([sys.executable, str(script), "none"], capture_output=True, text=True, env=env, timeout=120)
    assert fine.returncode == 0 and fine.stderr == "" and "opened at launch 1" in fine.stdout  # a normal exit


def test_the_tree_energy_is_spread_over_frames_and_is_the_worlds():
    """With the tree on (the scene's default theta) the HUD's energy is the tree's, from the energy
    twin: in a window one share of the potential walk a frame (here 4), and together the same bits
    as one share (off screen: all at once), the world's energy() of the snapshot; back at theta = 0
    the exact sum again, spread over frames."""
    scene = Charges(app.Options(particles=4000, integrator="semi_implicit_euler", delta=1 / 60, size=(200, 150)))
    try:
        scene.set_sign(1)
        scene.world.run(3)
        meter = scene.energy_meter()
        meter.TREE_SHARE_MEMBERS = 1000
        assert scene.tree_on
        assert [meter.update(scene.world, False, offscreen=False) for _ in range(4)] == [False] * 3 + [True]
        want = scene.world.energy()
        for key in ("kinetic", "potential", "total"):
            assert meter.value[key] == pytest.approx(want[key], rel=1e-9)
        spread = meter.value
        meter.forget()
        meter.TREE_SHARE_MEMBERS = 4000
        assert meter.update(scene.world, True, offscreen=True) and meter.value == spread  # one share: the same bits
        scene.pairs.theta = 0.0
        meter.forget()
        assert not meter.update(scene.world, False, offscreen=False) and meter.progress is not None  # the exact sum
    finally:
        scene.close()
