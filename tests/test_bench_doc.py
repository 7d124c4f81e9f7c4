"""The bench's target rows are computed from measured rows (no timing here: the rows are made up)."""
from taichi_quantum.bench.doc import FAST_MATH_BOUND, fast_math_targets
from taichi_quantum.bench.harness import Result


def row(workload, impl, value, integrator="semi_implicit_euler"):
    return Result(workload, impl, integrator, "n", "ns/pair", value, value, value, 3)


def test_exact_math_is_held_to_issue_21s_bound_against_fast_math_of_the_same_run():
    results = [row("charges", "engine", 1.19), row("charges", "engine-fast-math", 1.0),
               row("springs", "engine", 1.16), row("springs", "engine-fast-math", 1.0),
               row("fountain", "engine", 2.0)]  # no fast-math row: no target
    rows = {target.split(":")[1].strip(): (measured, met) for target, measured, met in fast_math_targets(results)}
    assert set(rows) == {"charges, semi_implicit_euler", "springs, semi_implicit_euler"}
    assert rows["charges, semi_implicit_euler"] == ("1.19 / 1.00 ns/pair = 1.19x", True)  # bound 1.2
    assert rows["springs, semi_implicit_euler"][1] is False  # 1.16 > 1.15
    assert FAST_MATH_BOUND["charges"] == 1.2 and FAST_MATH_BOUND["springs"] == 1.15
