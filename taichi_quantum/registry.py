"""A world's force generators, the code compiled for them, and how current its integrator's caches are.

:class:`Registry` is the part of :class:`~taichi_quantum.World` that holds the generators in the
order they were added, the :class:`~taichi_quantum.integrators.Stages` built for them (again when a
field store they read has grown) and the count of parameter writes the integrator's caches were
made under. A parameter write changes its generator's fields and counts itself in the registry's
``Revisions`` (data the generators share through their ``Binding``); the world asks
:meth:`Registry.behind` before it uses the caches, so nothing calls back up into it.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from . import arena
from .forces import Binding, ForceGenerator, Revisions
from .integrators import Integrator, Stages
from .state import ParticleState


class Registry:
    """One world's generators and their stages (see the module docstring)."""

    def __init__(self, state: ParticleState):
        self._state = state
        self.generators: list[ForceGenerator] = []
        self._stages: Stages | None = None
        self.revisions = Revisions()
        self._seen = 0

    @property
    def stages(self) -> Stages:
        """The stage functions and helper kernels for the generators (built again when a field
        store they read has grown)."""
        if self._stages is None or self._stages.stale():
            self._stages = Stages(self._state, tuple(self.generators))
        return self._stages

    def check(self, generator, count: int, scheme: Integrator) -> None:
        """Raise unless ``generator`` can join a world of ``count`` particles run by ``scheme``: a
        force generator whose ids exist, that the integrator runs, whose registry fits in the memory
        available. Changes nothing."""
        if not isinstance(generator, ForceGenerator):
            raise TypeError(f"add() takes a force generator (Drag, Spring, ...), got {type(generator).__name__}")
        state = self._state
        generator.check_binding(count, state.dim)
        scheme.check_generators((generator,))
        arena.require(*generator.layout(state.slots, state.dim, state.real),
                      f"generator ({type(generator).__name__} of {generator.size:,} entries)")

    def add(self, generator: ForceGenerator, count: Callable[[], int], positions: Callable[[], np.ndarray]) -> None:
        """Bind ``generator`` (passed by :meth:`check`) to the world of ``count`` particles at
        ``positions`` and append it; the stages are built again at their next use."""
        generator.bind(Binding(self._state, count, positions, self.revisions))
        self.generators.append(generator)
        self._stages = None
        self.seen()

    def behind(self) -> bool:
        """True when a generator's parameters were written since :meth:`seen`."""
        return self.revisions.count != self._seen

    def seen(self) -> None:
        """The integrator's caches are now those of the generators' current parameters."""
        self._seen = self.revisions.count

    @property
    def nbytes(self) -> int:
        return sum(gen.nbytes for gen in self.generators)

    def destroy(self) -> None:
        """Give every generator's rows back (``World.close``)."""
        for gen in self.generators:
            gen.destroy()
        self._stages = None
