"""Scene 3, the spring network (``python -m scenes.springs``): a cloth-like grid of particle-particle
springs (structural and shear), hung from fixed-point springs along its top edge; the mouse drags
the nearest particle with a fixed spring to the pointer. Damping and the spring constants are live
sliders, and the integrator is switched live (keys 1..N) so explicit Euler can be seen blowing up
where RK4 holds; a divergence is reported on screen with an offer to reset.
"""
import math

import numpy as np

import taichi_quantum as tq
from taichi_quantum.builders import highest_frequency, sheet_positions, sheet_springs
from taichi_quantum.integrators import REGISTRY

from .scene import Scene, step_damping
from .cli import main
from .panel import LogRange
from .painter import Painter
from .scene3d import Decor, Scene3D

FREE, PINNED, DRAGGED = 0, 1, 2
#: While the integrator is unstable at the network's z the scene runs this much slower than real
#: time, so the growth the course wants to show can be watched before the divergence check ends it.
UNSTABLE_TIME_SCALE = 0.05
#: One range for the network's stiffness, for the keys (x 1.25 a press) and the slider (log scale).
STIFFNESS = LogRange(1.0, 10_000.0, 1.25, "N/m")
PIN_STIFFNESS = LogRange(10.0, 10_000.0, 1.25, "N/m")
DRAG_STIFFNESS = LogRange(1.0, 1_000.0, 1.25, "N/m")


class Springs(Scene):
    name = "springs"
    title = "Spring network"
    summary = ("a cloth of particle-particle springs hung from fixed-point springs; drag it with the mouse, "
               "change damping and spring constants live, switch integrators live")
    default_integrator = "rk4"
    default_particles = 1000
    particles_help = "number of network particles (rounded to a grid)"
    default_size = (960, 600)  # the cloth beside the HUD panel
    content = ((0.0, -0.25), (3.3, 3.4))  # the cloth, its pins and the room it sags into (m)
    background = (0.03, 0.035, 0.05)
    script = {"pointer": [[0, 0.5, 0.2], [10, 0.5, 0.2], [50, 0.9, 0.08], [90, 0.16, 0.3], [100, 0.16, 0.3]],
              "hold": [["LMB", 10, 100]]}

    mass = 0.02  # kg per particle
    width = 3.0  # m, the cloth's width
    top = 1.2  # m, height of the pinned edge
    default_stiffness, default_pin_stiffness, default_drag_stiffness = 300.0, 1000.0, 100.0
    default_damping = 0.5
    radius_px = 2.2

    @property
    def exploded_views(self) -> float:
        """While unstable, a particle half a view beyond the border means the blow-up: the painter
        keeps the frame before it (the cloth as it grew). Stable, a soft cloth may sag out of view."""
        return 1.0 if not self.stable() else 50.0

    @classmethod
    def integrator_keys(cls) -> tuple:
        """Keys 1..N pick tq.INTEGRATORS[0..N-1] (the list is read at run time)."""
        return tuple(tq.INTEGRATORS[:9])

    @classmethod
    def help_controls(cls) -> tuple:
        names = ", ".join(f"{i + 1} {name}" for i, name in enumerate(cls.integrator_keys()))
        return (("LMB drag", "pull the nearest particle with a spring to the pointer"),
                (f"1-{len(cls.integrator_keys())}", f"integrator: {names} (also a slider)"),
                ("n / b", "next / previous integrator"),
                ("u", "back to the last stable parameters (stiffness, damping, integrator, fixed delta), particles reset"),
                ("down / up or [ / ]", f"spring stiffness / 1.25, x 1.25 within {STIFFNESS.low:,g}-{STIFFNESS.high:,g} "
                                       "N/m (log-scale sliders: network, pins, mouse)"),
                ("left / right or , / .", "damping: keep less / more velocity per second (also a slider)"))

    def build(self) -> None:
        n = self.options.particles
        cols = max(2, round(math.sqrt(n * 1.3)))
        rows = max(2, n // cols)
        h = self.width / (cols - 1)
        pairs = sheet_springs(cols, rows)
        self.build_sheet(cols, rows, sheet_positions(cols, rows, spacing=h) + (-self.width / 2, self.top), pairs,
                         pin_gaps=6, lines=pairs)

    def build_sheet(self, cols: int, rows: int, x0: np.ndarray, pairs: np.ndarray, pin_gaps: int,
                    lines: np.ndarray) -> None:
        """The world and painter of a ``cols`` x ``rows`` sheet at rest at ``x0`` (its dimension the
        world's), its springs ``pairs``, pinned along its first row at about ``pin_gaps`` equal gaps
        and both ends, ``lines`` drawn; and the scene's state at rest (the defaults, nothing dragged)."""
        self.cols, self.rows = cols, rows
        self.x0 = x0
        dim = x0.shape[1]
        self.world = tq.World(capacity=rows * cols, dim=dim, integrator=self.options.integrator,
                              delta=self.options.delta, damping=self.default_damping, check_every=4,
                              max_ticks_per_frame=self.max_ticks_per_frame)
        self.ids = self.world.add_particles(self.x0, masses=self.mass)
        self.network = self.world.add(tq.Spring(pairs, stiffness=self.default_stiffness))
        pins = np.unique(np.r_[np.arange(0, cols, max(1, (cols - 1) // pin_gaps)), cols - 1])
        self.pins = self.world.add(tq.FixedSpring(pins, anchors=self.x0[pins], stiffness=self.default_pin_stiffness))
        self.mouse = self.world.add(tq.FixedSpring([0], anchors=self.x0[:1], stiffness=0.0))
        self.kinds = np.full(rows * cols, FREE, dtype=np.int32)
        self.kinds[pins] = PINNED
        self.painter = Painter(rows * cols, palette=[(0.75, 0.85, 1.0), (1.0, 0.85, 0.2), (0.3, 1.0, 0.45)],
                               kinds=self.kinds, lines=lines, dim=dim)
        # largest stiffness eigenvalue for k = 1, m = 1: omega_max^2 = k * lambda_unit / m
        self.lambda_unit = highest_frequency(self.x0, pairs) ** 2
        self.stiffness, self.pin_stiffness = self.default_stiffness, self.default_pin_stiffness
        self.drag_stiffness = self.default_drag_stiffness
        self.dragged = -1
        self.frame_step = 1 / 60  # the all-frame mode's step: the last frame's length (s)
        self.last_stable = self.parameters()
        if not self.stable():  # started unstable (--integrator euler): the defaults are the stable set
            self.last_stable.update(integrator=self.default_integrator, damping=self.default_damping,
                                    delta=self.options.delta)

    def reset(self) -> None:
        self.release()
        self.world.respawn(self.ids, self.x0, np.zeros_like(self.x0))

    # -- dragging ------------------------------------------------------------------------------------
    def grab(self, pointer: np.ndarray) -> None:
        x = self.world.render_positions()
        self.dragged = int(np.argmin(np.sum((x - pointer) ** 2, axis=1)))
        self.mouse.ids = [self.dragged]
        self.mouse.anchors = [pointer]
        self.mouse.stiffness = self.drag_stiffness
        self.painter.set_kind(self.dragged, DRAGGED)

    def drag_point(self, pointer: np.ndarray) -> np.ndarray:
        """Where the mouse spring's anchor goes for the pointer (world coordinates in 2-D)."""
        return pointer

    def release(self) -> None:
        if self.dragged >= 0:
            self.mouse.stiffness = 0.0
            self.painter.set_kind(self.dragged, int(self.kinds[self.dragged]))
            self.dragged = -1

    def set_stiffness(self, network=None, pins=None, drag=None) -> None:
        if network is not None and network != self.stiffness:
            self.stiffness = network
            self.network.stiffness = network
        if pins is not None and pins != self.pin_stiffness:
            self.pin_stiffness = pins
            self.pins.stiffness = pins
        if drag is not None and drag != self.drag_stiffness:
            self.drag_stiffness = drag
            if self.dragged >= 0:
                self.mouse.stiffness = drag

    # -- stability ------------------------------------------------------------------------------------
    def parameters(self) -> dict:
        """What the user changes: spring constants, damping, integrator (``u`` restores a stable set)."""
        return {"stiffness": self.stiffness, "pin_stiffness": self.pin_stiffness,
                "drag_stiffness": self.drag_stiffness, "damping": self.world.damping,
                "integrator": self.world.integrator, "delta": self.world.delta}

    def restore(self, params: dict) -> None:
        self.set_stiffness(network=params["stiffness"], pins=params["pin_stiffness"], drag=params["drag_stiffness"])
        self.world.damping = params["damping"]
        self.world.integrator = params["integrator"]
        self.world.delta = params["delta"]  # the step too: the all-frame mode's may be what blew up

    def step(self) -> float:
        """The step the integrator takes: ``delta``, or in the all-frame mode the frame's length."""
        return self.world.delta if self.world.delta is not None else self.frame_step

    def z(self) -> float:
        """omega_max * dt of the network, its pins and the mouse spring (Weyl's bound adds them) for
        the step actually taken (:meth:`step`); the network's part comes from
        ``builders.highest_frequency``, computed once at start. The HUD, the alert and the stderr
        message all use this one figure."""
        drag = self.drag_stiffness if self.dragged >= 0 else 0.0
        omega2 = (self.stiffness * self.lambda_unit + self.pin_stiffness + drag) / self.mass
        return math.sqrt(omega2) * self.step()

    def stability_limit(self) -> float:
        """The largest stable z of the current integrator at the current damping.

        Damping multiplies the velocity by ``c = damping ** delta`` each tick, which changes some
        bounds; each integrator class gives its own (``damped_stability_limit``,
        docs/theory.md#damping-and-stability): semi-implicit Euler's runs from 2 without damping
        down to ``sqrt(2)`` at damping 0, where each tick is gradient descent with step ``dt^2/m``
        (docs/theory.md#damping-zero).
        """
        c = self.world.damping ** self.step()
        return REGISTRY[self.world.integrator].damped_stability_limit(c)

    def stable(self) -> bool:
        return self.z() <= self.stability_limit()

    def time_scale(self) -> float:
        """Slow motion while unstable with a fixed delta (in the all-frame mode the step is the
        frame: slowing down would shorten it, so the mode runs at real time)."""
        return 1.0 if self.stable() or self.world.delta is None else UNSTABLE_TIME_SCALE

    def before_simulate(self, frame_dt: float) -> None:
        if self.world.delta is None:
            self.frame_step = frame_dt

    def energy_every_frame(self) -> bool:
        return not self.stable()

    def after_simulate(self) -> None:
        if self.stable():
            self.last_stable = self.parameters()

    def divergence_alert(self, what: str, tick: int, time_s: float) -> str:
        z, limit, name = self.z(), self.stability_limit(), self.world.integrator
        lines = [f"SIMULATION DIVERGED at t = {time_s:.3g} s (tick {tick})"]
        lines.append(f"z = w_max dt = {z:.2f}, {name}'s limit {limit:.3g}")
        if self.world.delta is None:
            lines.append(f"  (all-frame mode: dt = the frame, {self.step() * 1e3:.1f} ms)")
        helps = ["lower the stiffness (down, or the slider)",
                 "the fixed delta (key i)" if self.world.delta is None else "a smaller --delta"]
        if name != "implicit_euler":
            helps.append(f"implicit_euler (key {self.integrator_keys().index('implicit_euler') + 1}), stable for every z")
        lines += ["what would help:", *(f"  {h}" for h in helps), "press r to reset the particles,",
                  "u to go back to the last stable parameters"]
        return "\n".join(lines)

    def divergence_message(self, what: str, tick: int, time_s: float) -> str:
        z = self.z()
        zs = f"z = w_max dt = {z:.2f} above {self.world.integrator}'s limit {self.stability_limit():.3g}; " \
            if not self.stable() else ""
        return f"simulation diverged at tick {tick} (t = {time_s:.6g} s): {zs}{what}"

    def handle(self, inp, pointer, over_hud) -> None:
        keys = self.integrator_keys()
        for key in inp.pressed:
            if key == "u":
                self.restore(self.last_stable)
                self.reset_requested = True
            elif key == "LMB" and not over_hud and self.world.count:
                self.grab(pointer)
            elif key.isdigit() and 1 <= int(key) <= len(keys):
                self.world.integrator = keys[int(key) - 1]
            elif key in ("n", "b"):
                names = tq.INTEGRATORS
                step = 1 if key == "n" else -1
                self.world.integrator = names[(names.index(self.world.integrator) + step) % len(names)]
            elif key in ("down", "[", "up", "]"):
                self.set_stiffness(network=STIFFNESS.step(self.stiffness, 1 if key in ("up", "]") else -1))
            elif key in ("left", ",", "right", "."):
                self.world.damping = step_damping(self.world.damping, -1 if key in ("left", ",") else 1)
        if self.dragged >= 0:
            if "LMB" in inp.held:
                anchor = self.drag_point(pointer)
                if not np.array_equal(self.mouse.anchors[0], anchor):
                    self.mouse.anchors = [anchor]
            else:
                self.release()

    # -- drawing -------------------------------------------------------------------------------------
    def paint(self, frame_dt: float) -> float:
        held = self.dragged >= 0
        self.painter.mark(self.view.to_screen(self.mouse.anchors[0]) if held else None, (0.3, 1.0, 0.45))
        return super().paint(frame_dt)

    def draw(self, renderer) -> None:
        renderer.lines(self.painter, (0.35, 0.45, 0.65), 1.0)
        renderer.circles(self.painter, self.world.count, self.radius_px)
        renderer.marker(self.painter, 5.0)

    def hud(self, compact: bool = False, running: bool = True, small: bool = False) -> list:
        limit, z = self.stability_limit(), self.z()
        verdict = "stable" if z <= limit else "UNSTABLE"
        if small:
            lines = [f"springs {self.stiffness:,.0f} N/m", f"z = w_max dt = {z:.2f}",
                     f"  {verdict} ({self.world.integrator})"]
            if self.world.delta is None:
                lines.append(f"  dt = frame, {self.step() * 1e3:.1f} ms")
            return lines
        lines = [f"springs {self.stiffness:,.0f} N/m, pins {self.pin_stiffness:,.0f}, mouse {self.drag_stiffness:,.0f}",
                 f"  springs {STIFFNESS.text()}"]
        if not compact:
            lines.append(f"damping {self.world.damping:.2f}: velocity kept per second")
        lines.append(f"z = w_max dt = {z:.2f}: {verdict} (limit {limit:.3g})")
        if self.world.integrator == "implicit_euler":  # the solve's cost grows with the stiffness
            solver = self.world.solver
            lines.append(f"  CG: {solver.iterations} iterations, residual {solver.residual:.1e}"
                         + ("" if solver.converged else " NOT CONVERGED"))
        if self.world.delta is None:
            lines.append(f"  all-frame mode: dt = the frame, {self.step() * 1e3:.1f} ms")
        elif z > limit and running:
            lines.append(f"slowed down x{UNSTABLE_TIME_SCALE:g} to watch the growth")
        lines.append(f"dragging particle {self.dragged}" if self.dragged >= 0 else "LMB: drag a particle")
        return lines

    def widgets(self, ui) -> None:
        self.set_stiffness(network=STIFFNESS.slider(ui, "springs 10^x", self.stiffness, short="springs"),
                           pins=PIN_STIFFNESS.slider(ui, "pins 10^x", self.pin_stiffness, short="pins", rare=True),
                           drag=DRAG_STIFFNESS.slider(ui, "mouse 10^x", self.drag_stiffness, short="mouse", rare=True))
        damping = round(ui.slider_float("damping kept/s", self.world.damping, 0.0, 1.0, short="damping"), 3)
        if damping != round(self.world.damping, 3):  # the slider's ends are exactly 0 and 1
            self.world.damping = damping
        keys = self.integrator_keys()
        current = keys.index(self.world.integrator) + 1 if self.world.integrator in keys else 1
        chosen = ui.slider_int(f"integrator 1-{len(keys)}", current, 1, len(keys), short="method")
        if chosen != current:
            self.world.integrator = keys[chosen - 1]

    def stats(self) -> dict:
        held = self.dragged >= 0
        anchor = self.mouse.anchors[0]
        xd = self.world.positions()[self.dragged] if held else (math.nan, math.nan)
        solver = self.world.solver
        return {"integrator": self.world.integrator, "stiffness": self.stiffness, "damping": self.world.damping,
                "cg_iterations": solver.iterations, "cg_residual": float(f"{solver.residual:.3g}"),
                "z": self.z(), "step_s": self.step(),  # what the HUD formats, unrounded
                "limit": round(self.stability_limit(), 6), "stable": int(self.stable()),
                "dragged": self.dragged, "anchor_x": round(float(anchor[0]), 5), "anchor_y": round(float(anchor[1]), 5),
                "dragged_x": round(float(xd[0]), 5), "dragged_y": round(float(xd[1]), 5)}


Springs.controls = Springs.help_controls()


def bend_springs(cols: int, rows: int) -> np.ndarray:
    """Pairs (M, 2) two apart along the rows and the columns of a row-major grid: the springs that
    resist bending (a cloth of structural and shear springs alone folds freely along its lines)."""
    ids = np.arange(rows * cols).reshape(rows, cols)
    return np.concatenate([np.stack([ids[:, :-2].ravel(), ids[:, 2:].ravel()], axis=1),
                           np.stack([ids[:-2, :].ravel(), ids[2:, :].ravel()], axis=1)]).astype(np.int64)


class Springs3D(Scene3D, Springs):
    """The cloth in space (``--dim 3``): a square grid of structural, shear and bend springs, held
    horizontally by fixed-point springs at points along its back edge, falls and hangs; the left
    button grabs the particle nearest the pointer's ray (within ``PICK_PX``) and drags it in the
    plane through it that faces the camera. Stiffness, damping and the integrators as in 2-D."""

    summary = ("a cloth in space: structural, shear and bend springs hung from pinned points; grab a particle "
               "with the mouse, change damping and spring constants live, switch integrators live")
    default_size = (960, 600)
    width = 2.4  # m
    top = 1.0
    bounds = ((-1.3, -1.6, -2.6), (1.3, 1.2, 1.3))  # the cloth swings back under its pins
    camera_pose = (0.75, 0.35)
    home_zoom = 0.68
    radius_m = 0.016
    PICK_PX = 10.0
    script = {"pointer": [[0, 0.5, 0.5], [10, 0.5, 0.5], [50, 0.85, 0.25], [90, 0.2, 0.4], [100, 0.2, 0.4]],
              "hold": [["LMB", 10, 100]]}

    def content_point(self, xy) -> np.ndarray:
        """A default script's pointer: fractions of the cloth at rest, across (x) and from its free
        front edge (0) to its pinned back edge (1)."""
        return np.array([(xy[0] - 0.5) * self.width, self.top, (0.5 - xy[1]) * self.width])

    @classmethod
    def help_controls(cls) -> tuple:
        rows = Springs.help_controls()
        return Scene3D.with_camera_controls((("LMB drag", "grab the particle nearest the pointer's ray and pull it "
                                                          "in the plane through it facing the camera"), *rows[1:]))

    def build(self) -> None:
        n = self.options.particles
        cols = max(3, round(math.sqrt(n)))
        rows = max(3, n // cols)
        h = self.width / (cols - 1)
        grid = sheet_positions(cols, rows, spacing=h)  # (col, -row) * h: the rows run towards the viewer
        x0 = np.stack([grid[:, 0] - self.width / 2, np.full(len(grid), self.top), -grid[:, 1] - self.width / 2],
                      axis=1)
        self.build_sheet(cols, rows, x0, np.concatenate([sheet_springs(cols, rows), bend_springs(cols, rows)]),
                         pin_gaps=4, lines=sheet_springs(cols, rows, shear=False))
        self._plane = None  # (point, normal) of the drag, fixed when the particle is grabbed
        self.decor = Decor.grid((0.0, 0.0, 0.0), self.bounds[1][0], 14, y=self.bounds[0][1])

    def grab(self, pointer: np.ndarray) -> None:
        x = self.world.render_positions()
        picked = self.camera.pick(x, pointer, self.PICK_PX)
        if picked < 0:
            return
        self.dragged = picked
        self._plane = (x[picked].astype(float), self.camera.forward)
        self.mouse.ids = [picked]
        self.mouse.anchors = [self._plane[0]]
        self.mouse.stiffness = self.drag_stiffness
        self.painter.set_kind(picked, DRAGGED)

    def drag_point(self, pointer: np.ndarray) -> np.ndarray:
        point, normal = self._plane
        return self.camera.on_plane(pointer, point, normal)

    def handle3d(self, inp, pointer, over_hud) -> None:
        Springs.handle(self, inp, pointer, over_hud)

    def paint(self, frame_dt: float) -> float:
        self.marker = (tuple(self.mouse.anchors[0]), (0.3, 1.0, 0.45)) if self.dragged >= 0 else None
        return Scene3D.paint(self, frame_dt)

    def hud(self, compact: bool = False, running: bool = True, small: bool = False) -> list:
        return Springs.hud(self, compact, running, small) + self.camera_hud(small)

    def stats(self) -> dict:
        row = Springs.stats(self)
        held = self.dragged >= 0
        row["anchor_z"] = round(float(self.mouse.anchors[0][2]), 5)
        row["dragged_z"] = round(float(self.world.positions()[self.dragged][2]), 5) if held else math.nan
        return row


Springs.variants = {2: Springs, 3: Springs3D}
Springs3D.controls = Springs3D.help_controls()


if __name__ == "__main__":
    main(Springs)
