"""Quick version of the mesh-objectivity study (demos/objectivity.py runs the full one).

The notched bar in tension on the two coarsest meshes, h = l_c/2 and l_c/4: the peak load
of the gradient model changes by less than 3 % (the study's criterion), and the local
model's by more, because its damage starts at the notch corner, a stress singularity that
each refinement sharpens. Measured: gradient 7452 N -> 7361 N (-1.2 %), local 3927 N ->
3617 N (-7.9 %).
"""

import pytest

from contactdamage import api
from contactdamage.studies import objectivity


def peak_force(shared_tmp, model: str, level: int) -> float:
    """The study's bar and load on the mesh h = l_c / 2^level, in 24 steps (not 48) with 2
    cuts at most, and the staggered loop for every model."""
    overrides = objectivity.overrides(model, level, steps=24) + [
        "solver.max_step_cuts=2", "output.fields=false", "output.plots=false"]
    return api.run(objectivity.SCENE, shared_tmp / f"{model}{level}",
                   *overrides).summary["peak_force"]


@pytest.mark.parametrize("model", ["gradient", "local"])
def test_peak_load_objectivity(shared_tmp, model):
    coarse, fine = peak_force(shared_tmp, model, 1), peak_force(shared_tmp, model, 2)
    change = abs(fine / coarse - 1)
    if model == "local":
        assert change > 0.03
    else:
        assert change < 0.03
