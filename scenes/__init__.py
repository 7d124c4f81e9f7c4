"""The course's three scenes, drawn with Taichi GGUI (or the ti.GUI fallback without Vulkan):

* ``python -m scenes.fountain``: particle fountain at the mouse pointer (drag, gravity toggle)
* ``python -m scenes.charges``: two kinds of opposite charges and the pointer as a fixed charge
* ``python -m scenes.springs``: a spring network dragged with the mouse, integrators switched live

Shared code, imports going one way: ``scenes.input`` (key names, live and scripted input),
``scenes.clip`` (the ``--gif`` clip), ``scenes.display`` (display probe, the X11 keys GGUI drops) and
``scenes.render`` (view, painter and splat kernels, GGUI and ti.GUI renderers, HUD panels) at the
bottom, then
``scenes.app`` (scene base, frame loop, stats), then ``scenes.cli`` (command line, ``run``); the scene
modules use them, and ``scenes.catalog`` (the list of scenes) stands above the scenes for
``scenes.demo``, ``scenes.soak`` and ``scenes.measure``.
"""
