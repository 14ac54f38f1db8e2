"""Brazilian splitting test with damage, quick mode (mesh size 8 mm, 0.5 mm at the strip).

The thesis's finding (scene 5): the local model damages under the load, the nonlocal one
splits the specimen along the loaded diameter. Golden values of this code pinned to 1e-4
relative (the staggered loop's damage tolerance is 1e-6 and SNES's 1e-10: a partition
moves them by ~1e-6; a change of formulation by far more). The full-mesh run is
``demos/brazilian.py`` (docs/thesis_scenes.md).
"""

import numpy as np
import pytest

from contactdamage.post.alignment import read_cell_field
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

QUICK = ["geometry.mesh_size=0.008", "geometry.fine_size=5e-4", "loading.steps=15",
         "solver.max_step_cuts=3", "solver.max_staggered_iterations=100", "output.plots=false"]
R = 0.08
GRADIENT_PEAK_QUARTER = 101951.18  # N, the quarter model's peak reaction (golden; 101937.07
# before the weights took their limit alpha_c = 1 without extension, mazars.weights)


def _run(model: str, folder, *extra: str):
    """The run's summary, the centroids of the cells with D_t > 0.9, and the share of the
    loaded diameter (the cells within 5 mm of x = 0, 0.05 R < y < 0.95 R) with D_t > 0.9."""
    scene = load_scene("brazilian", QUICK + [f'model.regularisation="{model}"', *extra])
    summary = run_scene(scene, folder, quiet=True)
    field = read_cell_field(folder, "D_t")
    x, y = field.centroids.T
    cylinder = y > 0  # the strip is below y = 0
    cracked = cylinder & (field.values > 0.9)
    diameter = cylinder & (x < 0.005) & (y > 0.05 * R) & (y < 0.95 * R)
    share = np.mean(field.values[diameter] > 0.9)
    return summary, field.centroids[cracked], share


def test_gradient_model_splits_along_the_loaded_diameter(shared_tmp):
    summary, cracked, share = _run("gradient", shared_tmp / "gradient")
    # D_t > 0.9 from under the load to the centre, all along the loaded diameter.
    assert cracked[:, 1].min() < 0.05 * R and cracked[:, 1].max() > 0.95 * R
    assert share == 1.0, share
    # Followed to the end of its travel, far past the peak (measured: 37 % of it; the
    # force levels off near 28 % further on, docs/stability.md).
    assert summary["converged"], summary["reason"]
    rows = np.genfromtxt(shared_tmp / "gradient" / "history.csv", delimiter=",", names=True)
    assert abs(rows["force"][-1]) < 0.45 * summary["peak_force"]
    assert summary["peak_force"] == pytest.approx(GRADIENT_PEAK_QUARTER, rel=1e-4)
    P = 2 * summary["peak_force"]  # the full cylinder
    strength = 2 * P / (np.pi * 2 * R * 0.32)
    assert 0.6 < strength / 3.1e6 < 1.0  # below f_t = E kappa0: a splitting failure


def test_local_model_damages_under_the_load(shared_tmp):
    # It stops at the first snap-back: 60 staggered iterations per try are enough to see it.
    summary, cracked, share = _run("local", shared_tmp / "local",
                                   "solver.max_staggered_iterations=60")
    assert not summary["converged"]
    assert cracked[:, 1].max() < 0.1 * R  # D_t > 0.9 only next to the strip
    assert share < 0.1, share  # the cells of the loaded diameter next to the strip only
    assert summary["peak_force"] < 0.6 * GRADIENT_PEAK_QUARTER  # it stops long before
