"""Thesis scenes 3 (mesh alignment) and 4 (mesh refinement) in their demos' quick modes.

``demos/mesh_alignment.py --quick`` and ``demos/refinement.py --quick``: the runs, overrides
and measures of ``contactdamage.studies.mesh_alignment`` and ``.refinement`` with their
``QUICK`` options. Pins the key numbers of both studies (golden values of this code) and
checks their findings. The golden values are pinned to 1e-4 relative: the staggered loop
stops at a damage change of 1e-6 (``solver.damage_tolerance``) and SNES at 1e-10 relative,
so another partition (``mpirun -n 2``) moves them by round-off (measured: 1e-14 on the
alignment runs), while any change of the formulation, the mesh or the measures moves them
by far more.
"""

from pathlib import Path

import numpy as np
import pytest

from mpi4py import MPI

from contactdamage.studies import mesh_alignment, refinement

RTOL = 1e-4

# demos/mesh_alignment.py --quick: mesh size 0.05 m, 5 steps, its 20 MPa.
ALIGNMENT = {**mesh_alignment.DEFAULT, **mesh_alignment.QUICK}
# model -> D_max on the left and right meshes, L2 of D_left - D_right on the common grid.
ALIGNMENT_GOLDEN = {"local": (0.3887339, 0.5094225, 0.0261942),
                    "gradient": (0.2537117, 0.2571901, 0.01403722)}


def _shared_folder(tmp_path_factory, name: str) -> str:
    return MPI.COMM_WORLD.bcast(str(tmp_path_factory.mktemp(name)), root=0)


@pytest.fixture(scope="module")
def alignment(tmp_path_factory):
    """model -> (summaries by diagonal, left/right field difference), run on first use and
    kept, so that each test pays only for the runs it is the first to need."""
    root, comm, cache = _shared_folder(tmp_path_factory, "alignment"), MPI.COMM_WORLD, {}

    def pair(model: str):
        if model not in cache:
            summaries, fields = {}, {}
            for diagonal in ("left", "right"):
                _, summaries[diagonal], fields[diagonal] = mesh_alignment.run(
                    model, diagonal, Path(root) / f"{model}_{diagonal}", ALIGNMENT, comm)
            cache[model] = summaries, mesh_alignment.left_right(fields["left"], fields["right"])
        return cache[model]

    return pair


@pytest.mark.parametrize("model", ["local", "gradient"])
def test_alignment_golden_values(alignment, model):
    summaries, difference = alignment(model)
    assert all(s["converged"] for s in summaries.values())
    got = (summaries["left"]["D_max"], summaries["right"]["D_max"], difference.l2)
    np.testing.assert_allclose(got, ALIGNMENT_GOLDEN[model], rtol=RTOL)


def test_the_gradient_model_is_less_steered_by_the_mesh(alignment):
    """Thesis (VI.3, VI.4): the nonlocal model weakens the mesh's hold on the damage. The
    left/right difference of the gradient model is about half the local model's, also
    relative to its own (lower) damage: 0.49 against 0.78 of the mean field's L2 norm."""
    (local, dl), (gradient, dg) = alignment("local"), alignment("gradient")
    assert dg.l2 < 0.6 * dl.l2
    assert dg.l2 / dg.mean_l2 < 0.7 * (dl.l2 / dl.mean_l2)
    # The local model's D_max depends on the diagonal far more than the gradient model's.
    spread = {name: abs(s["left"]["D_max"] - s["right"]["D_max"])
              for name, s in (("local", local), ("gradient", gradient))}
    assert spread["local"] > 10 * spread["gradient"], spread


# demos/refinement.py --quick: triangles of h = 0.1 m on eccentric_blocks (5 interface
# facets, then 10 with h elsewhere), quadrilaterals of 0.2 m then 0.1 m on
# block_compression_friction shortened by 1 mm; 5 steps. The meshes that stand for the
# thesis's coarse and refined ones.
REFINEMENT = {**refinement.DEFAULT, **refinement.QUICK}
REFINEMENT_CASES = [c for c in refinement.cases(REFINEMENT) if c.level is not None]
# (model, cell) -> (elements, D_max) on the coarse and the refined mesh.
REFINEMENT_GOLDEN = {
    ("local", "triangle"): ((196, 0.1622342), (280, 0.1949996)),
    ("gradient", "triangle"): ((196, 0.1254215), (280, 0.1461656)),
    ("local", "quadrilateral"): ((25, 0.2096813), (100, 0.2105828)),
    ("gradient", "quadrilateral"): ((25, 0.2052206), (100, 0.2069983)),
}


@pytest.mark.parametrize("model, cell", list(REFINEMENT_GOLDEN))
def test_refinement_golden_values(tmp_path_factory, model, cell):
    """The pair of meshes of one cell type: both converge, the elements and D_max are the
    golden ones, and refining does not lower D_max (the thesis's D_max rose by 10-15 %)."""
    root = _shared_folder(tmp_path_factory, "refinement")
    got = []
    for case in REFINEMENT_CASES:
        if case.cell != cell:
            continue
        summary = refinement.run(case, model, REFINEMENT["steps"],
                                 Path(root) / refinement.folder_name(case, model))
        assert summary["converged"], summary["reason"]
        got.append((summary["num_cells"], summary["D_max"]))
    (coarse, fine) = REFINEMENT_GOLDEN[model, cell]
    assert [n for n, _ in got] == [coarse[0], fine[0]]
    np.testing.assert_allclose([d for _, d in got], [coarse[1], fine[1]], rtol=RTOL)
    assert got[1][1] >= got[0][1]
