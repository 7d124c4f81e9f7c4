"""The window's layout: the :class:`View` (world rectangle <-> window coordinates, fitted beside the
HUD) and the panels' geometry in a GGUI window: ImGui's default metrics, :class:`PanelUI` (the rows a
panel draws: labels that fit its width, rarely used rows folded in small windows, each widget's
hitbox), :class:`LogRange` (one range for a parameter's keys and its log-scale slider), :class:`PanelModel` (where the HUD panel is: at home, moved by a drag, collapsed by its
arrow or a double click, as ImGui does it; GGUI cannot say, so it is tracked here) and
:func:`free_area` (the part of the window beside a panel, where a scene's view goes).

GGUI places and sizes a panel once, when it is first drawn (ImGui's ``Cond_Once``), from fractions
of the window's size *at its creation*: a panel made after a resize must be given fractions of that
first size (:meth:`PanelModel.fractions`), or it comes out scaled by the resize.

The bottom floor of ``scenes/`` with ``scenes.input``: it imports nothing of the project.
"""
import math
import os
import re
import textwrap

import numpy as np

# ImGui's default style with its default font (ProggyClean, 13 px), in pixels.
CHAR_PX = 7  # every glyph advances 7 px
TITLE_PX = 19  # the title bar: the font and twice the frame padding (3)
PAD_PX = 8  # the window padding
TEXT_ROW_PX = 17  # a text line: the font and the item spacing (4)
WIDGET_ROW_PX = 23  # a framed widget: the font, twice the frame padding and the item spacing
CHROME_PX = 34  # title bar, padding above and below the rows
FRAME_PX = 19  # the height of a widget's frame (slider, button, checkbox square)
SLIDER_SHARE = 0.65  # a slider is 65 % of the panel's width, its label to the right of it
ARROW_PX = 22  # the collapse arrow at the left end of the title bar
GRIP_PX = 18  # the resize grip in the bottom-right corner
EDGE_PX = 4  # ImGui resizes a window from its edges within this many pixels
DOUBLE_CLICK_S, DOUBLE_CLICK_PX = 0.30, 6.0  # ImGui's double click
# The HUD panel: a column at the left whose width follows the window, within these bounds.
MARGIN_PX = 6
PANEL_MAX_PX = 350  # about 47 characters of text
PANEL_MIN_PX = 190
PANEL_SHARE = 0.42  # of the window's width, between the bounds above
ALERT_MAX_PX = 420  # the alert / notice panel at the top right
LONG_LABELS_FROM = 330  # narrower panels take every widget's short label
#: Windows narrower or lower than this fold the HUD's rarely used rows (a checkbox unfolds them).
FOLD_BELOW = (640, 480)


def panel_width(window_width: float) -> int:
    """The HUD panel's width (px) in a window ``window_width`` px wide."""
    return int(min(PANEL_MAX_PX, max(PANEL_MIN_PX, PANEL_SHARE * window_width), window_width - 2 * MARGIN_PX))


def wrap(lines, width_px: float, char_px: float = CHAR_PX, padding_px: float = 2 * PAD_PX) -> list:
    """Text lines wrapped to fit a panel ``width_px`` wide (continuations indented)."""
    columns = max(8, int((width_px - padding_px) // char_px))
    return [piece for line in lines for piece in (textwrap.wrap(line, columns, subsequent_indent="  ") or [""])]


def text_px(line: str) -> int:
    return CHAR_PX * len(line)


def panel_height(text_rows: int, widget_rows: int) -> int:
    return text_rows * TEXT_ROW_PX + widget_rows * WIDGET_ROW_PX + CHROME_PX


def label_room(kind: str, width: float) -> float:
    """Pixels left for a widget's label in a panel ``width`` px wide (ImGui clips at the padding)."""
    if kind == "slider":
        return width - 2 * PAD_PX - 4 - math.floor(SLIDER_SHARE * width)
    if kind == "checkbox":
        return width - 2 * PAD_PX - FRAME_PX - 4
    return width - 3 * PAD_PX  # a button: its label and twice the frame padding (4)


class PanelUI:
    """The widgets of one panel, drawn into ``gui`` (a GGUI sub-window; None measures only).

    Each call takes a label and, optionally, a ``short`` one used when the long one does not fit
    the panel's ``width``; ``rare=True`` rows are left out while ``folded`` (their value is kept).
    ``rows`` lists the (kind, label) drawn, in order, for the panel's height and hitboxes.
    """

    def __init__(self, gui, width: float, folded: bool = False):
        self.gui, self.width, self.folded = gui, width, folded
        self.short = width < LONG_LABELS_FROM  # one form for the whole panel, not a mix
        self.rows = []
        self.left_out = 0  # rare rows folded away

    def _label(self, kind: str, label: str, short: str | None) -> str:
        if short is not None and (self.short or text_px(label) > label_room(kind, self.width)):
            return short
        return label

    def _row(self, kind, label, short, rare):
        if rare and self.folded:
            self.left_out += 1
            return None
        shown = self._label(kind, label, short)
        self.rows.append((kind, shown.split("###")[0]))
        # ImGui's id is the label: "shown###label" keeps one id whichever label shows
        return f"{shown}###{label}" if shown != label else label

    def checkbox(self, label: str, value: bool, short: str | None = None, rare: bool = False) -> bool:
        name = self._row("checkbox", label, short, rare)
        return value if name is None or self.gui is None else self.gui.checkbox(name, value)

    def button(self, label: str, short: str | None = None, rare: bool = False) -> bool:
        name = self._row("button", label, short, rare)
        return False if name is None or self.gui is None else self.gui.button(name)

    def slider_float(self, label: str, value: float, low: float, high: float, short: str | None = None,
                     rare: bool = False) -> float:
        name = self._row("slider", label, short, rare)
        return value if name is None or self.gui is None else self.gui.slider_float(name, value, low, high)

    def slider_int(self, label: str, value: int, low: int, high: int, short: str | None = None,
                   rare: bool = False) -> int:
        name = self._row("slider", label, short, rare)
        return value if name is None or self.gui is None else self.gui.slider_int(name, value, low, high)

    def widest_label(self) -> int:
        """The longest label's overflow past its room (px; <= 0: every label shows whole)."""
        return max((text_px(label) - label_room(kind, self.width) for kind, label in self.rows), default=0)


class LogRange:
    """A positive parameter that keys step by a factor and a slider sets on a log scale, over one
    range: ``low`` .. ``high`` (unit ``unit``). The slider's value is log10 of the parameter."""

    def __init__(self, low: float, high: float, factor: float, unit: str):
        self.low, self.high, self.factor, self.unit = float(low), float(high), float(factor), unit

    def clamp(self, value: float) -> float:
        return min(self.high, max(self.low, float(value)))

    def step(self, value: float, direction: int) -> float:
        """One key press: x factor up, / factor down, stopping at the range's ends."""
        return self.clamp(value * self.factor if direction > 0 else value / self.factor)

    def slider(self, ui, label: str, value: float, short: str | None = None, rare: bool = False) -> float:
        """A log10 slider over the range; returns the (clamped) new value, ``value`` if untouched."""
        exponent = math.log10(self.clamp(value))
        chosen = ui.slider_float(label, exponent, math.log10(self.low), math.log10(self.high), short=short, rare=rare)
        if abs(chosen - exponent) <= 1e-6:  # untouched (ImGui hands back the f32 of the value)
            return value
        return self.clamp(10.0 ** chosen)

    def text(self) -> str:
        return f"{self.low:,.4g}-{self.high:,.6g} {self.unit}, log scale (keys x{self.factor:g})"


def hitboxes(text_rows: int, widget_rows, width: float) -> list:
    """The widgets' clickable rectangles (x, y, w, h px from the panel's top-left): a slider's frame,
    a checkbox's square and label, a button."""
    boxes, y = [], TITLE_PX + PAD_PX + text_rows * TEXT_ROW_PX
    for kind, label in widget_rows:
        if kind == "slider":
            w = math.floor(SLIDER_SHARE * width)
        elif kind == "checkbox":
            w = FRAME_PX + 4 + text_px(label)
        else:
            w = text_px(label) + PAD_PX
        boxes.append((PAD_PX, y, w, FRAME_PX))
        y += WIDGET_ROW_PX
    return boxes


def _inside(px, py, rect, grow: float = 0.0) -> bool:
    x, y, w, h = rect
    return x - grow <= px <= x + w + grow and y - grow <= py <= y + h + grow


class PanelModel:
    """Where the HUD panel is, in pixels from the window's top-left, as ImGui has it.

    ImGui moves a window dragged by its title bar or an empty spot, resizes it from its edges and
    grip, and collapses it with the arrow or a double click on the title bar; GGUI reports none of
    it, so :meth:`pointer` follows the left button the way ImGui does. A panel is made anew (a new
    ImGui id, ``seat``) where this model says, when its content needs another size, after a resize
    of it (back to its content's size) and after a move (exactly where it was let go, kept inside
    the window); never while the button is down or while collapsed (a new panel opens expanded).
    """

    def __init__(self):
        self.x = self.y = float(MARGIN_PX)
        self.w = self.h = 0.0
        self.collapsed = False
        self.home = True  # at its place at the top left (a drag moves it away)
        self.seat = 0
        self.dragging = False  # the left button moves the panel right now
        self._press = None  # (kind, pointer x, y, panel x, y) of the press being followed
        self._last_title_press = (-math.inf, 0.0, 0.0)
        self._want = None  # (w, h) the content needs, applied when the button is up

    @property
    def rect(self) -> tuple:
        """The panel's rectangle on screen (collapsed: the title bar only)."""
        return self.x, self.y, self.w, TITLE_PX if self.collapsed else self.h

    def fractions(self, created_size) -> tuple:
        """(x, y, w, h) as GGUI's sub_window takes them: fractions of the window's first size."""
        cw, ch = created_size
        return self.x / cw, self.y / ch, self.w / cw, self.h / ch

    def reseat(self) -> None:
        self.seat += 1
        self.collapsed = False

    def keep_inside(self, size) -> bool:
        """Keep the panel inside a window of ``size``; True if it moved."""
        w, h = size
        x = MARGIN_PX if self.home else min(max(self.x, 0.0), max(0.0, w - self.w))
        y = MARGIN_PX if self.home else min(max(self.y, 0.0), max(0.0, h - self.rect[3]))
        moved = (x, y) != (self.x, self.y)
        self.x, self.y = x, y
        return moved

    def size_to(self, w: float, h: float, size) -> None:
        """The content needs a panel of w x h px (in a window of ``size``)."""
        h = min(h, size[1] - self.y - MARGIN_PX) if self.home else h
        self._want = (float(w), float(max(h, TITLE_PX + PAD_PX)))
        self._settle(size)

    def _settle(self, size) -> None:
        if self._press is not None or self._want is None or self.collapsed:
            return
        if self._want != (self.w, self.h):
            self.w, self.h = self._want
            self.keep_inside(size)
            self.reseat()

    def resized(self, size) -> None:
        """The window changed size: the panel stays inside it (made anew if it had to move)."""
        if self.keep_inside(size) and not self.collapsed:
            self.reseat()

    def pointer(self, px: float, py: float, pressed: bool, held: bool, now: float, widget_boxes, size) -> None:
        """Follow the left button (pointer in px from the window's top-left): ``pressed`` this frame,
        ``held`` now; ``widget_boxes`` are the widgets' hitboxes (panel coordinates)."""
        if pressed and self._press is None:
            kind = self._classify(px, py, widget_boxes)
            if kind is not None:
                self._press = (kind, px, py, self.x, self.y)
                if kind in ("title", "arrow"):
                    t, lx, ly = self._last_title_press
                    if kind == "title" and now - t <= DOUBLE_CLICK_S and math.hypot(px - lx, py - ly) <= DOUBLE_CLICK_PX:
                        self.collapsed = not self.collapsed  # ImGui: a double click on the title bar
                        self._press = ("widget", px, py, self.x, self.y)
                        self._last_title_press = (-math.inf, 0.0, 0.0)
                    else:
                        self._last_title_press = (now, px, py)
        if self._press is None:
            return
        kind, x0, y0, panel_x, panel_y = self._press
        self.dragging = kind in ("title", "move") and held
        if kind in ("title", "move"):
            self.x, self.y = panel_x + px - x0, panel_y + py - y0
            if (self.x, self.y) != (panel_x, panel_y):
                self.home = False
        if held:
            return
        self._press = None
        if kind == "arrow" and _inside(px, py, (self.x, self.y, ARROW_PX, TITLE_PX)):
            self.collapsed = not self.collapsed  # ImGui's collapse button acts on release
        elif kind in ("title", "move") and (self.x, self.y) != (panel_x, panel_y):
            if self.collapsed:
                self.x = min(max(self.x, MARGIN_PX * 3 - self.w), size[0] - MARGIN_PX * 3)  # ImGui keeps some showing
                self.y = min(max(self.y, 0.0), size[1] - TITLE_PX)
            else:
                self.keep_inside(size)
                self.reseat()  # exactly where it was let go, all of it inside the window
        elif kind == "resize" and not self.collapsed:
            self.reseat()  # back to the size its content needs
        self._settle(size)

    def _classify(self, px, py, widget_boxes) -> str | None:
        x, y, w, h = self.rect
        if not _inside(px, py, self.rect, grow=EDGE_PX):
            return None
        if not self.collapsed and not _inside(px, py, (x + EDGE_PX, y + EDGE_PX, w - 2 * EDGE_PX, h - 2 * EDGE_PX)):
            return "resize"  # ImGui resizes a window from its four edges
        if py <= y + TITLE_PX:
            return "arrow" if px <= x + ARROW_PX else "title"
        if px >= x + w - GRIP_PX and py >= y + h - GRIP_PX:
            return "resize"
        if any(_inside(px - x, py - y, box) for box in widget_boxes):
            return "widget"
        return "move"  # text and empty space: ImGui drags the window


class View:
    """The world rectangle shown in the window: centre (m) and height (m); the width follows the
    window's aspect ratio so circles stay round."""

    def __init__(self, center, height: float, size):
        self.height = float(height)
        self.width = self.height * size[0] / size[1]
        self.origin = np.array([center[0] - self.width / 2, center[1] - self.height / 2])

    @classmethod
    def fit(cls, center, extent, size, free=None) -> "View":
        """The view that shows the world rectangle at ``center`` (m) of ``extent`` (width, height, m)
        as large as it fits in the ``free`` part of the window (x, y, w, h px from the bottom-left;
        default all of it), centred there; the rest of the window shows more of the world around
        it at the same scale (the part under the HUD panel, say)."""
        w, h = size
        fx, fy, fw, fh = free if free is not None else (0.0, 0.0, w, h)
        scale = min(fw / extent[0], fh / extent[1])  # px per m
        return cls((center[0] + (w / 2 - fx - fw / 2) / scale, center[1] + (h / 2 - fy - fh / 2) / scale),
                   h / scale, size)

    def to_world(self, pointer) -> np.ndarray:
        return self.origin + np.array([pointer[0] * self.width, pointer[1] * self.height])

    def to_screen(self, xy) -> np.ndarray:
        return (np.asarray(xy, dtype=float) - self.origin) / np.array([self.width, self.height])

    def contains(self, xy, margin: float = 0.0) -> np.ndarray:
        """Whether each point (..., 2) lies in the view grown by ``margin`` view sizes (bounds in
        world units, in the points' own precision: no copy of 100,000 points per frame)."""
        xy = np.asarray(xy)
        size = np.array([self.width, self.height])
        low, high = (self.origin - margin * size).astype(xy.dtype), (self.origin + (1 + margin) * size).astype(xy.dtype)
        return ((xy[..., 0] >= low[0]) & (xy[..., 0] <= high[0]) & (xy[..., 1] >= low[1]) & (xy[..., 1] <= high[1]))

    def figures(self) -> dict:
        """The view for the stats: origin and size (m)."""
        return {"view_x0": round(float(self.origin[0]), 6), "view_y0": round(float(self.origin[1]), 6),
                "view_w": round(self.width, 6), "view_h": round(self.height, 6)}


#: ImGui keeps each panel's place and collapsed state in this file (in the working folder) and gives
#: it back, by the panel's name, at the next start; these are the names of this module's panels.
IMGUI_INI = "imgui.ini"
_OUR_PANELS = re.compile(r"\[Window\]\[(.*##(hud|splash)\d+|(alert|notice)##.*)\]")


def forget_panels(path: str = IMGUI_INI) -> None:
    """Take this module's panels out of ImGui's settings file before a window opens: a HUD panel
    collapsed or moved in the last run would open so again, where :class:`~scenes.panel.PanelModel`
    starts from its home place, expanded. Other windows' settings stay."""
    try:
        with open(path) as fh:
            text = fh.read()
    except OSError:
        return
    sections = re.split(r"(?m)^(?=\[)", text)
    kept = [sec for sec in sections if not _OUR_PANELS.fullmatch(sec.split("\n", 1)[0].strip())]
    if len(kept) != len(sections):
        with open(path + ".tmp", "w") as fh:
            fh.write("".join(kept))
        os.replace(path + ".tmp", path)


def free_area(size, rect, aspect: float) -> tuple:
    """The part of a window of ``size`` beside the panel ``rect`` (px from the top-left; None: no
    panel) where a scene of ``aspect`` (width / height) shows largest: (x, y, w, h) in px from the
    window's bottom-left. Right of, below, left of or above the panel, whichever is best."""
    w, h = size
    if rect is None:
        return 0.0, 0.0, float(w), float(h)
    x, y, pw, ph = rect
    m = MARGIN_PX
    candidates = [(x + pw + m, 0.0, w - x - pw - m, h),  # right of it
                  (0.0, 0.0, w, h - y - ph - m),  # below it
                  (0.0, 0.0, x - m, h),  # left of it
                  (0.0, h - y + m, w, y - m)]  # above it
    best, scale = (0.0, 0.0, float(w), float(h)), 0.0
    for cx, cy, cw, ch in candidates:
        if cw >= 40 and ch >= 40 and min(cw / aspect, ch) > scale:
            best, scale = (float(cx), float(cy), float(cw), float(ch)), min(cw / aspect, ch)
    return best
