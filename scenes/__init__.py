"""The course's three scenes, drawn with Taichi GGUI (or the ti.GUI fallback without Vulkan):

* ``python -m scenes.fountain``: particle fountain at the mouse pointer (drag, gravity toggle)
* ``python -m scenes.charges``: two kinds of opposite charges and the pointer as a fixed charge
* ``python -m scenes.springs``: a spring network dragged with the mouse, integrators switched live

Shared code (frame loop, HUD, input, off-screen export, fallback renderer, CLI) is in ``scenes.app``.
"""
SCENES = ("fountain", "charges", "springs")
