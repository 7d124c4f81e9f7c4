"""Scene 2, charges (``python -m scenes.charges``): two kinds of particles with opposite charges,
pairwise (softened Coulomb) magnetism between all of them, and the mouse pointer as a fixed charge
that the user charges positive (left button, +), negative (right button, -) or uncharges (middle
button, 0). Damping lets the system settle; walls at the border of a square box keep the particles
in view (the box stays put when the window is resized or the HUD moves).

Above ``EXACT_MAX`` (2,048) charges the pairs are summed by ``Magnetism``'s Coulomb tree at
``--theta`` (default ``SCENE_THETA`` = 0.25, an RMS force error of at most 1e-3,
docs/theory.md#the-coulomb-tree; the HUD's slider sets it, 0 is the exact sum over all pairs); the
default 2,000 are summed exactly (as fast there, and no tree to compile). With the tree on, the HUD's
energy is the world's ``energy()``, from the same tree (about one force evaluation). At theta = 0 it
sums all pairs, which costs far more than a tick (docs/architecture.md#the-figures-behind-the-codes-choices):
:class:`PairEnergy` then measures it a share of the pairs per frame from a snapshot of the state, so
no frame stalls, and the HUD says how old it is.
"""
import argparse
import math
import time

import numpy as np
import taichi as ti

import taichi_quantum as tq
from taichi_quantum.forces.tree import EXACT_MAX, SCENE_THETA

from .scene import Scene, step_damping
from .cli import main
from .pacing import ChunkedEnergy
from .painter import Painter
from .scene3d import Decor, Scene3D

#: The largest theta of ``--theta`` and the HUD's slider: at 1 the RMS force error is already 1-40 %
#: (docs/theory.md#the-coulomb-tree); beyond, the tree's forces are no longer the scene's physics.
THETA_MAX = 1.0


def theta_flag(text: str) -> float:
    """``--theta``: a number in [0, THETA_MAX]."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, e.g. {SCENE_THETA}, got {text!r}") from None
    if not math.isfinite(value) or not 0 <= value <= THETA_MAX:
        raise argparse.ArgumentTypeError(f"must be in [0, {THETA_MAX:g}] (0: the exact sum), got {text}")
    return value


@ti.kernel
def _pair_rows(x: ti.types.ndarray(dtype=ti.f64, ndim=2), q: ti.types.ndarray(dtype=ti.f64, ndim=1),
               first: ti.i32, last: ti.i32, root_eps: ti.f64, out: ti.types.ndarray(dtype=ti.f64, ndim=1),
               dim: ti.template()):
    """``out[i - first] = q_i sum_(j > i) q_j u(|x_i - x_j|)`` for the rows ``first <= i < last``, with
    the softened Coulomb potential per unit ``k q q`` of ``tq.Magnetism``:
    ``u(r) = atan(sqrt(eps) / r) / sqrt(eps)`` (``= (pi/2 - atan(r / sqrt(eps))) / sqrt(eps)``; 1/r for eps 0).
    Each row sums serially in f64, so the result has the same bits on every run."""
    n = x.shape[0]
    for i in range(first, last):
        acc = ti.f64(0.0)
        for j in range(i + 1, n):
            dx, dy = x[i, 0] - x[j, 0], x[i, 1] - x[j, 1]
            r2 = dx * dx + dy * dy
            if ti.static(dim == 3):
                dz = x[i, 2] - x[j, 2]
                r2 += dz * dz
            r = ti.sqrt(r2)
            u = ti.f64(0.0)
            if root_eps > 0:
                u = ti.atan2(root_eps, r) / root_eps
            elif r > 0:
                u = 1.0 / r
            acc += q[j] * u
        out[i - first] = q[i] * acc


class PairEnergy(ChunkedEnergy):
    """The charges' energy: kinetic, the pointer's and gravity's potential at a snapshot of the
    state, and the pairs'. With the tree on (``Charges.tree_on``) the pairs' is the tree's, from the
    scene's energy twin (a world of the same charges at the snapshot's positions, ``Charges.twin``):
    one of ``parts`` shares of its potential walk per frame in a window (``potential_share``; the
    shares together give the one-call tree energy, bit for bit), a new snapshot at most every
    ``TREE_EVERY_S``; off screen all shares, on each written frame. At theta = 0 the exact sum, a
    share of rows per frame (see :class:`~scenes.pacing.ChunkedEnergy`)."""

    TREE_EVERY_S = 1.0
    #: members per share of the tree's potential walk: a share rebuilds the tree and must stay a small
    #: part of a frame; twice as many made the frames with a share stand out
    #: (docs/architecture.md#the-figures-behind-the-codes-choices)
    TREE_SHARE_MEMBERS = 2500

    def __init__(self, scene):
        super().__init__()
        self.scene = scene
        self._tree = None  # (shares done, shares, snapshot tick_time, snapshot clock, pair potential)

    def expected_s(self) -> float:
        if not self.scene.tree_on:
            return super().expected_s()
        due = self._tree is not None or self._snapshot_due(time.perf_counter())
        return self.cost_s if due else 0.0

    def _snapshot_due(self, now: float) -> bool:
        """Whether a window frame at clock ``now`` starts a new tree measurement."""
        return self.wall is None or now - self.wall >= self.TREE_EVERY_S

    def update(self, world, written: bool, offscreen: bool) -> bool:
        if not self.scene.tree_on:
            self._tree = None  # a tree measurement under way when theta went to 0
            return super().update(world, written, offscreen)
        self._pending = None  # an exact measurement under way when theta was raised
        now = time.perf_counter()
        if self._tree is None:
            if not (written if offscreen else self._snapshot_due(now)):
                return False
            self.snapshot(world)
            twin, _ = self.scene.twin()
            twin.respawn(np.arange(len(self._x)), self._x, np.zeros_like(self._x))
            self._tree = (0, -(-len(self._x) // self.TREE_SHARE_MEMBERS), world.tick_time, now, 0.0)
        done, parts, at, wall, pairs = self._tree
        twin, gen = self.scene.twin()
        gen.theta = self.scene.pairs.theta
        start = time.perf_counter()
        for part in range(done, parts if offscreen else done + 1):
            gen.potential_share(part, parts)
            pairs = twin.energy()["potential"]
            done = part + 1
        self.cost_s = time.perf_counter() - start
        if done < parts:
            self._tree = (done, parts, at, wall, pairs)
            return False
        self._tree = None
        kinetic, potential = self._fixed
        self.value = {"kinetic": kinetic, "potential": potential + pairs, "total": kinetic + potential + pairs}
        self.at, self.wall = at, wall
        return True

    def forget(self) -> None:
        super().forget()
        self._tree = None

    def snapshot(self, world) -> int:
        x, v, m, q = world.positions(), world.velocities(), world.masses(), world.charges()
        self._x, self._q = np.ascontiguousarray(x, np.float64), np.ascontiguousarray(q, np.float64)
        self._out = np.zeros(len(x))
        pairs, pointer = self.scene.pairs, self.scene.pointer
        self._k, self._root_eps = float(pairs.k), math.sqrt(float(pairs.eps))
        self._row, self._sum = 0, 0.0
        kinetic = math.fsum((0.5 * m * np.einsum("ij,ij->i", v, v)).tolist())
        r = np.linalg.norm(self._x - np.asarray(pointer.position, np.float64), axis=1)
        kq, root = float(pointer.k) * float(pointer.charge), math.sqrt(float(pointer.eps))
        u = np.arctan2(root, r) / root if root > 0 else np.where(r > 0, 1.0 / np.where(r > 0, r, 1.0), 0.0)
        potential = math.fsum((kq * self._q * u).tolist())
        if world.gravity_enabled:
            potential -= math.fsum((m * (self._x @ np.asarray(world.gravity, np.float64))).tolist())
        self._fixed = (kinetic, potential)
        n = len(x)
        self._pairs_before = np.concatenate([[0], np.cumsum(np.arange(n - 1, -1, -1))])  # pairs before row i
        return int(self._pairs_before[-1])

    def advance(self, start: int, budget: int) -> int:
        n = len(self._x)
        first = self._row
        last = int(np.searchsorted(self._pairs_before, self._pairs_before[first] + budget, side="left"))
        last = min(n, max(first + 1, last))
        _pair_rows(self._x, self._q, first, last, self._root_eps, self._out, self._x.shape[1])
        self._sum += math.fsum(self._out[:last - first].tolist())
        self._row = last
        return int(self._pairs_before[last])

    def finish(self) -> dict:
        kinetic, potential = self._fixed
        potential += self._k * self._sum
        return {"kinetic": kinetic, "potential": potential, "total": kinetic + potential}


class Charges(Scene):
    name = "charges"
    title = "Charges"
    summary = ("opposite charges (two colours) with pairwise magnetism, the mouse pointer as a fixed charge "
               "you charge positive, negative or uncharge; damping, walls at the border")
    controls = (
        ("mouse", "the fixed charge follows the pointer"),
        ("LMB, z or +", "charge the pointer positive"),
        ("RMB, x or -", "charge the pointer negative"),
        ("MMB, c or 0", "uncharge the pointer"),
        ("w", "walls at the box's border on / off"),
        ("left / right or , / .", "damping: keep less / more velocity per second"),
    )
    flags = (("--theta", dict(type=theta_flag, metavar="T", default=SCENE_THETA,
                              help=f"opening angle of the charges' Coulomb tree, 0..{THETA_MAX:g} (default {SCENE_THETA}: "
                                   "RMS force error <= 1e-3; 0: the exact sum over all pairs)")),)
    default_integrator = "semi_implicit_euler"
    default_particles = 2000
    particles_help = "number of charged particles, half of each sign"
    default_size = (1050, 700)  # the box beside the HUD; fits a 768-px laptop screen with its title bar
    default_delta = 1 / 60
    box = ((-1.0, -1.0), (1.0, 1.0))  # the walls (m)
    content = ((0.0, 0.0), (2.06, 2.06))  # the box and a margin
    background = (0.03, 0.03, 0.06)
    script = {"pointer": [[0, 0.5, 0.5], [30, 0.3, 0.6], [70, 0.7, 0.4], [110, 0.4, 0.3], [160, 0.6, 0.7]],
              "hold": [["LMB", 5, 7], ["RMB", 60, 62]], "keys": [[110, "c"], [125, "z"]]}

    k_pair, eps_pair = 2e-4, 4e-4  # particle-particle: k (N m^2/C^2), softening eps (m^2)
    k_pointer, eps_pointer = 1e-2, 1e-2
    default_pointer_charge = 40.0
    default_damping = 0.3
    restitution = 0.6  # fraction of the normal velocity kept by a wall bounce
    radius_px = 2.5

    def build(self) -> None:
        n = self.options.particles
        self.world = tq.World(capacity=n, dim=self.dim, integrator=self.options.integrator, delta=self.options.delta,
                              gravity_enabled=False, damping=self.default_damping, check_every=4,
                              max_ticks_per_frame=self.max_ticks_per_frame)
        # the energy criterion of the divergence check needs a reference energy, an all-pairs sum at
        # the first tick (far more than a tick: the module docstring): the walls and the softening keep
        # this scene finite, and the finiteness and explosion checks remain
        self.world.energy_growth_limit = math.inf
        low, high = np.array(self.box)
        self.x0 = (low + high) / 2 + self.rng.uniform(-0.9, 0.9, (n, self.dim)) * (high - low) / 2
        self.q = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        self.ids = self.world.add_particles(self.x0, charges=self.q)
        theta = self.options.extra.get("theta", SCENE_THETA)
        self.pairs = self.world.add(tq.Magnetism(self.ids, k=self.k_pair, eps=self.eps_pair, theta=theta))
        self.pointer = self.world.add(tq.FixedMagnetism(self.ids, position=(low + high) / 2, charge=0.0,
                                                        k=self.k_pointer, eps=self.eps_pointer))
        self.painter = Painter(n, palette=[(1.0, 0.42, 0.25), (0.3, 0.7, 1.0)], kinds=np.where(self.q > 0, 0, 1),
                               dim=self.dim)
        self.make_outline()
        self.strength = self.default_pointer_charge
        self.sign = 0  # pointer charge = sign * strength
        self.walls = True
        self._twin = None  # see twin()

    def reset(self) -> None:
        self.world.respawn(self.ids, self.x0, np.zeros_like(self.x0))

    def set_sign(self, sign: int) -> None:
        self.sign = sign
        self.pointer.charge = sign * self.strength

    def handle(self, inp, pointer, over_hud) -> None:
        if not np.array_equal(pointer, self.pointer.position):
            self.pointer.position = pointer
        for key in inp.pressed:
            if key in ("LMB", "z", "+", "=") and not (over_hud and key == "LMB"):
                self.set_sign(1)
            elif key in ("RMB", "x", "-") and not (over_hud and key == "RMB"):
                self.set_sign(-1)
            elif key in ("MMB", "c", "0"):
                self.set_sign(0)
            elif key == "w":
                self.walls = not self.walls
            elif key in ("left", ",", "right", "."):
                self.world.damping = step_damping(self.world.damping, -1 if key in ("left", ",") else 1)

    @property
    def tree_on(self) -> bool:
        """Whether the tree sums the pairs (theta > 0, more than EXACT_MAX charges, and a backend
        that compiles it: not Vulkan)."""
        return self.pairs.theta > 0 and len(self.ids) > EXACT_MAX and self.pairs.tree_compiled

    def after_simulate(self) -> None:
        if self.walls:
            self.bounce()

    def energy_meter(self) -> PairEnergy:
        return PairEnergy(self)

    def make_outline(self) -> None:
        """The box's border, drawn while the walls are on."""
        self.outline = Painter(4, palette=[(1.0, 1.0, 1.0)], lines=[[0, 1], [1, 2], [2, 3], [3, 0]])
        self.place_outline()

    def place_outline(self) -> None:
        (x0, y0), (x1, y1) = self.box
        self.outline.place(self.view.to_screen([(x0, y0), (x1, y0), (x1, y1), (x0, y1)]))

    def fit(self, size, free=None) -> None:
        super().fit(size, free)
        self.place_outline()

    def bounce(self) -> None:
        """Reflect the particles that crossed the box's border back inside (a scene-level wall,
        applied once per frame through respawn, so the engine needs no wall generator)."""
        x = self.world.positions()
        low, high = np.array(self.box)
        out = np.any((x < low) | (x > high), axis=1)
        if not out.any():
            return
        ids = np.flatnonzero(out)
        xo, vo = x[ids], self.world.velocities()[ids]
        below, above = xo < low, xo > high
        xo = np.where(below, 2 * low - xo, np.where(above, 2 * high - xo, xo))
        xo = np.clip(xo, low, high)  # a particle more than a view beyond the wall lands on it
        vo = np.where(below | above, -self.restitution * vo, vo)
        self.world.respawn(ids, xo, vo)

    def paint(self, frame_dt: float) -> float:
        self.painter.clamp_box = self.box if self.walls else None  # drawn inside the walls
        q = self.pointer.charge
        colour = (1.0, 0.55, 0.35) if q > 0 else (0.45, 0.8, 1.0) if q < 0 else (0.55, 0.55, 0.55)
        self.painter.mark(self.view.to_screen(self.pointer.position), colour)
        return super().paint(frame_dt)

    def draw(self, renderer) -> None:
        if self.walls:
            renderer.lines(self.outline, (0.22, 0.24, 0.34), 1.5)
        renderer.circles(self.painter, self.world.count, self.radius_px)
        renderer.marker(self.painter, 9.0)

    def pointer_label(self) -> str:
        q = self.pointer.charge
        return "uncharged" if q == 0 else f"{'+' if q > 0 else '-'}{abs(q):g} C"

    def hud(self, compact: bool = False, running: bool = True, small: bool = False) -> list:
        if small:
            return [f"pointer {self.pointer_label()}"]
        lines = [f"pointer charge {self.pointer_label()}", "orange +1 C, blue -1 C"]
        if compact:
            return lines
        pairs = f"pairs: tree, theta {self.pairs.theta:.2f}" if self.tree_on else "pairs: exact sum"
        return lines + [f"damping {self.world.damping:.2f}: velocity kept per second",
                        f"walls {'on' if self.walls else 'off'}", pairs]

    def widgets(self, ui) -> None:
        strength = ui.slider_float("pointer |q|", self.strength, 0.0, 100.0, short="|q|")
        if strength != self.strength:
            self.strength = strength
            self.set_sign(self.sign)
        damping = round(ui.slider_float("damping kept/s", self.world.damping, 0.0, 1.0, short="damping"), 3)
        if damping != round(self.world.damping, 3):  # the slider's ends are exactly 0 and 1
            self.world.damping = damping
        theta = round(ui.slider_float("tree theta (0 exact)", self.pairs.theta, 0.0, THETA_MAX, short="theta"), 2)
        if theta != round(self.pairs.theta, 2):  # an array write: nothing recompiles
            self.pairs.theta = theta
        self.walls = ui.checkbox("walls (w)", self.walls)
        for label, sign in (("pointer + (LMB)", 1), ("pointer - (RMB)", -1), ("uncharge (MMB)", 0)):
            if ui.button(label, rare=sign != 0):  # small windows fold + and - (the mouse buttons do them)
                self.set_sign(sign)

    def twin(self) -> tuple:
        """(world, its Magnetism): the HUD's energy twin, the charges alone under the scene's pair
        law (made at its first use, closed with the scene). ``PairEnergy`` respawns it at each
        snapshot and spreads its tree energy over frames, while this world ticks on."""
        if self._twin is None:
            world = tq.World(capacity=len(self.ids), dim=self.dim, integrator="semi_implicit_euler", gravity_enabled=False,
                             check_every=0)
            ids = world.add_particles(self.x0, charges=self.q)
            self._twin = (world, world.add(tq.Magnetism(ids, k=self.k_pair, eps=self.eps_pair,
                                                        theta=self.pairs.theta)))
        return self._twin

    def close(self) -> None:
        super().close()
        if self.outline is not None:
            self.outline.destroy()
        if self._twin is not None:
            self._twin[0].close()

    def stats(self) -> dict:
        p = self.pointer.position
        return {"pointer_x": round(float(p[0]), 5), "pointer_y": round(float(p[1]), 5),
                "pointer_charge": self.pointer.charge, "damping": self.world.damping, "walls": int(self.walls),
                "theta": self.pairs.theta}


class PairEnergy3D(PairEnergy):
    """The 3-D charges' energy: the same measurement on a smaller share of a window frame (its
    softened pair potential costs an ``atan2`` per pair in f64; the frame times and the age of the
    HUD's figure: docs/architecture.md#the-figures-behind-the-codes-choices)."""

    WINDOW_SHARE = 0.05


class Charges3D(Scene3D, Charges):
    """The charges in space (``--dim 3``): two signs in a walled cube, the pointer's charge on the
    plane through the cube's centre that faces the camera, the same buttons and keys as in 2-D (a
    right or middle click: one without moving the mouse, since dragging them moves the camera), the
    tree above ``EXACT_MAX`` charges as in 2-D."""

    summary = ("charges in space: two signs in a walled box, the pointer's charge on the plane through its "
               "centre facing the camera, pairwise magnetism, damping")
    controls = Scene3D.with_camera_controls((
        ("mouse", "the fixed charge follows the pointer on the plane through the box's centre facing the camera"),
        Charges.controls[1],
        ("RMB click, x or -", "charge the pointer negative (a right drag orbits the camera)"),
        ("MMB click, c or 0", "uncharge the pointer (a middle drag pans the camera)"),
        *Charges.controls[4:]))
    default_size = (900, 600)  # the cube beside the HUD; fewer pixels to shade than the 2-D's 1050x700
    box = ((-1.0, -1.0, -1.0), (1.0, 1.0, 1.0))
    bounds = box
    camera_pose = (0.55, 0.4)
    home_zoom = 0.85
    radius_m = 0.022
    script = {"pointer": [[0, 0.5, 0.5], [30, 0.3, 0.6], [70, 0.7, 0.4], [110, 0.4, 0.3], [160, 0.6, 0.7]],
              "hold": [["LMB", 5, 7], ["RMB", 60, 62]], "keys": [[110, "c"], [125, "z"]]}

    def make_outline(self) -> None:
        self.outline = None
        self.walls_decor = Decor.box(*self.box)

    def energy_meter(self) -> PairEnergy3D:
        return PairEnergy3D(self)

    def handle3d(self, inp, pointer, over_hud) -> None:
        low, high = np.array(self.box)
        on_plane = self.camera.on_plane(pointer, (low + high) / 2)
        Charges.handle(self, inp, np.clip(on_plane, low, high), over_hud)

    def paint(self, frame_dt: float) -> float:
        q = self.pointer.charge
        colour = (1.0, 0.55, 0.35) if q > 0 else (0.45, 0.8, 1.0) if q < 0 else (0.55, 0.55, 0.55)
        self.marker = (tuple(self.pointer.position), colour)
        self.decor = self.walls_decor if self.walls else None
        return Scene3D.paint(self, frame_dt)

    def hud(self, compact: bool = False, running: bool = True, small: bool = False) -> list:
        return Charges.hud(self, compact, running, small) + self.camera_hud(small)

    def stats(self) -> dict:
        row = Charges.stats(self)
        row["pointer_z"] = round(float(self.pointer.position[2]), 5)
        return row

    def close(self) -> None:
        super().close()
        self.walls_decor.destroy()


Charges.variants = {2: Charges, 3: Charges3D}

if __name__ == "__main__":
    main(Charges)
