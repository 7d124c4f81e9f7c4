"""Property-based tests (hypothesis) on random worlds.

Every new World compiles its kernels, so the examples share one world per module with a fixed
topology (a spring chain with two cross springs, fixed springs at both ends, drag, magnetism and a
fixed charge on every particle); each example draws new *run-time* values for it (particle states,
stiffness, rest lengths, drag, charges, eps, gravity, damping, the integrator and the step), which
recompiles nothing.
"""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import taichi_quantum as tq
from taichi_quantum.integrators import REGISTRY

N = 8
PAIRS = np.array([[i, i + 1] for i in range(N - 1)] + [[0, 4], [2, 6]])
ENDS = np.array([0, N - 1])
PROPERTY_SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])


class Shared:
    """The module's world and handles on its generators."""

    def __init__(self):
        self.world = tq.World(capacity=N + 2, dim=2, integrator="rk4", check_every=10)
        ids = self.world.add_particles(np.random.default_rng(0).uniform(-1, 1, (N, 2)))
        self.drag = self.world.add(tq.Drag(ids, k1=0.0, k2=0.0))
        self.springs = self.world.add(tq.Spring(PAIRS, stiffness=1.0, rest_length=0.5))
        self.anchors = self.world.add(tq.FixedSpring(ENDS, anchors=np.zeros((2, 2)), stiffness=1.0))
        self.charges = self.world.add(tq.Magnetism(ids, k=0.0, eps=0.1))
        self.pointer = self.world.add(tq.FixedMagnetism(ids, position=(0.0, 0.0), charge=0.0, k=0.0, eps=0.1))
        self.ids = ids


@pytest.fixture(scope="module")
def shared():
    s = Shared()
    yield s
    s.world.close()


def reals(low, high, shape=None):
    elements = st.floats(low, high, allow_nan=False, allow_infinity=False)
    return elements if shape is None else st.lists(elements, min_size=int(np.prod(shape)),
                                                   max_size=int(np.prod(shape))).map(
        lambda xs: np.array(xs).reshape(shape))


@st.composite
def physics(draw, conservative=False):
    """Random parameters for the shared topology; ``conservative``: internal forces only."""
    p = {
        "x": draw(reals(-1, 1, (N, 2))), "v": draw(reals(-1, 1, (N, 2))), "m": draw(reals(0.2, 5.0, (N,))),
        "q": draw(reals(-1, 1, (N,))), "stiffness": draw(reals(0, 50, (len(PAIRS),))),
        "rest": draw(reals(0, 1, (len(PAIRS),))), "k_mag": draw(reals(0, 0.1)), "eps": draw(reals(0.01, 1)),
        "integrator": draw(st.sampled_from(tq.INTEGRATORS)),
    }
    if conservative:
        p.update(anchor_k=np.zeros(2), k1=np.zeros(N), k2=np.zeros(N), pointer_q=0.0, gravity=np.zeros(2),
                 damping=1.0, fixed=-1)
    else:
        p.update(anchor_k=draw(reals(0, 50, (2,))), k1=draw(reals(0, 1, (N,))), k2=draw(reals(0, 0.5, (N,))),
                 pointer_q=draw(reals(-1, 1)), gravity=draw(reals(-10, 10, (2,))), damping=draw(reals(0, 1)),
                 fixed=draw(st.integers(-1, N - 1)))  # which particle is fixed (-1: none)
    return p


def stable_dt(p) -> float:
    """A step well inside the integrator's stability region for these parameters.

    Highest frequency by Gershgorin: w^2 <= max_i (1/m_i) sum over i's couplings of the stiffness
    (2 per spring end, as the spring Jacobian's rows sum to twice k; softened Coulomb contributes at
    most 2 k |q_i q_j| / eps^1.5). Drag's rate ``(k1 + 2 k2 |v|)/m`` is kept below 0.5 / dt, with
    |v| bounded by the start speed plus the terminal speed ``sqrt(m g / k2)``.
    """
    w2 = 0.0
    for i in range(N):
        k = 2 * p["stiffness"][(PAIRS == i).any(axis=1)].sum() + (p["anchor_k"][list(ENDS).index(i)]
                                                                  if i in ENDS else 0)
        k += 2 * p["k_mag"] * abs(p["q"][i]) * (np.abs(p["q"]).sum() + abs(p["pointer_q"])) / p["eps"] ** 1.5
        w2 = max(w2, k / p["m"][i])
    z = 0.5 * min(REGISTRY[p["integrator"]].stability_limit, 2.0) or 0.05  # limit 0: slow growth only
    g = float(np.linalg.norm(p["gravity"]))
    drag = float(np.max((p["k1"] + 2 * p["k2"] * 3.0 + 2 * np.sqrt(p["k2"] * p["m"] * g)) / p["m"]))
    return min(z / math.sqrt(w2) if w2 else 0.05, 0.5 / drag if drag else 0.05, 0.05)


def apply(shared, p) -> None:
    """Give the shared world the drawn parameters (respawn + run-time setters: no recompile)."""
    w = shared.world
    masses = p["m"].copy()
    v = p["v"].copy()
    if p["fixed"] >= 0:
        masses[p["fixed"]] = math.inf
        v[p["fixed"]] = 0.0
    w.integrator = p["integrator"]
    w.respawn(shared.ids, p["x"], v, masses=masses, charges=p["q"])
    shared.springs.stiffness, shared.springs.rest_length = p["stiffness"], p["rest"]
    shared.anchors.stiffness = p["anchor_k"]
    shared.anchors.anchors = p["x"][ENDS] + 0.1
    shared.charges.k = shared.pointer.k = p["k_mag"]
    shared.charges.eps = shared.pointer.eps = p["eps"]
    shared.pointer.charge = p["pointer_q"]
    shared.drag.k1, shared.drag.k2 = p["k1"], p["k2"]
    w.gravity = p["gravity"]
    w.damping = p["damping"]
    w.reset_energy_reference()


@PROPERTY_SETTINGS
@given(p=physics())
def test_random_worlds_stay_finite_at_stable_steps(shared, p):
    apply(shared, p)
    dt = stable_dt(p)
    for _ in range(100):  # check_every = 10: the finiteness and energy checks run ten times
        shared.world.tick(dt)
    assert np.all(np.isfinite(shared.world.positions())) and np.all(np.isfinite(shared.world.velocities()))


@PROPERTY_SETTINGS
@given(p=physics(conservative=True))
def test_internal_forces_conserve_momentum(shared, p):
    apply(shared, p)
    if REGISTRY[p["integrator"]].implicit:
        shared.world.solver.tolerance = 1e-12  # CG leaves a residual; momentum holds up to it
    p0 = shared.world.momentum()
    scale = float(np.sum(np.abs(p["v"]) * p["m"][:, None])) + 1.0
    dt = stable_dt(p)
    for _ in range(50):
        shared.world.tick(dt)
    assert np.max(np.abs(shared.world.momentum() - p0)) <= 1e-9 * scale


@PROPERTY_SETTINGS
@given(p=physics(), drag_only=st.booleans())
def test_drag_and_damping_never_add_energy(shared, p, drag_only):
    """With drag and damping as the only forces (no gravity, springs or charges), no tick of any
    integrator at a stable step may increase the kinetic energy."""
    p.update(stiffness=np.zeros(len(PAIRS)), anchor_k=np.zeros(2), k_mag=0.0, gravity=np.zeros(2))
    if drag_only:
        p["damping"] = 1.0
    apply(shared, p)
    dt = stable_dt(p)
    kinetic = shared.world.energy()["kinetic"]
    for _ in range(30):
        shared.world.tick(dt)
        now = shared.world.energy()["kinetic"]
        assert now <= kinetic * (1 + 1e-12) + 1e-300
        kinetic = now


# -- bad input ----------------------------------------------------------------------------------
def fingerprint(shared) -> tuple:
    """Everything a rejected call must leave alone, raw device rows included."""
    w = shared.world
    settings, particles, _ = w.to_checkpoint()
    rows = tuple(particles[r].tobytes() for r in ("x", "v", "a"))
    gens = tuple(np.asarray(getattr(g, name)).tobytes() for g, names in (
        (shared.drag, ("ids", "k1", "k2")), (shared.springs, ("pairs", "stiffness", "rest_length")),
        (shared.anchors, ("ids", "anchors", "stiffness", "rest_length")), (shared.charges, ("ids", "k", "eps")),
        (shared.pointer, ("ids", "position", "charge", "k", "eps"))) for name in names)
    clock = tuple(settings[k] for k in ("time", "tick_time", "ticks", "lead", "acc_valid"))
    return (rows, gens, w.count, clock, w.integrator,
            w.gravity.tobytes(), w.gravity_enabled, w.damping, w.delta, w.energy_growth_limit,
            w.masses().tobytes(), w.charges().tobytes(), len(w.generators))


not_a_number = st.sampled_from([math.nan, math.inf, -math.inf])
junk = st.one_of(st.text(max_size=3), st.none(), st.just([1, "a"]), st.just(object()), st.just({"a": 1}))
bad_step = st.one_of(st.floats(max_value=0.0, allow_nan=False), not_a_number, junk, st.just(True))
bad_count = st.one_of(st.integers(max_value=0), st.floats(0.5, 3.5), st.text(max_size=2))
bad_ids = st.one_of(st.lists(st.integers(N, 10 ** 6), min_size=1, max_size=3),
                    st.lists(st.integers(-10 ** 6, -1), min_size=1, max_size=3),
                    st.just([1, 1]), st.just([0.5]), st.just("ab"), st.just([[0, 1]]))


def positions_of_wrong_shape(draw):
    shape = draw(st.sampled_from([(1, 3), (2,), (1, 2, 2), (0,), (3, 1)]))
    return np.zeros(shape)


BAD_CALLS = {
    "tick dt": lambda w, s, d: w.tick(d.draw(bad_step)),
    "simulate frame_dt": lambda w, s, d: w.simulate(d.draw(bad_step)),
    "damping": lambda w, s, d: setattr(w, "damping", d.draw(st.one_of(
        st.floats(1.0, 1e9, exclude_min=True), st.floats(-1e9, 0.0, exclude_max=True), not_a_number, junk))),
    "delta": lambda w, s, d: setattr(w, "delta", d.draw(bad_step.filter(lambda x: x is not None))),
    "integrator": lambda w, s, d: setattr(w, "integrator", d.draw(st.one_of(
        st.text(max_size=12).filter(lambda t: t not in tq.INTEGRATORS), st.integers(), st.none()))),
    "gravity": lambda w, s, d: setattr(w, "gravity", d.draw(st.one_of(
        st.lists(st.floats(-10, 10), min_size=3, max_size=4), st.just([0.0, math.nan]), st.just("up")))),
    "gravity_enabled": lambda w, s, d: setattr(w, "gravity_enabled", d.draw(st.one_of(st.integers(), junk))),
    "energy_growth_limit": lambda w, s, d: setattr(w, "energy_growth_limit", d.draw(st.one_of(
        st.floats(max_value=1.0), junk))),
    "add_particles positions": lambda w, s, d: w.add_particles(d.draw(st.one_of(
        st.just(np.full((1, 2), math.nan)), st.builds(lambda: np.zeros((3, 2))),  # 3 > free capacity 2
        st.composite(positions_of_wrong_shape)()))),
    "add_particles masses": lambda w, s, d: w.add_particles(np.zeros((1, 2)), masses=d.draw(st.one_of(
        st.floats(max_value=0.0), st.just(math.nan), st.just([1.0, 2.0]), st.just("heavy")))),
    "add_particles moving fixed particle": lambda w, s, d: w.add_particles(
        np.zeros((1, 2)), np.ones((1, 2)), masses=math.inf),
    "respawn ids": lambda w, s, d: w.respawn(d.draw(bad_ids), np.zeros((1, 2))),
    "respawn velocities": lambda w, s, d: w.respawn([0], np.zeros((1, 2)), d.draw(st.one_of(
        st.just(np.full((1, 2), math.inf)), st.just(np.zeros((2, 2))), st.just("fast")))),
    "spring stiffness": lambda w, s, d: setattr(s.springs, "stiffness", d.draw(st.one_of(
        st.floats(max_value=-1e-300), st.just(np.ones(3)), not_a_number, junk))),
    "spring rest_length": lambda w, s, d: setattr(s.springs, "rest_length", d.draw(st.one_of(
        st.floats(max_value=-1e-300), not_a_number))),
    "anchors": lambda w, s, d: setattr(s.anchors, "anchors", d.draw(st.one_of(
        st.just(np.zeros((3, 2))), st.just(np.full((2, 2), math.nan)), st.just("here")))),
    "fixed spring ids": lambda w, s, d: setattr(s.anchors, "ids", d.draw(st.one_of(
        st.lists(st.integers(N, 10 ** 6), min_size=2, max_size=2), st.just([0]), st.just([0, 1, 2]), st.just([0.0, 1.0])))),
    "drag k1": lambda w, s, d: setattr(s.drag, "k1", d.draw(st.one_of(st.floats(max_value=-1e-300), not_a_number))),
    "magnetism eps": lambda w, s, d: setattr(s.charges, "eps", d.draw(st.one_of(
        st.floats(max_value=-1e-300), not_a_number, junk))),
    "pointer position": lambda w, s, d: setattr(s.pointer, "position", d.draw(st.one_of(
        st.just((0.0, 0.0, 0.0)), st.just((math.nan, 0.0)), junk))),
    "pointer charge": lambda w, s, d: setattr(s.pointer, "charge", d.draw(st.one_of(not_a_number, junk))),
    "add a spring to unknown particles": lambda w, s, d: w.add(tq.Spring([[0, d.draw(st.integers(N, 1000))]])),
    "add drag on unknown particles": lambda w, s, d: w.add(tq.Drag(d.draw(bad_ids), k1=0.1)),
    "add a generator of another world": lambda w, s, d: w.add(s.drag),
    "add something else": lambda w, s, d: w.add(d.draw(junk)),
}


@settings(max_examples=80, deadline=None)
@given(data=st.data())
def test_bad_input_is_rejected_and_changes_nothing(shared, data):
    w = shared.world
    if w.to_checkpoint()[0]["lead"] == 0:
        w.integrator = "leapfrog"  # a staggered velocity: any premature synchronisation would show
        w.reset_energy_reference()
        w.tick(1e-3)
    name = data.draw(st.sampled_from(sorted(BAD_CALLS)), label="call")
    before = fingerprint(shared)
    with pytest.raises((ValueError, TypeError)):
        BAD_CALLS[name](w, shared, data)
    assert fingerprint(shared) == before, name
