"""Thesis scene 2 (``eccentric_blocks``) in the quick mode of ``demos/friction_sweep.py``.

Mesh size 0.05 m, 5 steps: the overrides of ``contactdamage.studies.friction_sweep.QUICK``.
Pins the key numbers of the sweep (golden values of this code) and checks the thesis's
findings. The golden values are pinned to 1e-4 relative: the
staggered loop stops at a damage change of 1e-6 (``solver.damage_tolerance``) and SNES at
1e-10 relative, so another partition (``mpirun -n 2``) or platform moves them by ~1e-6,
while any change of the formulation moves them by far more. They are of the quick mesh
that Debian 12's gmsh (4.8) makes, kept in ``tests/meshes/``: another gmsh meshes the scene
a few cells differently (732 cells for 730 with gmsh 4.13), which moves the localised local
run at mu = 0.1 by 7e-4; on the kept mesh Debian 12 and 13 agree to 1e-7.
"""

from pathlib import Path

import numpy as np
import pytest

from contactdamage import api
from contactdamage.studies import friction_sweep as study

QUIET = ("output.plots=false", "output.fields=false")
# contactdamage mesh eccentric_blocks --set geometry.mesh_size=0.05 (gmsh 4.8)
MESH = Path(__file__).parent / "meshes" / "eccentric_blocks_quick.msh"
KEPT_MESH = ('geometry.generator="file"', f'geometry.path="{MESH}"')
MUS = (0.1, 0.25, 0.5)

# (model, mu) -> D_max, sigma_yy max (MPa), interface length in slip (m).
GOLDEN = {
    ("local", 0.1): (0.8805287, 27.765468, 0.3988415),
    ("local", 0.25): (0.2958093, 27.424732, 0.0988809),
    ("local", 0.5): (0.2966283, 27.547378, 0.0),
    ("gradient", 0.1): (0.1866183, 28.815286, 0.3990000),
    ("gradient", 0.25): (0.2172738, 28.686575, 0.0987397),
    ("gradient", 0.5): (0.2170004, 28.748175, 0.0),
}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    from mpi4py import MPI

    root = MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp("sweep")), root=0)
    out = {}
    for model in ("local", "gradient"):
        for mu in MUS:
            overrides = study.overrides(model, mu, study.QUICK)
            out[model, mu] = api.run(study.SCENE, f"{root}/{model}_{mu}", *overrides,
                                     *QUIET, *KEPT_MESH).summary
    return out


def test_every_friction_coefficient_converges(sweep):
    """The thesis did not converge at mu = 0.1 (tables VI.1, VI.2); we must."""
    for summary in sweep.values():
        assert summary["converged"], summary["reason"]


def test_sliding_zone_shrinks_with_friction_and_sits_at_the_edges(sweep):
    for model in ("local", "gradient"):
        slip = [study.interface_slip(sweep[model, mu]) for mu in MUS]
        assert slip[0] > slip[1] > slip[2] >= 0.0, slip
        assert sweep[model, 0.5]["interface_stick_width"] == pytest.approx(0.5)


def test_friction_matters_more_to_the_local_model(sweep):
    """Thesis: D_max varies with mu in the local model more than in the nonlocal one."""
    spread = {m: np.ptp([sweep[m, mu]["D_max"] for mu in MUS]) for m in ("local", "gradient")}
    assert spread["local"] > 3 * spread["gradient"], spread


def test_golden_values(sweep):
    for key, expected in GOLDEN.items():
        summary = sweep[key]
        got = (summary["D_max"], summary["sigma_yy_max_abs"] / 1e6,
               study.interface_slip(summary))
        np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-9)
