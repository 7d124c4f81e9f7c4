"""An animated GIF of an off-screen run (``--gif PATH``): :class:`Clip` collects the PNG frames the
run writes, each with the simulated time it shows, and :meth:`Clip.save` writes them with Pillow.

The clip plays at real (simulated) speed. GIF delays are whole centiseconds, so the delays are
rounded on the running clock, not frame by frame: frame j lasts ``cs(t_j) - cs(t_(j-1))``
centiseconds, with ``cs(t) = round(100 t)`` and ``t_(-1) = 0`` (the start). The delays then add up to
the simulated time on the last frame, within 5 ms, however many frames there are. Browsers show a
delay under 2 cs as 10 cs, so a frame that would last less than ``MIN_DELAY_CS`` is left out (its
time goes to the next one kept). One palette of ``COLOURS`` colours, taken from a few frames spread
over the clip, serves every frame (no dither: flat colours compress well and do not flicker).

The bottom floor of the scene code with ``scenes.input``: it imports nothing of the project.
"""
from __future__ import annotations

import os

from PIL import Image

COLOURS = 32  # palette size: the scenes (background, particles by age or speed, HUD text) look the same in 32
MIN_DELAY_CS = 2  # the shortest delay every GIF viewer honours (centiseconds)
PALETTE_SAMPLES = 6  # frames spread over the clip that the palette is taken from


def centiseconds(seconds: float) -> int:
    return int(round(seconds * 100))


class Clip:
    """Frames (PNG paths) and the simulated time each shows; ``offer`` one per written frame."""

    def __init__(self, path: str, colours: int = COLOURS):
        self.path, self.colours = path, colours
        self.frames: list[str] = []
        self.times: list[float] = []  # the simulated time each kept frame shows (s)
        self._kept_cs = 0  # cs(t) of the last kept frame (0: the start)

    def offer(self, png_path: str, sim_time: float) -> bool:
        """Keep the frame at ``png_path`` (showing simulated time ``sim_time``, s) unless it would last
        less than ``MIN_DELAY_CS`` after the last frame kept; returns whether it was kept."""
        if centiseconds(sim_time) - self._kept_cs < MIN_DELAY_CS:
            return False
        self.frames.append(png_path)
        self.times.append(sim_time)
        self._kept_cs = centiseconds(sim_time)
        return True

    def delays_ms(self) -> list[int]:
        """Each kept frame's delay (ms, whole centiseconds), rounded on the running clock."""
        marks = [0] + [centiseconds(t) for t in self.times]
        return [10 * (b - a) for a, b in zip(marks, marks[1:])]

    def palette(self, images: list) -> Image.Image:
        """One adaptive palette from up to ``PALETTE_SAMPLES`` frames side by side."""
        picks = images[:: max(1, len(images) // PALETTE_SAMPLES)][:PALETTE_SAMPLES]
        w, h = picks[0].size
        strip = Image.new("RGB", (w * len(picks), h))
        for i, im in enumerate(picks):
            strip.paste(im, (i * w, 0))
        return strip.quantize(colors=self.colours, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)

    def save(self) -> dict | None:
        """Write the GIF (looping); returns its figures (path, frames, seconds, bytes), None if empty."""
        if not self.frames:
            return None
        images = [Image.open(p).convert("RGB") for p in self.frames]
        palette = self.palette(images)
        quantized = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
        folder = os.path.dirname(os.path.abspath(self.path))
        os.makedirs(folder, exist_ok=True)
        quantized[0].save(self.path, save_all=True, append_images=quantized[1:], duration=self.delays_ms(),
                          loop=0, optimize=False, disposal=1)
        return {"path": self.path, "frames": len(self.frames), "seconds": sum(self.delays_ms()) / 1000,
                "simulated_s": self.times[-1], "bytes": os.path.getsize(self.path)}
