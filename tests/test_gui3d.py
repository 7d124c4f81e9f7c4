"""The 3-D scenes in real windows under Xvfb (software Vulkan for GGUI's window; the software renderer
draws), driven by xdotool: every camera key moves the camera as its row in ``--help`` says (the
camera is in the per-frame log), the right button drags an orbit and clicks a negative charge, the
middle button pans, shift and the right button zoom, v resets; the 3-D fountain follows the pointer
on the ground, the cloth is grabbed through the pick ray; a resized window refits the camera and
keeps drawing. The frames are counted from the log, never timed.
"""
import math
import os
import shutil
import time

import numpy as np
import pytest
from PIL import Image

from scenes.camera import Camera
from scenes.charges import Charges
from scenes.springs import Springs3D
from windows import Window, renderer_or_skip

pytestmark = [pytest.mark.gui,
              pytest.mark.skipif(not (shutil.which("Xvfb") and shutil.which("xdotool")),
                                 reason="needs Xvfb and xdotool (apt-get install xvfb xdotool)")]

W, H = 480, 360  # the window size the tests' pixels are chosen for


class Window3D(Window):
    """A 3-D scene in a real window: GGUI's (without Vulkan the test is skipped)."""

    def __init__(self, display, tmp_path, scene, *argv):
        super().__init__(display, tmp_path, scene, "--dim", "3", *argv, size=(W, H))
        renderer_or_skip(self, "ggui")

    def tap(self, name: str) -> dict:
        """Press the key ``name``; the row after it."""
        self.key(name)
        return self.settle()

    def drag(self, button: int, start, end, steps: int = 6, shift: bool = False) -> dict:
        """Press ``button`` at ``start``, move to ``end`` over a few frames, release."""
        self.move(*start)
        self.settle(2)
        if shift:
            self.xdotool("keydown", "--window", self.id, "shift")
        self.xdotool("mousedown", "--window", self.id, str(button))
        self.settle(2)
        for k in range(1, steps + 1):
            self.move(round(start[0] + (end[0] - start[0]) * k / steps), round(start[1] + (end[1] - start[1]) * k / steps))
            self.settle(1)
        self.xdotool("mouseup", "--window", self.id, str(button))
        if shift:
            self.xdotool("keyup", "--window", self.id, "shift")
        return self.settle()


def cam(row) -> dict:
    return {k: float(row[f"cam_{k}"]) for k in ("yaw", "pitch", "distance", "target_x", "target_y", "target_z")}


def test_every_camera_key_moves_the_camera(display, tmp_path):
    win = Window3D(display, tmp_path, "charges", "--particles", "300", "--no-hud")
    try:
        home = cam(win.settle())
        step = math.radians(10)
        turns = {"a": ("yaw", -step), "d": ("yaw", step), "q": ("pitch", -step), "e": ("pitch", step)}
        for key, (what, by) in turns.items():
            before = cam(win.settle(1))
            after = cam(win.tap(key))
            change = (after[what] - before[what] + math.pi) % (2 * math.pi) - math.pi if what == "yaw" else \
                after[what] - before[what]
            assert change == pytest.approx(by, abs=1e-5), key
        for key, factor in (("t", 1 / 1.25), ("y", 1.25)):
            before = cam(win.settle(1))
            assert cam(win.tap(key))["distance"] == pytest.approx(before["distance"] * factor, rel=1e-5), key
        for key in ("j", "l", "k", "o"):
            before = cam(win.settle(1))
            after = cam(win.tap(key))
            moved = math.dist([before[f"target_{c}"] for c in "xyz"], [after[f"target_{c}"] for c in "xyz"])
            assert moved > 0.01 and after["yaw"] == before["yaw"], key  # a pan moves the target only
        reset = cam(win.tap("v"))
        assert reset == pytest.approx(home)
        assert float(win.settle()["pointer_charge"]) == 0.0  # none of the camera keys is the scene's
    finally:
        assert win.quit() == 0


def test_mouse_orbits_pans_zooms_and_right_click_charges(display, tmp_path):
    win = Window3D(display, tmp_path, "charges", "--particles", "300", "--no-hud")
    try:
        home = cam(win.settle())
        orbit = cam(win.drag(3, (200, 180), (300, 150)))
        assert orbit["yaw"] != home["yaw"] and orbit["pitch"] != home["pitch"]
        assert float(win.settle()["pointer_charge"]) == 0.0  # a drag is the camera's, not a click
        panned = cam(win.drag(2, (240, 180), (180, 180)))
        assert panned["yaw"] == orbit["yaw"] and panned["target_x"] != orbit["target_x"]
        zoomed = cam(win.drag(3, (240, 250), (240, 150), shift=True))
        assert zoomed["distance"] < panned["distance"] and zoomed["yaw"] == panned["yaw"]
        win.move(240, 180)
        win.settle(2)
        win.xdotool("click", "--window", win.id, "3")
        assert float(win.settle()["pointer_charge"]) == -Charges.default_pointer_charge
        win.xdotool("click", "--window", win.id, "1")
        row = win.settle()
        assert float(row["pointer_charge"]) == Charges.default_pointer_charge
        assert cam(row) == pytest.approx(zoomed)  # clicks leave the camera where it is
    finally:
        assert win.quit() == 0


def test_fountain_follows_the_pointer_on_the_ground_and_the_window_resizes(display, tmp_path):
    win = Window3D(display, tmp_path, "fountain", "--particles", "20000", "--no-hud")
    try:
        xs = []
        for x in (140, 340):
            win.move(x, 250)
            xs.append(float(win.settle(6)["pointer_x"]))
        assert xs[1] > xs[0] + 0.3  # right on the screen is right on the ground (camera's right: +x at yaw ~30)
        assert win.tap("c")["colour"] == "speed"
        before = int(win.settle()["frame"])
        win.xdotool("windowsize", win.id, "640", "400")
        deadline = time.time() + 30
        while "640x400" not in win.xdotool("getwindowgeometry", win.id) and time.time() < deadline:
            time.sleep(0.1)
        rows = win.wait_rows(len(win.rows()) + 10)
        assert int(rows[-1]["frame"]) >= before + 10  # still drawing after the resize
        win.tap("p")  # a screenshot of the resized window
        pngs = sorted(p for p in os.listdir(tmp_path) if p.startswith("fountain_screenshot"))
        assert pngs, win.output.read_text()
        img = Image.open(tmp_path / pngs[-1])
        assert img.size == (640, 400)
        assert len(np.unique(np.asarray(img.convert("L")))) > 8  # the scene, not a blank frame
    finally:
        assert win.quit() == 0


def test_cloth_grabbed_through_the_pick_ray_follows_the_mouse(display, tmp_path):
    win = Window3D(display, tmp_path, "springs", "--particles", "400", "--no-hud")
    try:
        win.settle(60)  # the cloth falls and hangs from its pins along the back edge (z = -1.2 m)
        row = win.settle(2)
        c = cam(row)  # the scene's own camera, from the log (--no-hud: it fills the window)
        camera = Camera((c["target_x"], c["target_y"], c["target_z"]), c["distance"], c["yaw"], c["pitch"],
                        size=(W, H))
        px = camera.to_screen(np.array([0.0, Springs3D.top - 0.4, -1.2]))  # just under the pins
        start = (round(px[0] * W), round((1 - px[1]) * H))
        win.move(*start)
        win.settle(2)
        win.xdotool("mousedown", "--window", win.id, "1")
        grabbed = win.settle(3)
        end = (start[0] + 90, start[1] - 40)
        for k in range(1, 7):
            win.move(round(start[0] + (end[0] - start[0]) * k / 6), round(start[1] + (end[1] - start[1]) * k / 6))
            win.settle(2)
        held = win.settle(30)
        win.xdotool("mouseup", "--window", win.id, "1")
        assert int(grabbed["dragged"]) >= 0, "the pick ray found no particle under the pointer"
        a0 = np.array([float(grabbed[f"anchor_{k}"]) for k in "xyz"])
        a1 = np.array([float(held[f"anchor_{k}"]) for k in "xyz"])
        d1 = np.array([float(held[f"dragged_{k}"]) for k in "xyz"])
        d0 = np.array([float(grabbed[f"dragged_{k}"]) for k in "xyz"])
        assert np.linalg.norm(a1 - a0) > 0.2
        assert (d1 - d0) @ (a1 - a0) / np.linalg.norm(a1 - a0) > 0.1  # the particle followed the anchor
        assert int(win.settle()["dragged"]) == -1  # released
    finally:
        assert win.quit() == 0
