"""Extreme cases and very long runs.

Each extreme case is a small world run for a fixed number of ticks with every integrator, the
engine's own divergence check on (``check_every=10``). Its outcome: whether the state stayed finite,
whether (and when) the engine raised :class:`~taichi_quantum.SimulationDiverged`, the relative energy
drift, and a case-specific check against what the physics says should happen.
"""
from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

import taichi_quantum as tq
from taichi_quantum.builders import GRAVITY, TICK, oscillator_bank
from taichi_quantum.integrators import REGISTRY


@dataclass
class Case:
    """``setup(world)`` adds particles and generators and returns (x0, v0); ``check(world, x0, v0,
    t)`` says in words how the end state compares with the physics and whether that is right (None:
    nothing to compare). diverges: which integrators should blow up (and be caught by the engine):
    "" none, "explicit" the explicit ones (not the implicit), "all" every one."""

    key: str
    name: str
    expect: str
    setup: object
    check: object
    dt: float = TICK
    gravity: bool = False
    tick_fraction: float = 1.0  # of cfg.extreme_ticks
    diverges: str = ""

    def should_diverge(self, integrator: str) -> bool:
        return self.diverges == "all" or (self.diverges == "explicit" and not REGISTRY[integrator].implicit)


def _max_move(world, x0, _v0, _t):
    moved = float(np.max(np.linalg.norm(world.positions() - x0, axis=1)))
    return f"moved {moved:.3g} m", moved == 0.0


def _coincident(world):
    x0 = np.zeros((2, 2))
    ids = world.add_particles(x0, charges=1.0)
    world.add(tq.Magnetism(ids, k=1.0, eps=0.0))
    return x0, np.zeros_like(x0)


def _near_coincident(world):
    x0 = np.array([[-5e-7, 0.0], [5e-7, 0.0]])
    ids = world.add_particles(x0, charges=1.0)
    world.add(tq.Magnetism(ids, k=1.0, eps=0.0))
    return x0, np.zeros_like(x0)


def _separation(world, _x0, _v0, t):
    x, v = world.positions(), world.velocities()
    return f"separation {np.linalg.norm(x[0] - x[1]):.3g} m, speed {np.linalg.norm(v[0]):.3g} m/s", None


def _zero_spring(rest):
    def setup(world):
        x0 = np.array([[0.5, 0.5], [0.5, 0.5]])
        world.add_particles(x0)
        world.add(tq.Spring([[0, 1]], stiffness=10.0, rest_length=rest))
        return x0, np.zeros_like(x0)
    return setup


def _drag_from_rest(world):
    x0 = np.zeros((1, 2))
    ids = world.add_particles(x0, masses=1.0)
    world.add(tq.Drag(ids, k1=0.0, k2=1.0))
    return x0, np.zeros_like(x0)


def _terminal(world, _x0, _v0, t):
    # Quadratic drag falling from rest: v = v_t tanh(g t / v_t), v_t = sqrt(m g / k2).
    g = -GRAVITY[1]
    v_t = math.sqrt(g / 1.0)
    exact = -v_t * math.tanh(g * t / v_t)
    err = abs(world.velocities()[0, 1] - exact)
    return f"|v - v_exact| = {err:.2g} m/s (v_exact = {exact:.4g})", err < 1e-2


def _mass_on_spring(mass, v0):
    def setup(world):
        x0 = np.array([[1.0, 0.0]])
        ids = world.add_particles(x0, np.array([v0]), masses=mass)
        world.add(tq.FixedSpring(ids, anchors=np.zeros((1, 2)), stiffness=1.0, rest_length=0.0))
        return x0, np.array([v0], dtype=float)
    return setup


def _huge_mass_check(world, x0, v0, t):
    # w = 1e-15 rad/s: the spring is negligible, the particle coasts at v0.
    err = float(np.linalg.norm(world.positions()[0] - (x0[0] + v0[0] * t)))
    return f"|x - (x0 + v0 t)| = {err:.2g} m", err < 1e-9


def _fixed(world):
    x0 = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]])
    ids = world.add_particles(x0, masses=np.array([math.inf, 1.0, 1.0, 1.0]), charges=np.array([1.0, -1.0, 1.0, -1.0]))
    world.add(tq.Spring([[0, 1], [1, 2], [2, 3]], stiffness=50.0, rest_length=0.8))
    world.add(tq.Drag(ids, k1=0.5, k2=0.1))
    world.add(tq.Magnetism(ids, k=0.1, eps=1e-2))
    return x0, np.zeros_like(x0)


def _fixed_check(world, x0, _v0, _t):
    moved = float(np.linalg.norm(world.positions()[0] - x0[0]))
    speed = float(np.linalg.norm(world.velocities()[0]))
    return f"fixed particle moved {moved:.3g} m, speed {speed:.3g} m/s", moved == 0.0 and speed == 0.0


def _fast_drag(world):
    x0 = np.zeros((1, 2))
    v0 = np.array([[1e4, 0.0]])
    ids = world.add_particles(x0, v0)
    world.add(tq.Drag(ids, k1=0.0, k2=1.0))
    return x0, v0


def _fast_drag_check(world, _x0, v0, t):
    s0 = v0[0, 0]
    exact = s0 / (1 + s0 * t)  # quadratic drag along a line, k2 = m = 1
    speed = float(np.linalg.norm(world.velocities()[0]))
    return f"speed {speed:.3g} m/s (exact {exact:.3g})", abs(speed - exact) <= 0.01 * exact


def _free_flight(world):
    x0 = np.zeros((1, 2))
    v0 = np.array([[1e200, 0.0]])
    world.add_particles(x0, v0)
    return x0, v0


def _free_flight_check(world, x0, v0, t):
    err = abs(world.positions()[0, 0] / (v0[0, 0] * t) - 1)
    return f"relative position error {err:.2g}", err < 1e-12


def _big_step_check(world, _x0, _v0, _t):
    x = world.positions()
    return f"|x| = {np.linalg.norm(x[0]):.3g} m", None


CASES = (
    Case("coincident", "coincident charges (eps = 0)", "no force at r = 0: stay put, finite", _coincident,
         _max_move),
    Case("near_coincident", "near-coincident charges (r = 1e-6 m, eps = 0)", "finite; a step this coarse "
         "(F = 1e12 N) does not conserve energy", _near_coincident, _separation),
    Case("zero_spring", "zero-length spring, rest length 0", "zero force: stay put, finite", _zero_spring(0.0),
         _max_move),
    Case("zero_spring_rest", "zero-length spring, rest length 1", "no direction, zero force: stuck "
         "(unstable equilibrium)", _zero_spring(1.0), _max_move),
    Case("drag_rest", "zero velocity under quadratic drag, gravity on", "finite, v = v_t tanh(g t / v_t)",
         _drag_from_rest, _terminal, gravity=True),
    Case("tiny_mass", "tiny mass (1e-12 kg) on a spring, k = 1", "w h = 4e3: explicit integrators blow up, "
         "caught", _mass_on_spring(1e-12, [0.0, 0.0]), _big_step_check, diverges="explicit"),
    Case("huge_mass", "huge mass (1e30 kg) on a spring, k = 1", "coasts at v0", _mass_on_spring(1e30, [1.0, 0.0]),
         _huge_mass_check),
    Case("fixed", "fixed particle in a chain (springs, drag, charges, gravity)", "the fixed one never moves",
         _fixed, _fixed_check, gravity=True),
    Case("fast_drag", "very large velocity under quadratic drag (1e4 m/s, k2 = 1)", "stiff drag, k2 |v| h / m = "
         "42: blows up, caught", _fast_drag, _fast_drag_check, diverges="all"),
    Case("free_flight", "very large velocity, free flight (1e200 m/s)", "finite positions; kinetic energy "
         "overflows", _free_flight, _free_flight_check),
    Case("big_dt", "very large dt (w h = 10, oscillator)", "explicit integrators blow up, caught; implicit "
         "Euler decays", _mass_on_spring(1.0, [0.0, 0.0]), _big_step_check, dt=10.0, tick_fraction=0.5,
         diverges="explicit"),
)


def _rel_drift(e0: float, e1: float) -> float:
    if not (math.isfinite(e0) and math.isfinite(e1)):
        return math.nan
    return (e1 - e0) / abs(e0) if e0 != 0 else e1 - e0


def run_case(case: Case, integrators, cfg, progress) -> list[dict]:
    rows = []
    with tq.World(capacity=8, dim=2, gravity=GRAVITY, gravity_enabled=case.gravity, check_every=10) as world:
        x0, v0 = case.setup(world)
        ids = np.arange(len(x0))
        ticks = max(10, int(cfg.extreme_ticks * case.tick_fraction))
        for name in integrators:
            world.integrator = name
            world.respawn(ids, x0, v0)
            world.reset_energy_reference()  # the divergence check measures growth from this start
            with np.errstate(all="ignore"), warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                e0 = world.energy()["total"]
                diverged, cause = "", ""
                before = world.ticks
                try:
                    done = world.run(ticks, case.dt)
                except tq.SimulationDiverged as err:
                    done = err.tick - before  # the tick after which the check found it
                    diverged = str(done)
                    cause = getattr(err, "reason", "non_finite")
                x, v = world.positions(), world.velocities()
                finite = bool(np.all(np.isfinite(x)) and np.all(np.isfinite(v)))
                e1 = world.energy()["total"]
                if case.should_diverge(name):
                    check, ok = ("blew up and was caught" if diverged else "not caught"), bool(diverged)
                elif finite:
                    check, ok = case.check(world, x0, v0, done * case.dt)
                else:
                    check, ok = "state not finite", False
            warned = [str(w.message).split(":")[0] for w in caught if not issubclass(w.category, DeprecationWarning)]
            rows.append({"case": case.name, "integrator": name, "ticks": done, "dt": case.dt, "finite": finite,
                         "diverged_at_tick": diverged, "detected_by": cause, "energy_start": e0,
                         "energy_end": e1, "energy_drift": _rel_drift(e0, e1), "check": check,
                         "as_expected": "" if ok is None else ("yes" if ok else "no"), "expect": case.expect,
                         "key": case.key, "warnings": len(warned),
                         "first_warning": warned[0] if warned else ""})
            progress.advance(f"extreme {name}")
    return rows


def extreme_study(cases, integrators, cfg, progress) -> list[dict]:
    rows = []
    for case in cases:
        rows += run_case(case, integrators, cfg, progress)
    return rows


#: z = w h of the oscillators in the long run (one world, one oscillator per z).
LONG_Z = (0.01, 0.1, 0.5, 1.0)


def long_run_study(integrators, ticks: int, max_seconds: float, progress,
                   samples: int = 60) -> tuple[list[dict], list[dict]]:
    """Energy drift of each integrator over ``ticks`` ticks of TICK on oscillators at ``LONG_Z``,
    advanced by one ``world.run`` per sample (one kernel launch each for the explicit integrators;
    implicit Euler launches once per tick), cut short after about ``max_seconds`` (the last sample
    moves to where the rate so far puts the cap; the rows give the ticks actually run).

    Returns (summary rows ``integrator, z, ticks, drift, max_deviation, theory_drift, seconds``,
    series rows ``integrator, z, tick, deviation`` at about ``samples`` tick counts spaced evenly in
    log(tick), so a log-log plot shows every decade). theory_drift is the
    growth of the energy norm squared, amplification(z)^(2 ticks) - 1.
    """
    z = np.array(LONG_Z)
    w = z / TICK
    count = len(z)
    x0 = np.tile([1.0, 0.0], (count, 1))
    e0 = 0.5 * w * w  # unit mass, |x0| = 1, v0 = 0
    summary, series = [], []
    marks = np.unique(np.round(np.geomspace(1, ticks, samples)).astype(np.int64))
    world, ids = oscillator_bank(w, x0=(1.0, 0.0), check_every=0)
    with world:
        for name in integrators:
            world.integrator = name
            world.respawn(ids, x0)
            world.run(1, TICK)  # compile, then start again
            world.respawn(ids, x0)
            deviation_max = np.zeros(count)  # inf once the energy has overflowed
            start = time.perf_counter()
            done = 0
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore")
                for mark in marks:
                    elapsed = time.perf_counter() - start
                    if elapsed >= max_seconds:
                        break
                    step = int(mark) - done
                    if done and elapsed + elapsed / done * step > max_seconds:
                        # the last sample at the cap: as many ticks as the rate so far says still fit
                        step = max(1, int((max_seconds - elapsed) * done / elapsed))
                    world.run(step, TICK)
                    done += step
                    x, v = world.positions(), world.velocities()
                    energy = 0.5 * np.sum(v * v, axis=1) + 0.5 * w * w * np.sum(x * x, axis=1)
                    deviation = energy / e0 - 1
                    deviation_max = np.where(np.isfinite(deviation), np.maximum(deviation_max, np.abs(deviation)),
                                             np.inf)
                    for i in range(count):
                        series.append({"integrator": name, "z": float(z[i]), "tick": done,
                                       "deviation": float(deviation[i])})
            seconds = time.perf_counter() - start
            for i in range(count):
                amp = REGISTRY[name].amplification(float(z[i]))
                log_growth = 2 * done * math.log(amp)
                theory = math.expm1(log_growth) if log_growth < 700 else math.inf
                summary.append({"integrator": name, "z": float(z[i]), "ticks": done,
                                "drift": float(deviation[i]), "max_deviation": float(deviation_max[i]),
                                "theory_drift": theory, "seconds": seconds})
            progress.advance(f"long run {name}")
    return summary, series
