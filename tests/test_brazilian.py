"""Brazilian splitting test, elastic: the tensile stress along the loaded diameter.

For a disk loaded by two opposite line loads P (per length L), the horizontal stress on
the loaded diameter is uniform, σ_xx = 2P/(πDL), away from the loads (Timoshenko &
Goodier). Our load comes through bearing strips 10 mm wide (b/D = 0.0625) by two-body
contact; spreading the load over the strip lowers the centre stress by O((b/D)²) ~ 0.4 %.
The sampled stress is the DG0 cell mean next to x = 0, over the central quarter of the
diameter (y from 0.75 R to R): measured 0.9866 to 0.9931 of the closed form with this 4 mm
mesh. Tolerance 2 % (issue 5's criterion for the centre stress). The run and the measure
are ``contactdamage.studies.brazilian``'s elastic check."""

import numpy as np

from contactdamage import api
from contactdamage.studies import brazilian


def test_elastic_centre_stress(shared_tmp):
    scene = brazilian.elastic_scene("output.fields=false")
    results = api.run(scene, shared_tmp / "b")
    assert results.converged
    ratio = brazilian.centre_stress_ratio(scene, results)
    assert np.max(np.abs(ratio - 1)) < 0.02, ratio.round(4)
