"""The demo (``make demo`` = ``python -m scenes.demo``).

With a display it opens the fountain in a window (GGUI, or the ti.GUI fallback without Vulkan).
Without one (or when no window can be opened) it renders all three scenes off screen into
``out/<scene>/`` and prints where the frames are; that works on a bare machine too (no Vulkan, no
X server): the fallback renderer needs neither.

    python -m scenes.demo [--offscreen] [--out DIR] [--frames N]
"""
import os
import sys

from taichi_quantum.cli import OneLineParser  # bad flags: one line and exit status 2

from . import cli
from .catalog import SCENES
from .fountain import Fountain

OFFSCREEN_FRAMES = 90
OFFSCREEN_EVERY = 30


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def render_all(out: str, frames: int) -> int:
    """All three scenes off screen; returns the number of scenes that failed."""
    failed = 0
    for scene in SCENES.values():
        folder = os.path.join(out, scene.name)
        status = cli.run(scene, ["--offscreen", "--frames", str(frames), "--every", str(OFFSCREEN_EVERY),
                                 "--out", folder])
        failed += status != 0
    print(f"frames written to {os.path.abspath(out)}/{{{','.join(SCENES)}}}/ "
          f"(NAME_00000.png ..., NAME_stats.csv, NAME_summary.json)")
    return failed


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m scenes.demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--offscreen", action="store_true", help="render the three scenes to PNG even with a display")
    parser.add_argument("--out", default="out", help="folder for the off-screen frames (default out)")
    parser.add_argument("--frames", type=int, default=OFFSCREEN_FRAMES, help="frames per scene off screen")
    args = parser.parse_args(argv)
    if args.frames < 1:
        parser.error("--frames must be >= 1")
    if has_display() and not args.offscreen:
        try:
            return cli.run(Fountain, [])
        except Exception as err:  # a display variable without a reachable server, for instance
            print(f"demo: cannot open a window ({str(err).splitlines()[0] if str(err) else type(err).__name__}); "
                  "rendering off screen instead")
    return 1 if render_all(args.out, args.frames) else 0


if __name__ == "__main__":
    sys.exit(main())
