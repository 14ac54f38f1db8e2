"""Model no more than a scene needs: each built-in scene (and variants that switch a piece of
physics off or on) instantiates exactly the physics it declares. Building only, no runs;
serially and under ``mpirun -n 2``."""

import numpy as np
import pytest

from mpi4py import MPI

import basix

from contactdamage.geometry import build_mesh
from contactdamage.nonlocal_ import GradientSmoother, IntegralAverager
from contactdamage.post.inventory import inventory
from contactdamage.problem import DamageProblem
from contactdamage.scene import load_scene
from contactdamage.studies import economy

CASES = economy.cases()  # the study's: every built-in scene and its variants, coarse meshes


@pytest.fixture(scope="module")
def built():
    """Inventory and facts of every case, built once (the problems are destroyed)."""
    out = {}
    for label, spec, overrides in CASES:
        scene = load_scene(spec, overrides)
        problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))
        out[label] = (scene, problem, inventory(problem))
    yield out
    for _, problem, _ in out.values():
        problem.destroy()


@pytest.mark.parametrize("label", [c[0] for c in CASES])
def test_only_the_declared_physics_is_built(built, label):
    scene, problem, inv = built[label]
    kind = scene.model.regularisation
    # Nonlocal field only for a nonlocal model, of the declared kind.
    if kind == "local":
        assert problem.regularisation is None
        assert not hasattr(problem, "nonlocal_strain") and not hasattr(problem, "_eps_eq_q")
        assert inv["nonlocal_dofs"] == 0 and not inv["nonlocal_fields"]
    else:
        expected = GradientSmoother if kind == "gradient" else IntegralAverager
        assert isinstance(problem.regularisation, expected)
        assert inv["nonlocal_fields"] and inv["nonlocal_dofs"] > 0
    # Contact: rigid obstacles and second bodies only where declared, each as declared.
    rigid = [c for c in scene.contacts if not c.master]
    two_body = [c for c in scene.contacts if c.master]
    assert (problem.contact is None) == (not rigid)
    assert (problem.pairing is None) == (not two_body)
    assert inv["rigid_pairs"] == len(rigid) and inv["two_body_pairs"] == len(two_body)
    # Friction terms only where some mu > 0; none, and no friction forms, at mu = 0.
    frictional = [c for c in scene.contacts if c.friction > 0]  # rigid and two-body
    assert inv["friction_terms"] == bool(frictional)
    assert inv["friction_fields"] == bool(frictional)  # no u_n or stretch fields at mu = 0
    assert inv["friction_pairs"] == len(frictional)
    if problem.contact is not None and not [c for c in rigid if c.friction > 0]:
        assert inv["forms_by_part"]["friction"] == 0
    if problem.pairing is not None and not [c for c in two_body if c.friction > 0]:
        assert inv["forms_by_part"]["interface_friction"] == 0
    # Newton's damage tangent only for solver.scheme = "newton".
    assert inv["damage_tangent"] == (scene.solver.scheme == "newton")
    # Sizes, counted from the mesh and basix, not from the spaces the inventory reads: a
    # dof per node and direction (P1: the vertices; P2: also the edges), and the points of
    # the basix rule of the problem's quadrature degree in every cell.
    msh = problem.mesh
    nodes = msh.topology.index_map(0).size_global
    if scene.model.degree == 2:
        msh.topology.create_entities(1)
        nodes += msh.topology.index_map(1).size_global
    assert inv["displacement_dofs"] == 2 * nodes
    # The cells: those of the bodies' tags (the gmsh physical groups) that a rank owns,
    # summed over the ranks; every cell belongs to one body.
    owned = msh.topology.index_map(2).size_local
    tagged = problem.mesh_data.cell_tags.indices
    cells = msh.comm.allreduce(int(np.count_nonzero(tagged < owned)), op=MPI.SUM)
    cell_type = getattr(basix.CellType, msh.topology.cell_name())
    points, _ = basix.make_quadrature(cell_type, problem.qdeg)
    assert inv["cells"] == cells
    assert inv["quadrature_points"] == cells * len(points)


def test_form_counts(built):
    """Three forms (internal forces, residual, Jacobian) for a bare displacement-loaded scene;
    the gradient model adds its two; friction adds its sensor forms only when mu > 0."""
    forms = {label: inv["forms"] for label, (_, _, inv) in built.items()}
    assert forms["block_compression"] == 3
    # Newton with solver.path = "auto" adds the step dissipation and its gradient
    # (dissipation control).
    assert forms["block_compression/newton"] == 3 + 2
    assert forms["notched_bar/local"] == 3
    assert forms["notched_bar/integral"] == 3  # a sparse matrix, no form
    assert forms["notched_bar"] == 5
    assert forms["block_compression_friction/mu=0"] < forms["block_compression_friction"]
    # + the contact force forms, + the dissipation forms (its scheme is newton)
    assert forms["block_compression_friction/mu=0"] == 3 + 2 + 2


def test_integral_model_reports_its_weights(built):
    _, problem, inv = built["notched_bar/integral"]
    assert inv["nonlocal_dofs"] == inv["quadrature_points"]
    assert inv["nonlocal_nonzeros"] > inv["quadrature_points"]
