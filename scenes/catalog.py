"""Every scene, once. The demo, the soak, ``scenes.measure`` and the scene benchmarks run this list,
so a new scene is one module (``python -m scenes.NAME``) plus one entry here.

It stands above the scene modules (it imports them); ``scenes/__init__.py`` cannot hold it, since
``python -m scenes.NAME`` imports the package before it runs the module.
"""
from .charges import Charges
from .fountain import Fountain
from .springs import Springs

#: Scene name (its module, ``python -m scenes.NAME``) -> scene class, in the order the tools run them.
SCENES = {scene.name: scene for scene in (Fountain, Charges, Springs)}
