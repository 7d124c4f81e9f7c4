"""The demo (``make demo`` = ``python -m scenes.demo``).

With a display it opens the fountain in a window (GGUI, or the ti.GUI fallback without Vulkan).
Without one, or when the display cannot be reached (probed first: Taichi would end the process),
it says so in one line and renders all three scenes off screen into ``out/<scene>/``, printing
where the frames are; that works on a bare machine too (no Vulkan, no X server): the fallback
renderer needs neither. Other flags go to the scene(s) (``make demo ARGS="--particles 20000"``).

    python -m scenes.demo [--offscreen] [--out DIR] [--frames N] [scene flags ...]
"""
import os

from taichi_quantum.cli import OneLineParser  # bad flags: one line and exit status 2

from . import cli
from .catalog import SCENES
from .fountain import Fountain
from .display import display_problem

OFFSCREEN_FRAMES = 90
OFFSCREEN_EVERY = 30


def render_all(out: str, frames: int, extra=()) -> int:
    """All three scenes off screen; returns the number of scenes that failed."""
    failed = 0
    for scene in SCENES.values():
        folder = os.path.join(out, scene.name)
        status = cli.run(scene, ["--offscreen", "--frames", str(frames), "--every", str(OFFSCREEN_EVERY),
                                 "--out", folder, *extra])
        failed += status != 0
    print(f"frames written to {os.path.abspath(out)}/{{{','.join(SCENES)}}}/ "
          f"(NAME_00000.png ..., NAME_stats.csv, NAME_summary.json)")
    return failed


def main(argv=None) -> int:
    parser = OneLineParser(prog="python -m scenes.demo", description=__doc__.split("\n\n")[0])
    parser.add_argument("--offscreen", action="store_true", help="render the three scenes to PNG even with a display")
    parser.add_argument("--out", default="out", help="folder for the off-screen frames (default out)")
    parser.add_argument("--frames", type=int, default=OFFSCREEN_FRAMES, help="frames per scene off screen")
    args, extra = parser.parse_known_args(argv)
    if args.frames < 1:
        parser.error("--frames must be >= 1")
    if not args.offscreen:
        problem = display_problem()
        if problem is None:
            return cli.run(Fountain, extra, retry_window=True)
        print(f"demo: cannot open a window ({problem}); rendering the three scenes off screen into "
              f"{os.path.abspath(args.out)}/ instead")
    return 1 if render_all(args.out, args.frames, extra) else 0


if __name__ == "__main__":
    cli.exit_now(main())
