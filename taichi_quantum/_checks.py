"""Argument checks shared by the public API.

Every check runs on the Python side before any kernel is launched and raises ``TypeError`` (wrong
kind of value) or ``ValueError`` (right kind, outside the allowed range) naming the parameter, so a
rejected call never changes a world.
"""
from __future__ import annotations

import math

import numpy as np


def real_array(value, name: str, shape: tuple) -> np.ndarray:
    """A finite float64 array of exactly ``shape`` (``-1`` entries match any length). Text, bytes
    and bools are refused, though NumPy would convert them (``"1"`` to 1.0)."""
    try:
        kind = np.asarray(value).dtype.kind
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be an array of real numbers ({err})") from None
    if kind in "USb":
        raise TypeError(f"{name} must be an array of real numbers, got {'bools' if kind == 'b' else 'text'}")
    if arr.ndim != len(shape) or any(want not in (-1, got) for want, got in zip(shape, arr.shape)):
        want = "(" + ", ".join("N" if s == -1 else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def vector(value, name: str, dim: int) -> np.ndarray:
    """A finite vector of length ``dim``."""
    return real_array(value, name, (dim,))


def scalar(value, name: str, low: float | None = None, high: float | None = None,
           low_open: bool = False, high_open: bool = False) -> float:
    """A finite real number in ``[low, high]`` (an end excluded where ``low_open``/``high_open``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    below = low is not None and (value < low or (low_open and value == low))
    beyond = high is not None and (value > high or (high_open and value == high))
    if below or beyond:
        interval = (f"{'(' if low_open else '['}{'-inf' if low is None else low}, "
                    f"{'inf' if high is None else high}{')' if high_open else ']'}")
        raise ValueError(f"{name} must be in {interval}, got {value}")
    return value


def per_item(value, name: str, n: int, low: float = 0.0) -> np.ndarray:
    """A scalar broadcast to ``n`` items, or one value per item; every value finite and >= ``low``."""
    if np.isscalar(value) or (isinstance(value, np.ndarray) and value.ndim == 0):
        scalar(value.item() if isinstance(value, np.ndarray) else value, name, low)
        return np.full(n, float(value))
    arr = real_array(value, name, (n,))
    if np.any(arr < low):
        raise ValueError(f"{name} must be >= {low} everywhere, got min {arr.min()}")
    return arr


def ids(value, name: str = "ids", unique: bool = True) -> np.ndarray:
    """A 1-D int64 array of particle ids (range checked against a world in :func:`ids_in_world`)."""
    arr = np.asarray(value)
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"{name} must be integers, got dtype {arr.dtype}")
    if arr.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {arr.shape}")
    arr = arr.astype(np.int64)
    if unique and len(np.unique(arr)) != len(arr):
        raise ValueError(f"{name} must not repeat a particle")
    return arr


def ids_in_world(arr: np.ndarray, name: str, count: int) -> None:
    """Every id must name an existing particle, ``0 <= id < count``."""
    if arr.size and (arr.min() < 0 or arr.max() >= count):
        bad = arr[(arr < 0) | (arr >= count)][0]
        raise ValueError(f"{name} contains unknown particle id {bad}: valid ids are 0..{count - 1}")


def count(value, name: str, low: int = 0) -> int:
    """A whole number (Python or NumPy int, bool excluded) ``>= low``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(value).__name__}")
    if value < low:
        raise ValueError(f"{name} must be >= {low}, got {value}")
    return int(value)


def boolean(value, name: str) -> bool:
    """A Python or NumPy bool."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {type(value).__name__}")
    return bool(value)


def choice(value, name: str, options) -> str:
    """One of the strings ``options``."""
    if not isinstance(value, str):
        raise TypeError(f"{name} must be a str, one of {', '.join(options)}, got {type(value).__name__}")
    if value not in options:
        raise ValueError(f"unknown {name} {value!r}: choose one of {', '.join(options)}")
    return value


def step(value, name: str) -> float:
    """A time step (s): a finite real number > 0."""
    return scalar(value, name, 0.0, low_open=True)


def above(value, name: str, low: float, allow_inf: bool = False) -> float:
    """A real number ``> low`` (``math.inf`` too when ``allow_inf``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    if math.isnan(value) or value <= low or (math.isinf(value) and not allow_inf):
        extra = " (math.inf disables it)" if allow_inf else ""
        raise ValueError(f"{name} must be > {low}{extra}, got {value}")
    return value
