"""The scenes off screen on the CPU backend: frames written and not blank, particles drawn where the
world says they are, consistent stats, the --gif clip at simulated speed, scripted input that has its
effect, the registered generators, the fallback renderer, divergence handling, the command line and
the soak's progress (a bar on a terminal, plain lines elsewhere).

Scenes run inside the test session's Taichi runtime (cpu, f64) with small particle counts and
images, a few frames each; GGUI needs Vulkan (software Vulkan in CI), the fallback needs nothing.
"""
import io
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image
from rich.console import Console

import taichi_quantum as tq
from taichi_quantum.forces.tree import SCENE_THETA
from scenes import app, cli, clip, panel, render, soak
from scenes.charges import Charges
from scenes.fountain import Fountain
from scenes.input import InputState, ScriptedInput, check_script
from scenes.springs import Springs
from offscreen import H, W, load

SCENES = {"fountain": Fountain, "charges": Charges, "springs": Springs}
GENERATORS = {"fountain": [tq.Drag], "charges": [tq.Magnetism, tq.FixedMagnetism],
              "springs": [tq.Spring, tq.FixedSpring, tq.FixedSpring]}


def write_script(tmp_path, script) -> str:
    path = tmp_path / "script.json"
    path.write_text(json.dumps(script))
    return str(path)


# -- frames, pixels, stats --------------------------------------------------------------------------
@pytest.mark.parametrize("renderer", ["ggui", "splat", "fallback"])
@pytest.mark.parametrize("name", list(SCENES))
def test_frames_show_the_world(offscreen, tmp_path, name, renderer, ggui_available, monkeypatch):
    """splat: GGUI drawing the particles by splatting them into an image (many particles)."""
    if renderer in ("ggui", "splat") and not ggui_available:
        pytest.skip("GGUI needs Vulkan (apt-get install mesa-vulkan-drivers)")
    if renderer == "splat":
        monkeypatch.setattr(render, "SPLAT_FROM", 1)
        renderer = "ggui"
    r = offscreen(SCENES[name], "--frames", "6", "--every", "5", "--no-hud", renderer=renderer)
    assert r.status == 0
    assert [type(g) for g in r.scene.world.generators] == GENERATORS[name]  # only what the scene needs
    check_stats(r, tmp_path, name, every=5)
    assert r.summary["renderer"] == renderer
    pngs = sorted(p for p in os.listdir(tmp_path) if p.startswith(name) and p.endswith(".png"))
    assert pngs == [f"{name}_00000.png", f"{name}_00005.png"]
    img = load(tmp_path / pngs[-1])
    assert img.shape == (H, W, 3)
    background = np.round(np.asarray(SCENES[name].background) * 255).astype(int)
    lit = np.any(np.abs(img - background) > 40, axis=2)
    assert 0.001 < lit.mean() < 0.9, "the frame is blank or all foreground"
    # every particle well inside the view is drawn at its projected pixel (the last frame was saved)
    world, view = r.scene.world, r.scene.view
    uv = view.to_screen(world.render_positions())
    inside = np.all((uv > 0.03) & (uv < 0.97), axis=1)
    assert inside.sum() >= 20
    cols = (uv[inside, 0] * W).astype(int)
    rows = ((1 - uv[inside, 1]) * H).astype(int)
    near = np.zeros(inside.sum(), bool)
    for dr in (-1, 0, 1):  # rounding of the circle centre: accept the 3x3 neighbourhood
        for dc in (-1, 0, 1):
            near |= lit[rows + dr, cols + dc]
    assert near.mean() > 0.98


def check_stats(r, tmp_path, name, every):
    """The stats CSV and summary of a 6-frame run agree with the clock, the world and --every."""
    rows = r.rows
    assert [int(row["frame"]) for row in rows] == list(range(6))
    ticks = np.array([int(row["ticks"]) for row in rows])
    assert np.array_equal(np.cumsum(ticks), [int(row["total_ticks"]) for row in rows])
    delta = SCENES[name].default_delta
    for k, row in enumerate(rows):
        assert float(row["time"]) == pytest.approx((k + 1) / 60)
        assert float(row["tick_time"]) == pytest.approx(int(row["total_ticks"]) * delta)
        assert 0 <= float(row["time"]) - float(row["tick_time"]) < delta + 1e-9
        assert int(row["count"]) == r.scene.world.count
        assert (row["image"] != "") == (k % every == 0)
    if SCENES[name].energy_meaningful:  # each row: the last energy measured and the state's time it measured
        assert float(rows[-1]["energy_t"]) == float(rows[-1]["tick_time"])  # measured on the last (written) frame
        assert float(rows[-1]["energy"]) == pytest.approx(r.scene.world.energy()["total"], rel=1e-9)
        if name == "springs" or getattr(r.scene, "tree_on", False):  # the world's energy() (the charges': the tree's), on the written frames only
            assert rows[-2]["energy_t"] == rows[0]["tick_time"]
        else:  # the charges' exact pairs: a share a frame, here all of them each frame (150 charges)
            assert all(row["energy_t"] == row["tick_time"] for row in rows)
    summary = json.loads((tmp_path / f"{name}_summary.json").read_text())
    assert summary["frames"] == 6 and summary["particles"] == r.scene.world.count
    assert summary["first_frame_s"] > 0


# -- the clip (--gif) ------------------------------------------------------------------------------------
@pytest.mark.parametrize("renderer", ["ggui", "fallback"])
def test_gif_clip_plays_at_simulated_speed(offscreen, tmp_path, renderer, ggui_available):
    """A short run's GIF opens, has one frame per written frame, and its delays add up to the
    simulated time the HUD shows on its last frame (GIF delays are whole centiseconds)."""
    if renderer == "ggui" and not ggui_available:
        pytest.skip("GGUI needs Vulkan (apt-get install mesa-vulkan-drivers)")
    path = tmp_path / "clips" / "fountain.gif"
    r = offscreen(Fountain, "--frames", "10", "--every", "3", "--gif", str(path), renderer=renderer)
    assert r.status == 0
    written = [row for row in r.rows if row["image"]]
    assert [int(row["frame"]) for row in written] == [0, 3, 6, 9]
    with Image.open(path) as gif:
        assert gif.size == (200, 150) and gif.n_frames == len(written) and gif.info.get("loop") == 0
        delays = []
        for k in range(gif.n_frames):
            gif.seek(k)
            delays.append(gif.info["duration"])
    shown = float(written[-1]["time"])  # the HUD's t = ... on the last frame of the clip
    assert f"t = {shown:.3f} s" in r.app.hud_lines()[1]  # (the world's time has not moved since)
    assert sum(delays) / 1000 == pytest.approx(shown, abs=0.005 + 1e-9)  # half a cs
    for a, b, delay in zip([0.0] + [float(w["time"]) for w in written], [float(w["time"]) for w in written], delays):
        assert delay == pytest.approx((b - a) * 1000, abs=10)  # each frame lasts the time simulated before it
    assert r.summary["gif"]["frames"] == len(written) and r.summary["gif"]["bytes"] == path.stat().st_size


def test_clip_rounds_on_the_running_clock_and_skips_short_delays(tmp_path):
    """Every frame offered at 60 frames/s (16.7 ms, under 2 cs apart on the rounded clock now and
    then) and in slow motion (1 ms apart): no delay under 20 ms, and the delays add up to the last
    frame's time within 5 ms."""
    for step, count in ((1 / 60, 40), (0.001, 200)):
        c = clip.Clip(str(tmp_path / f"clip_{count}.gif"))
        for k in range(1, count + 1):
            png = tmp_path / f"frame_{count}_{k}.png"
            image = Image.new("RGB", (16, 16), (5, 5, 10))
            image.putpixel((k % 16, k // 16 % 16), (255, 200, 90))  # a dot moving over the frames
            image.save(png)
            c.offer(str(png), k * step)
        delays = c.delays_ms()
        assert min(delays) >= 10 * clip.MIN_DELAY_CS and all(d % 10 == 0 for d in delays)
        assert sum(delays) / 1000 == pytest.approx(c.times[-1], abs=0.005 + 1e-9)  # half a cs
        assert len(c.frames) >= count * step * 100 / 4  # not more than 4 cs apart: frames kept
        figures = c.save()
        with Image.open(figures["path"]) as gif:
            assert gif.n_frames == len(c.frames) == figures["frames"]


# -- the soak's progress ----------------------------------------------------------------------------------
def test_soak_progress_is_a_bar_on_a_terminal_and_plain_lines_elsewhere(capsys):
    """Off a terminal one plain line per report; on one (rich decides) a bar that ends at 100 %."""
    lines = []
    plain = soak.make_progress(0.0, Console(file=io.StringIO(), force_terminal=False))
    assert isinstance(plain, soak.LineProgress)
    plain.log = lambda text, flush=False: lines.append(text)
    result = soak.soak_scene("springs", 40, 64, None, 0.0, plain)
    assert result["finite"] and result["ticks"] >= 40
    assert lines and all(line.startswith("  springs: ") and line.endswith("finite") for line in lines)
    screen = io.StringIO()
    bar = soak.make_progress(0.0, Console(file=screen, force_terminal=True, width=80))
    assert isinstance(bar, soak.BarProgress)
    assert soak.soak_scene("springs", 40, 64, None, 0.0, bar)["finite"]
    text = screen.getvalue()
    assert "springs" in text and "100%" in text and "ticks/s" in text and "finite" in text
    assert capsys.readouterr().out == ""  # nothing went around the progress object


# -- scripted input has its effect in the world -------------------------------------------------------
def test_fountain_emits_at_the_scripted_pointer(offscreen, tmp_path):
    script = write_script(tmp_path, {"pointer": [[0, 0.25, 0.3], [5, 0.25, 0.3], [6, 0.75, 0.5], [9, 0.75, 0.5]],
                                     "keys": [[7, "g"]]})
    r = offscreen(Fountain, "--frames", "10", "--every", "10", "--script", script)
    view = r.scene.view
    assert int(r.rows[0]["emitted_now"]) == 0  # frame 0 follows no simulated time: nothing is owed
    for row in r.rows[1:]:
        f = int(row["frame"])
        want = view.to_world((0.25, 0.3) if f <= 5 else (0.75, 0.5))
        assert int(row["emitted_now"]) > 0
        # the particles emitted this frame are in the world near the pointer (they flew < 1/60 s)
        assert abs(float(row["emit_x"]) - want[0]) < 0.25 and abs(float(row["emit_y"]) - want[1]) < 0.25
        assert int(row["gravity"]) == (1 if f < 7 else 0)
    assert int(r.rows[-1]["emitted"]) == sum(int(row["emitted_now"]) for row in r.rows)
    # 3,000 particles over a 2.3 s flight allow 1,300 /s, not the default 30,000: none is recycled in mid-air
    assert r.scene.rate == r.scene.rates.high == pytest.approx(3000 / r.scene.flight_s)
    assert r.scene.rate < Fountain.default_rate
    assert int(r.rows[-1]["alive"]) == int(r.rows[-1]["emitted"]) < r.scene.world.count


def test_fountain_recycles_oldest_first():
    opts = app.Options(particles=1000, integrator="euler", delta=1 / 240, size=(200, 150))
    scene = Fountain(opts)
    try:
        scene.rate = 600 * 60  # 600 per frame: the second frame must recycle the 200 oldest
        scene.world.simulate(1 / 60)  # emission is owed for simulated time only
        scene.before_simulate(1 / 60)
        first = scene.last_ids.copy()
        scene.world.simulate(1 / 60)
        scene.after_simulate()
        scene.before_simulate(1 / 60)
        second = scene.last_ids
        assert len(first) == len(second) == 600
        assert len(np.intersect1d(first, second)) == 200
        now = scene.world.tick_time  # born at random times within the interval owed
        assert np.all((scene.born[second] <= now) & (scene.born[second] >= now - 1 / 60 - 1e-12))
    finally:
        scene.close()


def test_fountain_emits_its_rate_per_simulated_second(offscreen):
    """1 ms ticks, at most 12 a frame: off screen's 1/60 s frames need 16.7, so the cap drops part of
    each frame (slow motion); the emission still follows simulated time: rate x tick_time."""
    r = offscreen(Fountain, "--frames", "30", "--every", "30", "--delta", "0.001", "--particles", "20000",
                  "--size", "640x480")  # the HUD's long lines (small images get short ones)
    rows = r.rows
    cap = Fountain.max_ticks_per_frame
    assert all(int(row["ticks"]) == cap for row in rows)  # the cap binds every frame
    emitted = int(rows[-1]["emitted"]) - int(rows[1]["emitted"])
    simulated = float(rows[-2]["tick_time"]) - float(rows[0]["tick_time"])  # emission lags a frame
    assert emitted / simulated == pytest.approx(r.scene.rate, rel=0.01)
    # honest slow motion: cap x 1 ms simulated per 1/60 s frame, the rest counted as dropped
    assert float(rows[-1]["sim_ratio"]) == pytest.approx(cap * 0.001 * 60, rel=0.01)  # remainders carried
    assert float(rows[-1]["dropped_time"]) == pytest.approx(30 * (1 / 60 - cap * 0.001), abs=1e-3)
    # the HUD gives the recent drop rate (ticks per second of the clock) and what drops them, not a total
    rate = 60 * (1 / 60 - cap * 0.001) / 0.001
    assert float(rows[-1]["dropped_per_s"]) == pytest.approx(rate, rel=0.02)
    assert r.app.time_lines() == [f"slow motion x{r.app.sim_ratio:.2f} (simulated / real)",
                                  f"{r.app.dropped_rate():,.0f} ticks/s dropped (cap {cap}/frame)"]
    assert set(r.app.time_lines()) <= set(r.app.hud_lines())
    assert r.summary["sim_ratio"] == pytest.approx(cap * 0.06, rel=0.02) and r.summary["dropped_time"] > 0


def test_charges_pointer_charge_follows_buttons_and_keys(offscreen, tmp_path):
    script = write_script(tmp_path, {"pointer": [[0, 0.2, 0.8], [8, 0.6, 0.4]],
                                     "hold": [["LMB", 1, 2], ["RMB", 3, 4], ["MMB", 5, 6]], "keys": [[7, "+"]]})
    r = offscreen(Charges, "--frames", "9", "--every", "9", "--script", script)
    q = [float(row["pointer_charge"]) for row in r.rows]
    s = Charges.default_pointer_charge
    assert q == [0, s, s, -s, -s, 0, 0, s, s]
    assert float(r.rows[-1]["pointer_x"]) == pytest.approx(r.scene.view.to_world((0.6, 0.4))[0], abs=1e-5)
    assert r.scene.pointer.charge == s  # the world's generator, not only the stats
    # the walls: a particle pushed out through the box's right border comes back inside, moving left
    world = r.scene.world
    (left, bottom), (right, top) = Charges.box
    world.respawn([3], [[right + 0.1, 0.0]], [[2.0, 0.5]])
    r.scene.after_simulate()
    assert world.positions()[3] == pytest.approx([right - 0.1, 0.0])
    assert world.velocities()[3] == pytest.approx([-2.0 * Charges.restitution, 0.5])
    x = world.positions()
    assert np.all((x >= [left, bottom]) & (x <= [right, top]))


def test_springs_mouse_drags_the_network(offscreen, tmp_path):
    script = write_script(tmp_path, {"pointer": [[0, 0.5, 0.2], [2, 0.5, 0.2], [20, 0.5, 0.02]],
                                     "hold": [["LMB", 2, 20]]})
    r = offscreen(Springs, "--frames", "22", "--every", "22", "--script", script)
    rows = r.rows
    grabbed = int(rows[2]["dragged"])
    assert grabbed >= 0 and int(rows[-1]["dragged"]) == -1  # released after frame 19
    y_start, y_end = float(rows[2]["dragged_y"]), float(rows[19]["dragged_y"])
    assert y_end < y_start - 0.05, "the dragged particle follows the pointer down"
    assert r.scene.mouse.stiffness[0] == 0.0 and r.scene.mouse.ids[0] == grabbed
    # keys 1..N pick tq.INTEGRATORS, read at run time (a 7th integrator gets key 7)
    for k, name in enumerate(tq.INTEGRATORS[:9]):
        r.scene.handle(InputState(pressed=(str(k + 1),)), np.zeros(2), False)
        assert r.scene.world.integrator == name
    assert f"1-{len(tq.INTEGRATORS[:9])}" in dict(Springs.controls)


def test_springs_divergence_is_a_lesson(offscreen, capsys):
    """Explicit Euler on the cloth: slowed down so its growth shows (the energy climbs over many
    frames), then stopped with the last sane frame kept, one z figure in the HUD, the alert and
    stderr, advice, and u back to the last stable parameters."""
    r = offscreen(Springs, "--frames", "400", "--every", "400", "--integrator", "euler")
    assert r.status == 1
    rows = r.rows
    assert rows[-1]["diverged"] == "1" and 60 < len(rows) < 400  # more than a second of frames of growth
    assert float(rows[-2]["sim_ratio"]) < 0.1 and rows[-2]["stable"] == "0"
    z = r.scene.z()
    figure = f"z = w_max dt = {z:.2f}"
    assert figure in capsys.readouterr().err and figure in r.app.alert
    assert any(line.startswith(figure) for line in r.app.hud_lines())
    assert "DIVERGED" in r.app.alert and "press r" in r.app.alert and "implicit_euler" in r.app.alert
    # the painter kept the last frame within the springs' limit: finite, near the view
    pos = r.scene.painter.pos.to_numpy()[:r.scene.world.count]
    assert np.all(np.isfinite(pos)) and np.abs(pos - 0.5).max() <= r.scene.exploded_views == 1.0
    # u: the last stable parameters (the defaults here) and fresh particles
    r.scene.handle(InputState(pressed=("u",)), np.zeros(2), False)
    assert r.scene.reset_requested and r.scene.world.integrator == Springs.default_integrator
    r.app.reset()
    assert r.app.alert is None and r.scene.stable() and np.all(np.isfinite(r.scene.world.positions()))


def test_springs_stability_line_accounts_for_damping():
    """docs/theory.md#damped-semi-implicit-euler: z^2 <= 2 (1 + c), c = damping ** dt; five presses
    of left from 0.5 land on exactly 0, where the bound is sqrt(2) (gradient descent)."""
    scene = Springs(app.Options(particles=150, integrator="semi_implicit_euler", delta=1 / 240, size=(200, 150)))
    try:
        assert scene.stability_limit() == pytest.approx(np.sqrt(2 * (1 + 0.5 ** (1 / 240))))
        for _ in range(5):
            scene.handle(InputState(pressed=("left",)), np.zeros(2), False)
        assert scene.world.damping == 0.0
        assert scene.stability_limit() == pytest.approx(np.sqrt(2))
        scene.world.damping = 1.0
        assert scene.stability_limit() == pytest.approx(2.0)
        k = ((1.7 * 240) ** 2 * scene.mass - scene.pin_stiffness) / scene.lambda_unit
        scene.set_stiffness(network=k)  # z = 1.7, between sqrt(2) and 2: stable only with some damping
        z = scene.z()
        scene.world.damping = 0.0
        assert np.sqrt(2) < z < 2 and not scene.stable() and "UNSTABLE" in "".join(scene.hud())
        scene.world.damping = 1.0
        assert scene.stable()
        scene.world.integrator = "verlet"  # Verlet and Forest-Ruth keep their limits
        assert scene.stability_limit() == tq.STABILITY_LIMIT["verlet"]
    finally:
        scene.close()


# -- generators, renderers ----------------------------------------------------------------------------
def test_fallback_forced_by_environment(monkeypatch, capsys):
    monkeypatch.setenv(render.RENDERER_ENV, "fallback")
    args = cli.parse_args(Charges, ["--offscreen"])
    assert args.renderer == "fallback"
    r = render.make_renderer(args.renderer, "t", (64, 64), True)
    try:
        assert isinstance(r, render.FallbackRenderer)
    finally:
        r.close()
    assert "fallback" in capsys.readouterr().out
    assert cli.parse_args(Charges, ["--renderer", "auto"]).renderer == "auto"  # the flag wins


def test_missing_vulkan_falls_back_with_one_line(monkeypatch, capsys):
    def no_vulkan(*_args, **_kwargs):
        raise RuntimeError("Vulkan must be available for GGUI")

    monkeypatch.setattr(render.GGUIRenderer, "__init__", no_vulkan)
    r = render.make_renderer("auto", "t", (64, 64), True)
    try:
        assert isinstance(r, render.FallbackRenderer)
    finally:
        r.close()
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "Vulkan" in out[0] and "mesa-vulkan-drivers" in out[0]
    with pytest.raises(RuntimeError, match="GGUI cannot start"):
        render.make_renderer("ggui", "t", (64, 64), True)


# -- input scripts and the command line ----------------------------------------------------------------
def test_scripted_input_interpolates_and_holds():
    s = ScriptedInput({"pointer": [[0, 0.0, 0.0], [10, 1.0, 0.5]], "hold": [["LMB", 2, 4]],
                       "keys": [[3, "G"], [3, " "]]})
    assert s.poll(5).pointer == pytest.approx((0.5, 0.25))
    assert s.poll(20).pointer == pytest.approx((1.0, 0.5))
    assert s.poll(2).pressed == ("LMB",) and "LMB" in s.poll(3).held and not s.poll(4).held
    assert s.poll(3).pressed == ("g", "space")


@pytest.mark.parametrize("bad", [{"pointer": [[0, 1]]}, {"hold": [["XMB", 0, 1]]}, {"keys": [[0, 5]]}, {"mouse": []}, []])
def test_bad_scripts_are_rejected(bad):
    with pytest.raises(ValueError):
        check_script(bad)


@pytest.mark.parametrize("argv", [["--frames", "x"], ["--particles", "0"], ["--size", "10x10"], ["--size", "big"],
                                  ["--delta", "-1"], ["--delta", "nan"], ["--every", "0"], ["--integrator", "nope"],
                                  ["--arch", "tpu"], ["--bogus"], ["--offscreen", "--frames", "0"],
                                  ["--script", "/nonexistent.json"], ["--gif", "clip.gif"],
                                  ["--offscreen", "--gif", "clip.png"]])
def test_bad_flags_give_one_line_and_status_2(argv, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.parse_args(Fountain, argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0]


def test_bad_script_file_gives_one_line(tmp_path, capsys):
    path = write_script(tmp_path, {"keys": [[0]]})
    with pytest.raises(SystemExit) as exit_info:
        cli.parse_args(Fountain, ["--script", path])
    assert exit_info.value.code == 2 and len(capsys.readouterr().err.strip().splitlines()) == 1


@pytest.mark.parametrize("name", list(SCENES))
def test_help_documents_every_option_and_control(name, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli.parse_args(SCENES[name], ["--help"])
    assert exit_info.value.code == 0
    text = capsys.readouterr().out
    for action in cli.build_parser(SCENES[name])._actions:
        for flag in action.option_strings:
            assert flag in text
    for key, _ in app.COMMON_CONTROLS + tuple(SCENES[name].controls):
        assert key in text


def test_docs_controls_tables_match_help():
    """docs/gallery/README.md (the README's controls table) lists exactly the controls of --help."""
    text = open(os.path.join(os.path.dirname(__file__), "..", "docs", "gallery", "README.md")).read()
    sections = text.split("## Controls", 1)[1].split("\n### ")

    def rows(section):
        return [tuple(c.strip() for c in line.strip("|").split(" | ")) for line in section.splitlines()
                if line.startswith("| ") and not line.startswith("| key |")]

    assert rows(sections[0]) == list(app.COMMON_CONTROLS)
    tables = {sec.splitlines()[0].strip(): rows(sec) for sec in sections[1:]}
    assert tables == {cls.title: list(cls.controls) for cls in SCENES.values()}


def test_cli_bad_flag_in_a_subprocess():
    env = dict(os.environ, PYTHONPATH=os.getcwd())
    r = subprocess.run([sys.executable, "-m", "scenes.charges", "--particles", "-3"], capture_output=True,
                       text=True, timeout=120, env=env)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def unreachable_display() -> str:
    """A display name no X server answers on here (no socket, no lock file)."""
    number = next(n for n in range(99, 200) if not os.path.exists(f"/tmp/.X11-unix/X{n}")
                  and not os.path.exists(f"/tmp/.X{n}-lock"))
    return f":{number}"


@pytest.mark.parametrize("name", list(SCENES))
def test_window_without_a_reachable_display_says_so_and_exits_2(name, monkeypatch, capsys):
    """Taichi would end the process ("cannot initialize GLFW"): the display is probed first."""
    monkeypatch.setenv("DISPLAY", unreachable_display())
    assert cli.run(SCENES[name], ["--frames", "3"], init=False) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot open a window" in err[0] and "cannot be reached" in err[0]
    assert "--offscreen" in err[0]


def test_make_demo_with_an_unreachable_display_renders_off_screen(tmp_path):
    """DISPLAY=:99 make demo: one line says no window can open, then all three scenes are rendered
    off screen; make passes ARGS to the demo."""
    env = dict(os.environ, DISPLAY=unreachable_display(), PYTHONPATH=os.getcwd())
    env.pop(render.RENDERER_ENV, None)
    args = ["--frames", "1", "--out", str(tmp_path), "--size", "160x120"]
    command = ["make", "-s", "demo", "ARGS=" + " ".join(args)]
    if subprocess.run(["make", "-q", "venv"], capture_output=True).returncode != 0:
        command = [sys.executable, "-m", "scenes.demo", *args]  # make would (re)install the .venv first
    r = subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    said = [line for line in r.stdout.splitlines() if "cannot open a window" in line]
    assert len(said) == 1 and "off screen" in said[0] and "cannot be reached" in said[0]
    for name in SCENES:
        summary = json.loads((tmp_path / name / f"{name}_summary.json").read_text())
        assert summary["size"] == [160, 120]  # the scene flag from ARGS reached the scenes
        assert (tmp_path / name / f"{name}_00000.png").exists()


def test_demo_on_a_bare_machine(tmp_path):
    """make demo without a display or a Vulkan driver (the loader is pointed at none): each scene
    says in one line that GGUI is unavailable and how to get it, and the fallback writes its frames."""
    env = dict(os.environ, PYTHONPATH=os.getcwd(), VK_ICD_FILENAMES=str(tmp_path / "none.json"),
               VK_DRIVER_FILES=str(tmp_path / "none.json"))
    for name in ("DISPLAY", "WAYLAND_DISPLAY", render.RENDERER_ENV):
        env.pop(name, None)
    r = subprocess.run([sys.executable, "-m", "scenes.demo", "--frames", "1", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=600, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    lines = [line for line in r.stdout.splitlines() if line.startswith("renderer:")]
    assert len(lines) == 3 and all("GGUI unavailable" in x and "mesa-vulkan-drivers" in x for x in lines)
    for name in SCENES:
        assert json.loads((tmp_path / name / f"{name}_summary.json").read_text())["renderer"] == "fallback"
        assert (tmp_path / name / f"{name}_00000.png").exists()
    assert str(tmp_path) in r.stdout.splitlines()[-1]  # it says where the frames are


# -- the charges' Coulomb tree ---------------------------------------------------------------------------
def test_charges_theta_flag_reaches_the_scene_and_bad_values_are_refused(capsys):
    assert cli.options_from(cli.parse_args(Charges, ["--offscreen"])).extra["theta"] == SCENE_THETA
    assert cli.options_from(cli.parse_args(Charges, ["--offscreen", "--theta", "0.5"])).extra["theta"] == 0.5
    for bad in ("-0.1", "nan", "inf", "1.5", "abc"):
        with pytest.raises(SystemExit) as exit_info:
            cli.parse_args(Charges, ["--theta", bad])
        err = capsys.readouterr().err.strip().splitlines()
        assert exit_info.value.code == 2 and len(err) == 1 and "--theta" in err[0], (bad, err)


class ThetaGui:
    """A stand-in for GGUI's sub-window: the theta slider answers ``theta``, every other widget
    keeps its value."""

    def __init__(self, theta):
        self.theta = theta

    def slider_float(self, name, value, low, high):
        return self.theta if "theta" in name else value

    def checkbox(self, name, value):
        return value

    def button(self, name):
        return False


def test_charges_hud_slider_sets_theta():
    """The HUD's theta slider switches the pairs between the tree and the exact sum (an array
    write), and the HUD says which."""
    scene = Charges(app.Options(particles=2100, integrator="semi_implicit_euler", delta=1 / 60, size=(200, 150)))
    try:
        assert scene.pairs.theta == SCENE_THETA and scene.tree_on
        assert f"pairs: tree, theta {SCENE_THETA:.2f}" in scene.hud()
        scene.widgets(panel.PanelUI(ThetaGui(0.0), 350))
        assert scene.pairs.theta == 0.0 and not scene.tree_on and "pairs: exact sum" in scene.hud()
        scene.widgets(panel.PanelUI(ThetaGui(0.55), 350))
        assert scene.pairs.theta == 0.55 and scene.tree_on
        scene.world.run(2)
        assert np.isfinite(scene.world.positions()).all()
    finally:
        scene.close()
