"""The memoised front-end lookups (``taichi_quantum/frontend.py``) return exactly what Taichi's own
functions return, so a kernel's IR, its disk-cache key and its compiled code are unchanged."""
import numpy as np
import pytest
import taichi as ti

import taichi_quantum as tq
from taichi_quantum import frontend, launch
from taichi_quantum.builders import every_generator_world

pytestmark = pytest.mark.skipif(tuple(ti.__version__) not in launch.SUPPORTED,
                                reason="the memo is installed for the pinned Taichi only")


def test_installed_by_init():
    tq.init(arch="cpu", precision="f64")
    assert frontend.install()
    context = ti.lang.ast.ast_transformer_utils.ASTTransformerContext
    assert context.get_pos_info is frontend._pos_info
    assert ti.lang.kernel_impl.getsourcelines is frontend._source_lines


def test_every_position_is_taichis_string(monkeypatch):
    """Trace a structure no other test compiles (the every-generator world in 3-D with midpoint,
    whose stages inline each generator twice): each memoised position, hit or miss, equals the
    string Taichi builds for that node there and then."""
    context = ti.lang.ast.ast_transformer_utils.ASTTransformerContext
    checked = []

    def both(ctx, node):
        memo = frontend._pos_info(ctx, node)
        assert memo == frontend.TAICHI_POS_INFO(ctx, node)
        checked.append(frontend.position_key(ctx, node))
        return memo

    tq.init(arch="cpu", precision="f64")  # no structure compiled yet in this runtime
    monkeypatch.setattr(context, "get_pos_info", both)
    frontend._positions.clear()
    with every_generator_world(9, dim=3, integrator="midpoint", seed=5) as world:
        world.run(2, 1 / 240)
    assert len(checked) > 2 * len(set(checked)) > 1000  # most lookups were hits, all checked


def test_source_lines_are_taichis_and_a_fresh_list():
    func = every_generator_world
    lines, start = frontend._source_lines(func)
    assert (lines, start) == frontend.TAICHI_SOURCE_LINES(func)
    lines.append("edited by Taichi")
    again, _ = frontend._source_lines(func)
    assert again == frontend.TAICHI_SOURCE_LINES(func)[0]
    assert frontend._source_file(func) == frontend.TAICHI_SOURCE_FILE(func)


def test_the_memo_changes_no_bit(monkeypatch):
    """A world traced with Taichi's own lookups and one traced with the memo end with the same bits
    (each after its own tq.init, so that both trace the kernels)."""
    def final_state():
        with every_generator_world(7, integrator="rk4", seed=2) as world:
            world.run(20, 1 / 240)
            return world.positions(), world.velocities()

    context = ti.lang.ast.ast_transformer_utils.ASTTransformerContext
    tq.init(arch="cpu", precision="f64")
    memo = final_state()
    with monkeypatch.context() as m:
        m.setattr(frontend, "install", lambda: False)
        m.setattr(context, "get_pos_info", frontend.TAICHI_POS_INFO)
        m.setattr(ti.lang.kernel_impl, "getsourcelines", frontend.TAICHI_SOURCE_LINES)
        m.setattr(ti.lang.kernel_impl, "getsourcefile", frontend.TAICHI_SOURCE_FILE)
        tq.init(arch="cpu", precision="f64")
        plain = final_state()
    tq.init(arch="cpu", precision="f64")
    for a, b in zip(memo, plain):
        assert np.array_equal(a, b)
