"""The fixed-step clock: the course's frame-rate independence, in plain Python (no Taichi).

Two times are kept, as exact sums (``Fraction``) of the float lengths they add up, so frame
lengths that add to a whole number of ticks give exactly that many ticks whatever their order:

* ``time``: the simulated clock, the sum of the frame times handed to the world;
* ``tick_time``: the timestamp of the state, the sum of the tick lengths run so far.

A frame of ``frame_dt`` adds to ``time``; then whole ticks of exactly ``delta`` are due while at
least ``delta`` of unsimulated time remains (at most ``max_ticks_per_frame``: whole ticks beyond
the cap are dropped from ``time`` and counted in ``dropped_time``, so a slow machine shows slow
motion instead of spiralling), and what remains (less than ``delta``) is the interpolation
interval of the render positions.
"""
from __future__ import annotations

import functools
import math
from fractions import Fraction

#: Relative slack when comparing the clock with ``delta``, so frame times that add up to a whole
#: number of ticks (60 x 1/60 s against 240 x 1/240 s) give the same number of ticks despite rounding.
CLOCK_SLACK = 1e-9


@functools.lru_cache(maxsize=64)
def exact(seconds: float) -> Fraction:
    """The exact value of a float time: made once per distinct length (a world ticks with a few),
    since building a Fraction from a float costs more than the sums it goes into."""
    return Fraction(seconds)


def exact_steps(seconds: float, count: int) -> Fraction:
    """``count`` exact additions of ``seconds`` (one tick: no product to reduce)."""
    return exact(seconds) if count == 1 else count * exact(seconds)


class FixedStepClock:
    """``time``, ``tick_time``, ``ticks`` and ``dropped_time`` of one world.

    delta: the fixed tick (s), or ``None`` for the all-frame mode (one tick per frame).
    max_ticks_per_frame: the cap on the ticks one frame may run.
    """

    def __init__(self, delta: float | None, max_ticks_per_frame: int):
        self.delta = delta
        self.max_ticks_per_frame = max_ticks_per_frame
        self.exact_time = Fraction(0)
        self.exact_tick_time = Fraction(0)
        self.ticks = 0  #: ticks run since creation
        self.dropped_time = 0.0  #: seconds of frame time dropped by the tick cap, in total

    @property
    def time(self) -> float:
        return float(self.exact_time)

    @property
    def tick_time(self) -> float:
        return float(self.exact_tick_time)

    def add_time(self, dt: float, count: int = 1) -> None:
        """``count`` steps of ``dt`` given directly (``tick``/``run``): they add to ``time`` too."""
        self.exact_time += exact_steps(dt, count)

    def ticked(self, dt: float, count: int = 1) -> None:
        """Record ``count`` ticks of ``dt`` run (exactly ``count`` additions of ``dt``)."""
        self.exact_tick_time += exact_steps(dt, count)
        self.ticks += count

    def ticks_due(self, frame_dt: float) -> int:
        """Add a frame of ``frame_dt`` to ``time``; return the whole ticks of ``delta`` due now
        (at most ``max_ticks_per_frame``). Only with a ``delta``."""
        self.exact_time += exact(frame_dt)
        threshold = self.delta * (1.0 - CLOCK_SLACK)
        step = exact(self.delta)
        due = 0
        while due < self.max_ticks_per_frame and \
                float(self.exact_time - self.exact_tick_time - due * step) >= threshold:
            due += 1
        return due

    def settle(self) -> float:
        """After the due ticks ran: drop the whole ticks the cap left behind (adding them to
        ``dropped_time``) and return the interpolation interval, in [0, delta]."""
        delta = self.delta
        behind = float(self.exact_time - self.exact_tick_time)
        if behind >= delta * (1.0 - CLOCK_SLACK):
            dropped = math.floor(behind / delta + CLOCK_SLACK)
            self.exact_time -= dropped * exact(delta)
            self.dropped_time += dropped * delta
            behind = float(self.exact_time - self.exact_tick_time)
        return min(max(behind, 0.0), delta)

    def catch_up(self) -> None:
        """The all-frame mode: the frame was one tick of its whole length, so the state is at ``time``."""
        self.exact_tick_time = self.exact_time

    def checkpoint(self) -> dict:
        return {"time": self.exact_time, "tick_time": self.exact_tick_time, "ticks": self.ticks,
                "dropped_time": self.dropped_time}

    def restore(self, time: Fraction, tick_time: Fraction, ticks: int, dropped_time: float) -> None:
        self.exact_time, self.exact_tick_time = Fraction(time), Fraction(tick_time)
        self.ticks, self.dropped_time = ticks, float(dropped_time)
