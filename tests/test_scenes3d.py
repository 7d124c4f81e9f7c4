"""The 3-D scenes (``--dim 3``) off screen: frames that show the scene where the camera projects it,
from the default camera and after an orbit, with the software renderer (no Vulkan needed) and the
ti.GUI fallback; the same input gives the same image bits; the camera in the stats; the fountain
emits ``rate`` particles per simulated second from the point under the pointer on the ground; the
charges' pointer sits on the plane through the box's centre facing the camera and takes the 2-D
buttons; the cloth grabbed through the pick ray follows the pointer, and stays stable with
implicit Euler at the stiffness cap.
"""
import math
import os

import numpy as np
import pytest

from scenes import cli
from scenes.charges import Charges, Charges3D
from scenes.fountain import Fountain, Fountain3D
from scenes.input import InputState
from scenes.springs import STIFFNESS, Springs, Springs3D
from offscreen import H, W, load

SCENES = {"fountain": Fountain3D, "charges": Charges3D, "springs": Springs3D}


def script(tmp_path, keys) -> str:
    path = tmp_path / "script.json"
    path.write_text('{"keys": %s}' % str(keys).replace("'", '"'))
    return str(path)


@pytest.mark.parametrize("renderer", ["splat", "fallback", "ggui"])
@pytest.mark.parametrize("orbit", [False, True])
@pytest.mark.parametrize("name", list(SCENES))
def test_frames_show_the_scene_where_the_camera_puts_it(offscreen, tmp_path, name, orbit, renderer, ggui_available):
    """ggui: GGUI's own 3-D scene, whose camera must agree with the one the scene picks with."""
    if renderer == "ggui" and not ggui_available:
        pytest.skip("GGUI needs Vulkan (apt-get install mesa-vulkan-drivers)")
    argv = ["--frames", "6", "--every", "5", "--no-hud"]
    if orbit:  # a quarter turn and a tilt before the frames are written
        argv += ["--script", script(tmp_path, [[0, "d"]] * 1 + [[1, "d"], [2, "d"], [3, "e"], [4, "q"], [4, "q"]])]
    r = offscreen(SCENES[name], *argv, renderer=renderer)
    assert r.status == 0 and r.scene.world.dim == 3
    row = r.rows[-1]
    assert float(row["cam_yaw"]) == pytest.approx((SCENES[name].camera_pose[0] + (math.radians(30) if orbit else 0))
                                                   % (2 * math.pi))
    img = load(tmp_path / f"{name}_00005.png")
    assert img.shape == (H, W, 3)
    background = np.round(np.asarray(SCENES[name].background) * 255).astype(int)
    lit = np.any(np.abs(img - background) > 30, axis=2)
    assert 0.002 < lit.mean() < 0.9, "the frame is blank or all foreground"
    # the particles in front of the camera and inside the image are drawn at their projected pixel
    x = r.scene.world.render_positions()
    uv, z = r.scene.camera.to_screen(x), r.scene.camera.project(x)[1]
    inside = np.all((uv > 0.03) & (uv < 0.97), axis=1) & (z > 0)
    assert inside.sum() >= 20
    cols, rows = (uv[inside, 0] * W).astype(int), ((1 - uv[inside, 1]) * H).astype(int)
    near = np.zeros(inside.sum(), bool)
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            near |= lit[np.clip(rows + dr, 0, H - 1), np.clip(cols + dc, 0, W - 1)]
    assert near.mean() > 0.97


def test_the_same_input_gives_the_same_image_bits(offscreen, tmp_path):
    runs = [offscreen(Charges3D, "--frames", "4", "--every", "3", out=tmp_path / str(k)) for k in range(2)]
    a, b = (load(tmp_path / str(k) / "charges_00003.png") for k in range(2))
    assert np.array_equal(a, b)
    assert [row["hud_text"] for row in runs[0].rows] == [row["hud_text"] for row in runs[1].rows]


def test_the_3d_fountain_emits_rate_per_simulated_second_at_the_pointer(offscreen):
    r = offscreen(Fountain3D, "--frames", "40", "--every", "40")
    s, w = r.scene, r.scene.world
    emitted = [int(row["emitted"]) for row in r.rows]
    times = [float(row["tick_time"]) for row in r.rows]
    # a frame emits for the ticks of the frames before it (the carry holds the fraction)
    assert 0 < s.rate < s.default_rate and times[-1] > 0.6
    for k in (10, 25, 39):
        assert emitted[k] == pytest.approx(s.rate * times[k - 1], abs=1.0)
    # the emitter is the ground point under the pointer, and the newest particles start near it
    last = r.rows[-1]
    ground = s.camera.on_plane(s.camera.to_screen(s.emitter), (0, 0, 0), normal=(0, 1, 0))
    assert np.allclose(ground, s.emitter, atol=1e-6) and s.emitter[1] == 0.0
    newest = s.last_ids
    assert len(newest) > 0
    start = w.render_positions()[newest]
    assert np.all(np.hypot(start[:, 0] - s.emitter[0], start[:, 2] - s.emitter[2]) < 0.5)
    assert float(last["pointer_z"]) == pytest.approx(s.emitter[2], abs=1e-4)
    # in flight they rise in the cone: up, and no faster sideways than the cone allows
    v = w.velocities()[s.born > -np.inf]
    up = v[:, 1] > 0
    assert up.mean() > 0.3
    sideways = np.hypot(v[up, 0], v[up, 2])
    assert np.all(sideways <= s.speed_range[1] * math.sin(s.cone) + 1e-3)


def test_the_3d_fountain_recycles_particles_below_the_ground(offscreen):
    r = offscreen(Fountain3D, "--frames", "200", "--every", "200", particles=2000)
    s = r.scene
    x = s.world.render_positions()
    alive = s.born > -np.inf
    assert s.emitted > 2000  # the pool went round
    assert np.all(x[alive, 1] > -0.5)  # nothing counted in flight is far below the ground


def test_the_charges_pointer_sits_on_the_plane_facing_the_camera(offscreen):
    r = offscreen(Charges3D, "--frames", "2")
    s = r.scene
    centre = np.zeros(3)
    for pointer in ((0.55, 0.5), (0.7, 0.3), (0.4, 0.8)):
        s.handle(InputState(pointer, frozenset(), ()), np.array(pointer), False)
        p = np.asarray(s.pointer.position)
        assert abs((p - centre) @ s.camera.forward) < 1e-6 or np.any(np.abs(p) >= 1.0 - 1e-9)
        if np.all(np.abs(p) < 1.0):
            assert np.allclose(s.camera.to_screen(p), pointer, atol=1e-6)
    s.handle(InputState((0.5, 0.5), frozenset(), ("LMB",)), np.array((0.5, 0.5)), False)
    assert s.pointer.charge == Charges.default_pointer_charge
    s.handle(InputState((0.5, 0.5), frozenset({"RMB"}), ("RMB",)), np.array((0.5, 0.5)), False)
    s.handle(InputState((0.5, 0.5), frozenset(), ()), np.array((0.5, 0.5)), False)  # a click: released in place
    assert s.pointer.charge == -Charges.default_pointer_charge
    yaw = s.camera.yaw
    s.handle(InputState((0.5, 0.5), frozenset({"RMB"}), ("RMB",)), np.array((0.5, 0.5)), False)
    s.handle(InputState((0.7, 0.5), frozenset({"RMB"}), ()), np.array((0.7, 0.5)), False)
    s.handle(InputState((0.7, 0.5), frozenset(), ()), np.array((0.7, 0.5)), False)  # a drag: the camera's
    assert s.camera.yaw != yaw and s.pointer.charge == -Charges.default_pointer_charge
    for key, q in (("c", 0.0), ("z", 1.0), ("x", -1.0), ("0", 0.0)):
        s.handle(InputState((0.5, 0.5), frozenset(), (key,)), np.array((0.5, 0.5)), False)
        assert s.pointer.charge == q * Charges.default_pointer_charge


def test_the_cloth_follows_the_pointer_through_the_pick_ray(offscreen):
    r = offscreen(Springs3D, "--frames", "100", "--every", "100")
    rows = r.rows
    held = [row for row in rows if int(row["dragged"]) >= 0]
    assert len(held) >= 80  # grabbed at frame 10 through the ray, held to frame 100
    last = held[-1]
    anchor = np.array([float(last[f"anchor_{c}"]) for c in "xyz"])
    dragged = np.array([float(last[f"dragged_{c}"]) for c in "xyz"])
    first = np.array([float(held[0][f"anchor_{c}"]) for c in "xyz"])
    start = np.array([float(held[0][f"dragged_{c}"]) for c in "xyz"])
    assert np.linalg.norm(first - start) < 0.1  # grabbed where it was (it falls on in its first frame)
    assert np.linalg.norm(anchor - first) > 0.3  # the pointer moved the anchor ...
    pull = (anchor - first) / np.linalg.norm(anchor - first)
    assert (dragged - start) @ pull > 0.08  # ... and the particle followed it (the cloth holds it back)


def test_the_cloth_is_stable_with_implicit_euler_at_the_stiffness_cap(offscreen):
    r = offscreen(Springs3D, "--frames", "2", "--integrator", "implicit_euler", particles=400)
    s, w = r.scene, r.scene.world
    s.set_stiffness(network=STIFFNESS.high, pins=10_000.0)
    assert s.z() > 2.0  # far beyond every explicit integrator's limit
    e0 = w.energy()["total"]
    for _ in range(240):  # 1 s at 1/240 s
        w.simulate(1 / 240)
    x = w.positions()
    assert np.all(np.isfinite(x))
    assert w.energy()["total"] <= e0 + 1e-6  # damped and dissipative: no energy is created
    pairs = s.painter.lines.to_numpy()[:2 * s.painter.n_lines].reshape(-1, 2)  # the structural springs
    rest = np.linalg.norm(s.x0[pairs[:, 0]] - s.x0[pairs[:, 1]], axis=1)
    strain = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) / rest - 1
    assert np.abs(strain).max() < 0.05  # stiff, and no spring blown up
    assert s.world.solver.converged


def test_dim_flag_and_help(capsys):
    assert cli.scene_class(Fountain, ["--dim", "3"]) is Fountain3D
    assert cli.scene_class(Fountain, []) is Fountain and cli.scene_class(Springs, ["--dim=3"]) is Springs3D
    with pytest.raises(SystemExit) as exc:
        cli.parse_args(Fountain, ["--dim", "4"])
    assert exc.value.code == 2
    assert "--dim" in capsys.readouterr().err
    text = cli.build_parser(Springs).format_help()
    assert "--dim" in text and "splat" in text and "RMB drag" in text and "v  " in text


def test_gallery_lists_the_3d_controls_of_help():
    """docs/gallery/README.md's 3-D section has exactly the camera's and each 3-D scene's controls."""
    from scenes.camera import CAMERA_CONTROLS

    text = open(os.path.join(os.path.dirname(__file__), "..", "docs", "gallery", "README.md")).read()
    section = text.split("## In 3-D", 1)[1].split("\n## ", 1)[0]

    def rows(part):
        return [tuple(c.strip() for c in line.strip("|").split(" | ")) for line in part.splitlines()
                if line.startswith("| ") and not line.startswith("| key |") and " | " in line]

    camera = section.split("### The camera", 1)[1].split("\n### ", 1)[0]
    assert rows(camera) == list(CAMERA_CONTROLS)
    tables = {part.splitlines()[0].replace(" in 3-D", "").strip(): rows(part)
              for part in section.split("\n#### ")[1:]}
    assert tables == {cls.title: [r for r in cls.controls if r not in CAMERA_CONTROLS] for cls in SCENES.values()}
    for cls in SCENES.values():
        assert set(CAMERA_CONTROLS) <= set(cls.controls)


def test_the_3d_charges_take_the_tree_above_exact_max():
    from taichi_quantum.forces.tree import EXACT_MAX

    args = cli.parse_args(Charges3D, ["--offscreen", "--particles", str(EXACT_MAX + 2)])
    scene = Charges3D(cli.options_from(args))
    try:
        assert scene.world.dim == 3 and scene.pairs.theta > 0
        assert scene.tree_on  # as in 2-D: more than EXACT_MAX charges and theta > 0 (nothing ticked here)
    finally:
        scene.close()
