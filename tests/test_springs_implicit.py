"""The springs scene with implicit_euler: the HUD and the stats show the solver's work (issue 22)."""
import numpy as np

from scenes import app
from scenes.springs import STIFFNESS, Springs


def test_hud_and_stats_show_the_solve_at_the_stiffness_cap():
    scene = Springs(app.Options(particles=150, integrator="implicit_euler", delta=1 / 240, size=(400, 300)))
    try:
        for stiffness in (STIFFNESS.low, STIFFNESS.high):
            scene.set_stiffness(network=stiffness)
            scene.world.run(8)
            solver = scene.world.solver
            assert solver.converged and solver.iterations > 0
            line = next(text for text in scene.hud() if "CG:" in text)
            assert f"{solver.iterations} iterations" in line and "NOT CONVERGED" not in line
            stats = scene.stats()
            assert stats["cg_iterations"] == solver.iterations
            assert np.isclose(stats["cg_residual"], solver.residual, rtol=1e-2)
        scene.world.integrator = "rk4"
        assert not any("CG:" in text for text in scene.hud())
    finally:
        scene.close()
