"""Brazilian splitting test, elastic: the tensile stress along the loaded diameter.

For a disk loaded by two opposite line loads P (per length L), the horizontal stress on
the loaded diameter is uniform, σ_xx = 2P/(πDL), away from the loads (Timoshenko &
Goodier). Our load comes through bearing strips 10 mm wide (b/D = 0.0625) by two-body
contact; spreading the load over the strip lowers the centre stress by O((b/D)²) ~ 0.4 %.
The sampled stress is the DG0 cell mean next to x = 0, over the central quarter of the
diameter (y from 0.75 R to R): measured 0.9866 to 0.9931 of the closed form with this 4 mm
mesh. Tolerance 2 % (issue 5's criterion for the centre stress)."""

import numpy as np

from contactdamage.run import run_scene
from contactdamage.scene import load_scene


def test_elastic_centre_stress(shared_tmp):
    scene = load_scene("brazilian", [
        "materials.cylinder.elastic=true", "loading.steps=1", "output.fields=false",
        "output.plots=false", "output.profile=[1e-5, 0.0, 1e-5, 0.08]",
        "output.profile_points=161"])
    summary = run_scene(scene, shared_tmp / "b", quiet=True)
    assert summary["converged"]
    profile = np.genfromtxt(shared_tmp / "b" / "profile.csv", delimiter=",", names=True)
    load = 2 * summary["peak_force"]  # two quarters carry the load of the whole cylinder
    R, L = scene.geometry.radius, scene.model.thickness
    expected = 2 * load / (np.pi * 2 * R * L)
    middle = (profile["y"] > 0.75 * R) & (profile["y"] < 0.999 * R)
    measured = profile["sigma_xx"][middle]
    assert np.max(np.abs(measured / expected - 1)) < 0.02, (measured / expected).round(4)
