"""Studies of the engine: error against run time (``accuracy``) and numerical stability
(``stability``, ``extreme``), put together by ``python -m taichi_quantum.report``.

Every study takes a :class:`StudyConfig` (``QUICK`` for CI, ``FULL`` for the committed report) and a
:class:`~taichi_quantum.progress.Progress`, and returns plain rows (lists of dicts) that the
report writes as CSV, plots and tables. Integrators are taken from ``tq.INTEGRATORS`` at run time,
their theoretical order and force evaluations per step from ``integrators.REGISTRY``.
"""
from .config import FULL, QUICK, StudyConfig

__all__ = ["StudyConfig", "FULL", "QUICK"]
