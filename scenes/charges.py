"""Scene 2, charges (``python -m scenes.charges``): two kinds of particles with opposite charges,
pairwise (softened Coulomb) magnetism between all of them, and the mouse pointer as a fixed charge
that the user charges positive (left button, +), negative (right button, -) or uncharges (middle
button, 0). Damping lets the system settle; walls at the window border keep the particles in view.
"""
import numpy as np

import taichi_quantum as tq

from .app import Scene, step_damping
from .cli import main
from .render import Painter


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
        ("w", "walls at the window border on / off"),
        ("left / right or , / .", "damping: keep less / more velocity per second"),
    )
    default_integrator = "semi_implicit_euler"
    default_particles = 2000
    particles_help = "number of charged particles, half of each sign"
    default_size = (700, 700)  # fits a 768-px laptop screen with its title bar
    default_delta = 1 / 60
    view_center = (0.0, 0.0)
    view_height = 2.0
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
        self.world = tq.World(capacity=n, dim=2, integrator=self.options.integrator, delta=self.options.delta,
                              gravity_enabled=False, damping=self.default_damping, check_every=4,
                              max_ticks_per_frame=self.max_ticks_per_frame)
        half = self.view.width / 2, self.view.height / 2
        self.x0 = self.rng.uniform(-0.9, 0.9, (n, 2)) * np.array(half) + np.array(self.view_center)
        self.q = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
        self.ids = self.world.add_particles(self.x0, charges=self.q)
        self.pairs = self.world.add(tq.Magnetism(self.ids, k=self.k_pair, eps=self.eps_pair))
        self.pointer = self.world.add(tq.FixedMagnetism(self.ids, position=self.view_center, charge=0.0,
                                                        k=self.k_pointer, eps=self.eps_pointer))
        self.painter = Painter(n, palette=[(1.0, 0.42, 0.25), (0.3, 0.7, 1.0)], kinds=np.where(self.q > 0, 0, 1))
        self.strength = self.default_pointer_charge
        self.sign = 0  # pointer charge = sign * strength
        self.walls = True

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

    def after_simulate(self) -> None:
        if self.walls:
            self.bounce()

    def bounce(self) -> None:
        """Reflect the particles that crossed the window border back inside (a scene-level wall,
        applied once per frame through respawn, so the engine needs no wall generator)."""
        x = self.world.positions()
        low, high = self.view.origin, self.view.origin + np.array([self.view.width, self.view.height])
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
        q = self.pointer.charge
        colour = (1.0, 0.55, 0.35) if q > 0 else (0.45, 0.8, 1.0) if q < 0 else (0.55, 0.55, 0.55)
        self.painter.mark(self.view.to_screen(self.pointer.position), colour)
        return super().paint(frame_dt)

    def draw(self, renderer) -> None:
        renderer.circles(self.painter, self.world.count, self.radius_px)
        renderer.marker(self.painter, 9.0)

    def pointer_label(self) -> str:
        q = self.pointer.charge
        return "uncharged" if q == 0 else f"{'+' if q > 0 else '-'}{abs(q):g} C"

    def hud(self, compact: bool = False) -> list:
        lines = [f"pointer charge {self.pointer_label()}", "orange +1 C, blue -1 C"]
        if compact:
            return lines
        return lines + [f"damping {self.world.damping:.2f}: velocity kept per second",
                        f"walls {'on' if self.walls else 'off'}"]

    def widgets(self, ui) -> None:
        strength = ui.slider_float("pointer |q|", self.strength, 0.0, 100.0)
        if strength != self.strength:
            self.strength = strength
            self.set_sign(self.sign)
        damping = round(ui.slider_float("damping kept/s", self.world.damping, 0.0, 1.0), 3)
        if damping != round(self.world.damping, 3):  # the slider's ends are exactly 0 and 1
            self.world.damping = damping
        self.walls = ui.checkbox("walls (w)", self.walls)
        for label, sign in (("pointer + (LMB)", 1), ("pointer - (RMB)", -1), ("uncharge (MMB)", 0)):
            if ui.button(label):
                self.set_sign(sign)

    def stats(self) -> dict:
        p = self.pointer.position
        return {"pointer_x": round(float(p[0]), 5), "pointer_y": round(float(p[1]), 5),
                "pointer_charge": self.pointer.charge, "damping": self.world.damping, "walls": int(self.walls)}


if __name__ == "__main__":
    main(Charges)
