"""Brazilian splitting test with damage, quick mode (mesh size 8 mm, 0.5 mm at the strip).

The thesis's finding (scene 5): the local model damages under the load, the nonlocal one
splits the specimen along the loaded diameter. Golden values of this code pinned to 1e-4
relative (the staggered loop's damage tolerance is 1e-6 and SNES's 1e-10: a partition
moves them by ~1e-6; a change of formulation by far more). The runs and the measures are
``contactdamage.studies.brazilian``'s in its quick mode; the full-mesh run is
``demos/brazilian.py`` (docs/thesis_scenes.md).
"""

import numpy as np
import pytest

from contactdamage.studies import brazilian

# The quick mode, 100 staggered iterations a try (the scene's 200 are not needed) and no
# plots.
EXTRA = ["solver.max_staggered_iterations=100", "output.plots=false"]
R = 0.08
GRADIENT_PEAK_QUARTER = 101951.18  # N, the quarter model's peak reaction (golden; 101937.07
# before the weights took their limit alpha_c = 1 without extension, mazars.weights)


def _run(model: str, folder, *extra: str):
    """The run's scene, summary, where D_t > 0.9 lies (``brazilian.crack``) and the share of
    the loaded diameter that is split (``brazilian.diameter_share``)."""
    scene, summary, cylinder = brazilian.run(model, folder, brazilian.QUICK, *EXTRA, *extra)
    return scene, summary, brazilian.crack(cylinder), brazilian.diameter_share(cylinder, R)


def test_gradient_model_splits_along_the_loaded_diameter(shared_tmp):
    scene, summary, crack, share = _run("gradient", shared_tmp / "gradient")
    # D_t > 0.9 from under the load to the centre, all along the loaded diameter.
    assert crack["from_y"] < 0.05 * R and crack["to_y"] > 0.95 * R
    assert share == 1.0, share
    # Followed to the end of its travel, far past the peak (measured: 37 % of it; the
    # force levels off near 28 % further on, docs/stability.md).
    assert summary["converged"], summary["reason"]
    rows = np.genfromtxt(shared_tmp / "gradient" / "history.csv", delimiter=",", names=True)
    assert abs(rows["force"][-1]) < 0.45 * summary["peak_force"]
    assert summary["peak_force"] == pytest.approx(GRADIENT_PEAK_QUARTER, rel=1e-4)
    strength = brazilian.splitting_stress(brazilian.cylinder_load(summary), scene)
    assert 0.6 < strength / 3.1e6 < 1.0  # below f_t = E kappa0: a splitting failure


def test_local_model_damages_under_the_load(shared_tmp):
    # It stops at the first snap-back: 60 staggered iterations per try are enough to see it.
    _, summary, crack, share = _run("local", shared_tmp / "local",
                                    "solver.max_staggered_iterations=60")
    assert not summary["converged"]
    assert crack["to_y"] < 0.1 * R  # D_t > 0.9 only next to the strip
    assert share < 0.1, share  # the cells of the loaded diameter next to the strip only
    assert summary["peak_force"] < 0.6 * GRADIENT_PEAK_QUARTER  # it stops long before
