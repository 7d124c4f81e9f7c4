"""The command line of ``python -m scenes.NAME``: :func:`build_parser` (every flag, the controls and
the script format in ``--help``), :func:`parse_args` (bad input: one line, exit status 2),
:func:`options_from` and :func:`script_from` (what the scene and the loop are built from),
:func:`run` (one scene from arguments) and :func:`main` (the entry point).

The top floor of the shared scene code: it imports ``scenes.app``, ``scenes.render`` and
``scenes.input``; nothing below imports it.
"""
import argparse
import atexit
import json
import math
import os
import re
import sys

import taichi as ti

import taichi_quantum as tq
from taichi_quantum.cli import OneLineParser, check_output_file, check_output_folder, non_negative_int, positive_int
from taichi_quantum.runtime import ARCHS, PRECISIONS

from .app import COMMON_CONTROLS, App, Options, write_outputs
from .input import ScriptedInput, check_script
from .display import display_problem, opening_window
from .render import RENDERER_ENV, RENDERERS, make_renderer


def _delta(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, e.g. 0.004166, got {text!r}") from None
    if not math.isfinite(value) or not 0 < value <= 0.1:
        raise argparse.ArgumentTypeError(f"must be in (0, 0.1] s, got {text}")
    return value


def _size(text: str) -> tuple:
    m = re.fullmatch(r"(\d+)[xX](\d+)", text.strip())
    if not m:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, e.g. 800x600, got {text!r}")
    w, h = int(m.group(1)), int(m.group(2))
    if not (64 <= w <= 4096 and 64 <= h <= 4096):
        raise argparse.ArgumentTypeError(f"width and height must be in 64..4096, got {w}x{h}")
    return w, h


def _controls_text(scene_cls, common: bool = True) -> str:
    rows = (list(COMMON_CONTROLS) if common else []) + list(scene_cls.controls)
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{width}}  {v}" for k, v in rows)


def scene_class(scene_cls, argv=None):
    """The class ``--dim`` picks: the scene's 3-D variant (``scene_cls.variants``) for ``--dim 3``."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--dim", default=None)
    text = pre.parse_known_args(sys.argv[1:] if argv is None else argv)[0].dim
    dim = int(text) if text in ("2", "3") else None  # anything else: the full parser says what is wrong
    return scene_cls.variants.get(dim, scene_cls)


def build_parser(scene_cls) -> argparse.ArgumentParser:
    w, h = scene_cls.default_size
    three_d = scene_cls.variants.get(3)
    more = f"with --dim 3 ({three_d.summary}): space .. esc as above, then\n{_controls_text(three_d, False)}\n\n" \
        if three_d is not None and three_d is not scene_cls else ""
    epilog = (f"controls (window; off screen the same keys can come from --script):\n{_controls_text(scene_cls)}\n\n"
              f"{more}"
              "script file (JSON, window coordinates 0..1 from the bottom-left, frames from 0):\n"
              '  {"pointer": [[frame, x, y], ...], "hold": [["LMB", first, last], ...], "keys": [[frame, "g"], ...]}\n'
              "  pointer: key frames, linear in between; hold: a mouse button (LMB/RMB/MMB) held for frames\n"
              "  first..last-1; keys: a key pressed at a frame. Without --script, --offscreen plays the scene's\n"
              "  default script (its pointer in fractions of the scene's own rectangle, wherever the view puts it).\n\n"
              f"renderer: GGUI (Vulkan) by default; without Vulkan the ti.GUI fallback is used (also forced by\n"
              f"  --renderer fallback or {RENDERER_ENV}=fallback). Software Vulkan: apt-get install mesa-vulkan-drivers.\n"
              "  splat: the Taichi software renderer (depth-tested shaded spheres and lines; the same image bits for\n"
              "  the same input), chosen by auto for --dim 3 on the CPU backend; off screen it needs no Vulkan.\n"
              "off screen: DIR gets NAME_00000.png ... (every K-th frame), NAME_stats.csv (per frame: time, ticks,\n  dropped_time, sim_ratio (simulated / real time, the HUD's slow-motion figure),\n"
              "  count, energy, timings, scene columns) and NAME_summary.json (fps, start-to-first-frame time).\n"
              "clip: --gif PATH also makes an animated GIF of the written frames (one 32-colour palette), at\n"
              "  real speed: each frame lasts the simulated time since the last (whole centiseconds, rounded on\n"
              "  the running clock, so the delays add up to the t = ... on the last frame); frames under 20 ms\n"
              "  apart are left out. Keep it small with --size (e.g. 480x360), --frames and --every.")
    p = OneLineParser(prog=f"python -m scenes.{scene_cls.name}", description=f"{scene_cls.title}: {scene_cls.summary}",
                epilog=epilog, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", choices=[a for a in ARCHS], default="cpu", help="Taichi backend (default cpu)")
    p.add_argument("--dim", type=int, choices=(2, 3), default=scene_cls.dim,
                   help="2: the course's scene in the plane (default); 3: in space, with a camera")
    p.add_argument("--integrator", choices=list(tq.INTEGRATORS), default=scene_cls.default_integrator,
                   help=f"integrator (default {scene_cls.default_integrator})")
    p.add_argument("--particles", type=positive_int, metavar="N", default=scene_cls.default_particles,
                   help=f"{scene_cls.particles_help} (default {scene_cls.default_particles})")
    p.add_argument("--precision", choices=list(PRECISIONS), default="f32", help="real type (default f32)")
    p.add_argument("--delta", type=_delta, metavar="SECONDS", default=scene_cls.default_delta,
                   help=f"fixed tick length in s (default {scene_cls.default_delta:.6g}); key i toggles all-frame mode")
    p.add_argument("--offscreen", action="store_true", help="render without a window and write PNG frames to --out")
    p.add_argument("--frames", type=non_negative_int, metavar="N", default=None,
                   help="frames to run (default: 120 off screen, unlimited in a window; 0 = unlimited in a window)")
    p.add_argument("--out", default="out", metavar="DIR", help="folder for frames, stats and screenshots (default out)")
    p.add_argument("--every", type=positive_int, metavar="K", default=1, help="off screen, write every K-th frame (default 1)")
    p.add_argument("--gif", default=None, metavar="PATH",
                   help="off screen, also write the frames as an animated GIF at real speed (see clip below)")
    p.add_argument("--size", type=_size, metavar="WxH", default=(w, h), help=f"window / image size WxH (default {w}x{h})")
    p.add_argument("--seed", type=non_negative_int, metavar="S", default=0, help="random seed of the initial state (default 0)")
    p.add_argument("--script", default=None, metavar="FILE", help="JSON input script (see below); default: the scene's own off screen")
    p.add_argument("--renderer", choices=list(RENDERERS), default=None,
                   help=f"auto (GGUI, else fallback; splat for --dim 3 on the CPU), ggui, fallback or splat "
                        f"(default: ${RENDERER_ENV} or auto)")
    p.add_argument("--no-hud", action="store_true", help="start with the HUD hidden (key h)")
    p.add_argument("--log", default=None, metavar="FILE", help="also write the per-frame stats CSV to this file (window too)")
    p.add_argument("--threads", type=positive_int, metavar="N", default=None, help="CPU threads for Taichi (default: all)")
    for flag, settings in scene_cls.flags:
        p.add_argument(flag, **settings)
    p.set_defaults(scene_flags=tuple(flag.lstrip("-").replace("-", "_") for flag, _ in scene_cls.flags))
    return p


def parse_args(scene_cls, argv=None) -> argparse.Namespace:
    """Parse and check the command line; bad input prints one line and exits with status 2."""
    p = build_parser(scene_cls)
    args = p.parse_args(argv)
    check_output_folder(p, args.out)
    if args.renderer is None:
        env = os.environ.get(RENDERER_ENV, "auto") or "auto"
        if env not in RENDERERS:
            p.error(f"{RENDERER_ENV} must be one of {', '.join(RENDERERS)}, got {env!r}")
        args.renderer = env
    if args.frames is None:
        args.frames = 120 if args.offscreen else None
    elif args.frames == 0:
        if args.offscreen:
            p.error("argument --frames: must be >= 1 off screen")
        args.frames = None
    if args.gif is not None:
        if not args.offscreen:
            p.error("argument --gif: needs --offscreen (the clip is made of the off-screen frames)")
        if not args.gif.lower().endswith(".gif"):
            p.error(f"argument --gif: expected a file name ending in .gif, got {args.gif!r}")
        check_output_file(p, args.gif, "--gif")
    args.script_data = None
    if args.script is not None:
        try:
            with open(args.script) as fh:
                args.script_data = check_script(json.load(fh))
        except OSError as err:
            p.error(f"argument --script: cannot read {args.script!r}: {err.strerror}")
        except (ValueError, json.JSONDecodeError) as err:
            p.error(f"argument --script: {args.script!r}: {str(err).splitlines()[0]}")
    return args


def options_from(args) -> Options:
    return Options(particles=args.particles, integrator=args.integrator, delta=args.delta, seed=args.seed,
                   size=args.size, extra={name: getattr(args, name) for name in args.scene_flags})


def script_from(args, scene_cls) -> ScriptedInput | None:
    """--script if given, else the scene's default script off screen, else none (live input only)."""
    if args.script_data is not None:
        return ScriptedInput(args.script_data)
    return ScriptedInput(scene_cls.script, space="content") if args.offscreen else None


def run(scene_cls, argv=None, init: bool = True, retry_window: bool = False) -> int:
    """Run a scene from command-line arguments; returns the exit status (2: bad flags, or a window
    was asked for and no display answers: one line says so, see ``display_problem``).

    init=False keeps the current Taichi runtime (tests run scenes inside their own session).
    retry_window: when GLFW ends the process while the window opens, start the command again
    (``display.opening_window``; only for a command line: it runs the same command).
    """
    scene_cls = scene_class(scene_cls, argv)
    args = parse_args(scene_cls, argv)
    problem = None if args.offscreen else display_problem()
    if problem:
        print(f"python -m scenes.{scene_cls.name}: cannot open a window ({problem}); "
              f"--offscreen renders PNG frames without one", file=sys.stderr)
        return 2
    if init:
        tq.init(arch=args.arch, precision=args.precision, threads=args.threads)
    script = script_from(args, scene_cls)
    try:
        with opening_window(retry_window and not args.offscreen):
            renderer = make_renderer(args.renderer, scene_cls.title, args.size, args.offscreen, dim=args.dim,
                                     arch=args.arch)
    except RuntimeError as err:
        print(f"python -m scenes.{scene_cls.name}: {err}", file=sys.stderr)
        return 1
    # a window shows what the start-up does from its first frame, not a black rectangle
    renderer.splash(scene_cls.title, [f"building the scene: {args.particles:,} particles, {args.integrator} ...",
                                      "then compiling its kernels (seconds on a cold cache; later runs load them)"])
    scene = app = None
    try:
        scene = scene_cls(options_from(args))
        app = App(scene, renderer, args, script)
        status = app.run()
        if args.offscreen:
            summary = write_outputs(app)
            fps = f"{summary['fps']:.1f} fps" if summary["fps"] else "fps n/a"
            print(f"{scene.name}: {app.frame} frames ({renderer.name}, {fps}) -> "
                  f"{os.path.join(args.out, scene.name)}_*.png, {scene.name}_stats.csv, {scene.name}_summary.json")
            gif = summary.get("gif")
            if gif:
                print(f"{scene.name}: {gif['path']}: {gif['frames']} frames, {gif['seconds']:.2f} s, "
                      f"{gif['bytes'] / 1024:,.0f} KiB")
        return status
    finally:
        renderer.close()  # first: the window goes at once (esc)
        if app is not None:
            app.close()
        if scene is not None:
            scene.close()
        if init:  # the runtime this call started ends here, far sooner than the interpreter's exit would
            ti.reset()  # (docs/architecture.md#the-figures-behind-the-codes-choices)


def exit_now(status: int) -> None:
    """End a command: Python's exit handlers run and the streams are flushed, then ``os._exit``.
    Everything of the scene is closed by then (``run``: the window, the log, the runtime with its
    kernel cache), and the interpreter's own slow teardown of Taichi's, LLVM's and Vulkan's objects
    is skipped (docs/architecture.md#the-figures-behind-the-codes-choices)."""
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)


def main(scene_cls) -> None:
    """Entry point of ``python -m scenes.NAME``."""
    exit_now(run(scene_cls, sys.argv[1:], retry_window=True))
