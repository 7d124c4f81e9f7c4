"""Force generators, one family per module: drag, springs (particle-particle and fixed-point) and
magnetism (pairwise and to a fixed charge). ``GENERATORS`` maps each class name to its class (the
snapshot finds a generator's class there)."""
from .base import Binding, ForceGenerator, Parameter
from .drag import Drag
from .magnetism import FixedMagnetism, Magnetism
from .springs import FixedSpring, Spring

GENERATORS = {cls.__name__: cls for cls in (Drag, Spring, FixedSpring, Magnetism, FixedMagnetism)}

__all__ = ["Binding", "ForceGenerator", "Parameter", "Drag", "Spring", "FixedSpring", "Magnetism",
           "FixedMagnetism", "GENERATORS"]
