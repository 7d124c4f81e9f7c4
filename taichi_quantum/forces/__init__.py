"""Force generators, one family per module: drag, springs (particle-particle and fixed-point) and
magnetism (pairwise and to a fixed charge).

``GENERATORS`` (``tq.GENERATORS``) is the registry: each class name to its class, in the order of
the every-generator world. The snapshot finds a generator's class there, and the tests, the
every-generator world and the fingerprint enumerate it (with each class's ``example`` and
``parameters``): adding a generator is one module and one entry here (docs/architecture.md). A
generator written outside the package (docs/generators.md) uses the same kit: ``ForceGenerator``,
``Parameter`` with its checks (``per_item``, ``real``, ``same_shape``), ``Array`` and ``incidence``."""
from ..arena import Array
from .base import Binding, ForceGenerator, Parameter, Revisions, incidence, per_item, real, same_shape
from .drag import Drag
from .magnetism import FixedMagnetism, Magnetism
from .springs import FixedSpring, Spring

GENERATORS = {cls.__name__: cls for cls in (Drag, Spring, FixedSpring, Magnetism, FixedMagnetism)}

__all__ = ["Array", "Binding", "ForceGenerator", "Parameter", "Revisions", "incidence", "per_item", "real", "same_shape", "Drag",
           "Spring", "FixedSpring", "Magnetism", "FixedMagnetism", "GENERATORS"]
