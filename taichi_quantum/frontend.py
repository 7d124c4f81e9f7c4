"""Taichi's front end, made cheaper to repeat: two pure lookups memoised (the pinned Taichi only).

Why this exists. Taichi builds every kernel's IR from its Python AST in every process, even when
the compiled kernel then comes from the disk cache: the cache key is a hash of that IR. A tick
kernel inlines each generator's ``ti.func`` once per stage, and for every inlined copy Taichi 1.7
repeats two lookups whose answers never change in a process:

* the *source position* of each AST node (``ASTTransformerContext.get_pos_info``: the file, line
  and the node's source lines underlined, wrapped with ``textwrap``), which Taichi attaches to the
  IR for its error messages. It was about half of the AST walk: a new process's first
  ``run(10)`` of the every-generator rk4 world (warm disk cache) spent 1.14 s in the tick kernel's
  walk, 0.94 s of 2.2 s under cProfile in this one function;
* the ``ti.func``'s *source lines* (``inspect.getsourcelines``, which tokenizes the file again).

What it does. :func:`install` memoises both. The position's key is everything Taichi's function
reads (the file, the function's name and line offset, the indent, the node's type, lines and
columns, and the source lines it underlines), so the memo returns the string Taichi would build,
and the IR, its cache key and the compiled code are Taichi's own (``tests/test_frontend.py``
compares every string with Taichi's). The source lines are keyed by the function object and handed
out as a fresh list each time (Taichi edits its copy).

Measured on the 2-core AMD VM, warm disk cache, each a new process: the every-generator world's
first ``run(10)``, 1.01 s -> 0.63 s; the springs scene's first switch to implicit_euler,
0.58 s -> 0.38 s (docs/benchmarks.md has the bench's ``compile`` rows).

It replaces a method of a Taichi class and a name in ``taichi.lang.kernel_impl``, so, like
:mod:`launch`, it is tied to the pinned Taichi: under any version not in ``launch.SUPPORTED`` it
installs nothing.
"""
from __future__ import annotations

import functools

import taichi as ti
from taichi.lang import kernel_impl
from taichi.lang.ast import ast_transformer_utils

from . import launch

_CONTEXT = ast_transformer_utils.ASTTransformerContext
#: Taichi's own functions, kept to build each memo entry (and for the tests to compare with).
TAICHI_POS_INFO = _CONTEXT.get_pos_info
TAICHI_SOURCE_LINES = kernel_impl.getsourcelines
TAICHI_SOURCE_FILE = kernel_impl.getsourcefile
#: Multi-line nodes whose position Taichi underlines only up to their body's first line.
_HEADED = ("For", "While", "FunctionDef", "If")

_positions: dict = {}
_source_file = functools.cache(TAICHI_SOURCE_FILE)
_cached_source_lines = functools.cache(TAICHI_SOURCE_LINES)


def position_key(ctx, node) -> tuple:
    """Everything :data:`TAICHI_POS_INFO` reads from ``ctx`` and ``node``."""
    kind = type(node).__name__
    body = node.body[0].lineno if kind in _HEADED and node.lineno != node.end_lineno else None
    return (ctx.file, ctx.func.func.__name__, ctx.lineno_offset, ctx.indent, kind, node.lineno,
            node.end_lineno, node.col_offset, node.end_col_offset, body,
            tuple(ctx.src[node.lineno - 1:node.end_lineno]))


def _pos_info(ctx, node) -> str:
    key = position_key(ctx, node)
    info = _positions.get(key)
    if info is None:
        info = _positions[key] = TAICHI_POS_INFO(ctx, node)
    return info


def _source_lines(func) -> tuple:
    lines, start = _cached_source_lines(func)
    return list(lines), start  # a fresh list: Taichi edits its copy


def install() -> bool:
    """Memoise the two lookups (idempotent); returns whether they are installed (the pinned
    Taichi only, see ``launch.SUPPORTED``)."""
    if tuple(ti.__version__) not in launch.SUPPORTED:
        return False
    _CONTEXT.get_pos_info = _pos_info
    kernel_impl.getsourcelines = _source_lines
    kernel_impl.getsourcefile = _source_file
    return True
