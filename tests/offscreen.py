"""Scenes run off screen inside the test session's Taichi runtime, kept open after their last frame
so that a test can compare the frames and stats with the world. conftest.py's ``offscreen`` fixture
makes them (and closes them after the test); tests/test_scenes.py and tests/test_scenes3d.py use it.
"""
import csv
import os

import numpy as np
from PIL import Image

from scenes import app, cli, render

SMALL = {"fountain": 3000, "charges": 150, "springs": 150}  # particles: a few frames cost little
W, H = 200, 150  # image size in pixels


class Run:
    """One off-screen run of ``scene_cls`` (its ``dim`` is the world's) at ``particles`` (default
    ``SMALL``). ``renderer`` None: what ``auto`` gives without Vulkan (ti.GUI's fallback in 2-D,
    the software renderer in 3-D)."""

    def __init__(self, scene_cls, out, *argv, renderer=None, particles=None):
        renderer = renderer or ("splat" if scene_cls.dim == 3 else "fallback")
        argv = ["--offscreen", "--out", str(out), "--size", f"{W}x{H}", "--renderer", renderer,
                "--particles", str(particles or SMALL[scene_cls.name]), *argv]
        assert cli.scene_class(scene_cls.variants[2], ["--dim", str(scene_cls.dim), *argv]) is scene_cls
        self.args = cli.parse_args(scene_cls, argv)
        self.renderer = render.make_renderer(self.args.renderer, scene_cls.title, self.args.size, True,
                                             dim=scene_cls.dim)
        self.scene = scene_cls(cli.options_from(self.args))
        self.app = app.App(self.scene, self.renderer, self.args, cli.script_from(self.args, scene_cls))
        self.status = self.app.run()
        self.summary = app.write_outputs(self.app)
        with open(os.path.join(out, f"{scene_cls.name}_stats.csv")) as fh:
            self.rows = list(csv.DictReader(fh))

    def close(self):
        self.app.close()
        self.scene.close()
        self.renderer.close()


def load(path) -> np.ndarray:
    """An image file as an (H, W, 3) array of ints."""
    return np.asarray(Image.open(path).convert("RGB")).astype(int)
