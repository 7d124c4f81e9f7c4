"""Where a frame's wall time goes: :class:`FramePacer` (how many ticks a window frame may run so that
it stays within :data:`FRAME_BUDGET_S`, so input is read and drawn at least 10 times a second),
:class:`Recent` (frames/s, simulated / real time and ticks dropped per second, over the last second)
and the HUD's energy meters (:class:`EnergyMeter`, :class:`ChunkedEnergy`: measured now and then,
never stalling a frame, with the time of the state they measured).

The bottom floor of ``scenes/`` with ``scenes.input``: it imports nothing of the project.
"""
import math
import statistics
import time
from collections import deque

#: The wall time a window frame aims at (input, simulation, energy, drawing): at most 0.1 s, so a
#: frame is read and drawn at least 10 times a second; the pacer fits the ticks into what is left.
FRAME_BUDGET_S = 0.08
#: The simulation may always take this share of the budget, however slow the drawing is (on a
#: loaded machine the drawing alone may nearly fill the budget and leave one tick a frame:
#: docs/architecture.md#the-figures-behind-the-codes-choices).
SIM_SHARE = 0.3
RECENT_S = 1.0  # frames/s, the simulated / real ratio and the drop rate cover the last second
PACER_SAMPLES = 9  # the tick and frame costs are medians of this many recent frames


class FramePacer:
    """The ticks one window frame may run: as many as fit the frame budget, from the medians of
    the recent cost of a tick and of the rest of a frame (input, drawing), less what the energy
    meter expects to take in this frame (it measures in some frames only: a median would not see
    it, and a frame of full ticks plus a measurement would stall), or as many as fit
    :data:`SIM_SHARE` of the budget if more; at least one and at most the scene's cap. The
    world drops the ticks beyond it and counts them (slow motion), exactly as it does beyond its
    tick cap. Until a tick has been timed a frame runs one."""

    def __init__(self, cap: int, budget_s: float = FRAME_BUDGET_S):
        self.cap, self.budget_s = cap, budget_s
        self._tick = deque(maxlen=PACER_SAMPLES)  # seconds per tick
        self._rest = deque(maxlen=PACER_SAMPLES)  # seconds of a frame outside the simulation

    @property
    def tick_s(self) -> float | None:
        return statistics.median(self._tick) if self._tick else None

    @property
    def rest_s(self) -> float:
        return statistics.median(self._rest) if self._rest else 0.0

    def allowed(self, energy_s: float = 0.0) -> int:
        """The ticks of a frame whose energy measurement is expected to take ``energy_s`` s."""
        tick = self.tick_s
        if tick is None:
            return 1
        tick = max(tick, 1e-9)
        fit = max((self.budget_s - self.rest_s - energy_s) // tick, SIM_SHARE * self.budget_s // tick)
        return int(min(self.cap, max(1, fit)))

    def record(self, ticks: int, sim_s: float, frame_s: float, energy_s: float = 0.0) -> None:
        """A frame ran ``ticks`` ticks in ``sim_s`` s and measured the energy in ``energy_s`` s of
        its ``frame_s`` s (leave out frames that compiled)."""
        if ticks > 0:
            self._tick.append(sim_s / ticks)
        self._rest.append(max(0.0, frame_s - sim_s - energy_s))


class Recent:
    """Figures over the last :data:`RECENT_S` of a clock (wall time in a window, the frames' clock off
    screen): frames/s (the frames drawn), and over the frames that simulated, simulated seconds per
    clock second and ticks dropped per clock second. A pause, or a switch between the fixed-delta and
    the all-frame mode, starts the simulated figures afresh (:meth:`restart`)."""

    def __init__(self):
        self._frames = deque()
        self._marks = deque()  # (clock, world.time, world.dropped_time)

    @staticmethod
    def _trim(marks, clock):
        while len(marks) > 2 and clock - marks[1][0] >= RECENT_S:
            marks.popleft()

    def frame(self, clock: float) -> None:
        self._frames.append((clock,))
        self._trim(self._frames, clock)

    def simulated(self, clock: float, sim_time: float, dropped_time: float) -> None:
        self._marks.append((clock, sim_time, dropped_time))
        self._trim(self._marks, clock)

    def restart(self) -> None:
        """Forget the simulated figures: what follows is not measured like what came before (paused
        time is neither simulated nor slow motion; the all-frame mode drops no ticks)."""
        self._marks.clear()

    @property
    def fps(self) -> float:
        f = self._frames
        return (len(f) - 1) / (f[-1][0] - f[0][0]) if len(f) >= 2 and f[-1][0] > f[0][0] else 0.0

    def _rate(self, column: int) -> float | None:
        m = self._marks
        if len(m) < 2 or m[-1][0] <= m[0][0]:
            return None
        return (m[-1][column] - m[0][column]) / (m[-1][0] - m[0][0])

    @property
    def ratio(self) -> float | None:
        """Simulated seconds per clock second (None until two simulated frames)."""
        return self._rate(1)

    @property
    def dropped_per_s(self) -> float:
        """Seconds of frame time the world dropped per clock second, lately."""
        return self._rate(2) or 0.0


class EnergyMeter:
    """The HUD's energy (``value``: kinetic, potential, total in J, or None), measured with the
    world's ``energy()`` when due: off screen on each written frame; in a window every frame while
    a measurement costs under :data:`CHEAP_S`, else at most a tenth of the wall time, and only every
    :data:`RETRY_S` when one measurement would take more than half a frame's budget. ``at``: the simulated time
    (``tick_time``) of the state measured; ``wall``: the clock time it was taken."""

    CHEAP_S = 0.002
    MOST_S = 0.5 * FRAME_BUDGET_S  # a measurement beyond this would stall a frame: measured rarely
    RETRY_S = 10.0  # how often a costly measurement is still taken (its cost may have been a fluke)
    every_frame = False  # set by the app when the scene wants the energy's growth frame by frame

    def __init__(self):
        self.value = self.at = self.wall = None
        self._costs = deque(maxlen=5)  # recent measurements' wall times (the first, compiling, left out)
        self.skipped = False  # too costly to measure in a window every time
        self._first = True

    @property
    def cost_s(self) -> float:
        return statistics.median(self._costs) if self._costs else 0.0

    @cost_s.setter
    def cost_s(self, value: float) -> None:
        self._costs.append(value)

    def age(self, now: float) -> float | None:
        return None if self.wall is None else max(0.0, now - self.wall)

    def _due(self, now: float) -> bool:
        """Whether a window frame at clock ``now`` measures."""
        cost = self.cost_s
        self.skipped = cost > self.MOST_S
        since = math.inf if self.wall is None else now - self.wall
        return since >= self.RETRY_S if self.skipped else self.every_frame or cost <= self.CHEAP_S or since >= 10 * cost

    def expected_s(self) -> float:
        """What this window frame's measurement is expected to take (s): 0 when none is due."""
        return self.cost_s if self._due(time.perf_counter()) else 0.0

    def update(self, world, written: bool, offscreen: bool) -> bool:
        """Measure if due; True when ``value`` is new."""
        now = time.perf_counter()
        if not (written if offscreen else self._due(now)):
            return False
        self.value = world.energy()
        self.at, self.wall = world.tick_time, now
        if self._first:  # the first measurement compiles its kernels: it says nothing of the cost
            self._first = False
        else:
            self.cost_s = time.perf_counter() - now
        return True

    def forget(self) -> None:
        self.value = self.at = self.wall = None


class ChunkedEnergy(EnergyMeter):
    """An energy too costly for one frame (all pairs), spread over frames: a snapshot of the state
    (:meth:`snapshot`, returning its number of pairs), then a share of the pairs each frame
    (:meth:`advance`), and ``value`` once all are summed (:meth:`finish`). The share is
    :data:`WINDOW_SHARE` of the frame budget in a window and a fixed :data:`OFFSCREEN_PAIRS` off
    screen (so off-screen runs repeat exactly)."""

    WINDOW_SHARE = 0.15
    OFFSCREEN_PAIRS = 1_000_000
    FIRST_PAIRS = 50_000  # the first share of a window, before a pair has been timed

    def __init__(self):
        super().__init__()
        self._pending = None  # (pairs done, pairs in all, snapshot tick_time, snapshot clock)
        self._s_per_pair = None

    @property
    def progress(self) -> float | None:
        """How much of the measurement under way is done (0..1), None between measurements."""
        return None if self._pending is None else self._pending[0] / max(1, self._pending[1])

    def snapshot(self, world) -> int:
        raise NotImplementedError

    def expected_s(self) -> float:
        return self.cost_s  # a share every frame

    def advance(self, start: int, budget: int) -> int:
        """Sum about ``budget`` more pairs from pair ``start`` on; returns the pairs done so far."""
        raise NotImplementedError

    def finish(self) -> dict:
        raise NotImplementedError

    def update(self, world, written: bool, offscreen: bool) -> bool:
        if self._pending is None:
            self._pending = (0, self.snapshot(world), world.tick_time, time.perf_counter())
        done, total, at, wall = self._pending
        if offscreen:
            budget = self.OFFSCREEN_PAIRS
        elif self._s_per_pair is None:
            budget = self.FIRST_PAIRS
        else:
            budget = max(1, int(self.WINDOW_SHARE * FRAME_BUDGET_S / self._s_per_pair))
        start = time.perf_counter()
        reached = self.advance(done, budget)
        spent = time.perf_counter() - start
        if reached > done:
            rate = spent / (reached - done)
            self._s_per_pair = rate if self._s_per_pair is None else 0.7 * self._s_per_pair + 0.3 * rate
        self.cost_s = spent
        if reached < total:
            self._pending = (reached, total, at, wall)
            return False
        self._pending = None
        self.value, self.at, self.wall = self.finish(), at, wall
        return True

    def forget(self) -> None:
        super().forget()
        self._pending = None


def age_text(meter: EnergyMeter, now: float, offscreen: bool) -> str:
    """How old the meter's value is, for the HUD: 'now', '2.4 s old', or off screen its simulated time."""
    if offscreen:
        return f"at t = {meter.at:.3f} s"
    age = meter.age(now)
    return "now" if age is None or age < 0.1 else f"{age:.1f} s old" if age < 90 else f"{age / 60:.0f} min old"


def finite(value: dict | None) -> bool:
    return value is None or math.isfinite(value["total"])
