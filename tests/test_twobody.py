"""Contact between two deformable bodies (contactdamage.pairing): patch tests, Jacobian, input.

Two stacked blocks of equal width, a uniform pressure on the top of the upper one, the
lower one on rollers: the exact solution is a uniform stress ``sigma_yy = -p`` in both, and
a penalty gap ``g = -p / k`` at every slave node. The meshes are structured quadrilaterals:
the penalty ``k = gamma E / h`` must be the same on every slave facet for the exact gap to
be uniform (on unstructured triangles it varies with ``h``, and so does the gap). The same
tests run serially and under ``mpirun -n 2``.
"""

import tomllib

import numpy as np
import pytest
from conftest import stderr_once

from mpi4py import MPI

from petsc4py import PETSc

import dolfinx.fem.petsc as fem_petsc
import ufl
from dolfinx import fem

from contactdamage import compat
from contactdamage.friction import SLIP, STICK
from contactdamage.geometry import build_mesh
from contactdamage.problem import DamageProblem
from contactdamage.scene import SceneError, apply_overrides, scene_from_dict
from contactdamage.solver import DisplacementSolver
from contactdamage.stepping import run_steps

PRESSURE = 1.0e6
TWO_BLOCKS = f"""
name = "two_blocks_patch"
[geometry]
generator = "two_blocks"
mesh_size = 0.1
upper_height = 0.5
cell = "quadrilateral"
interface = "matched"
[materials.lower]
elastic = true
E = 31.0e9
nu = 0.2
[materials.upper]
elastic = true
E = 31.0e9
nu = 0.2
[[supports]]
group = "bottom"
fix = ["y"]
[[supports]]
point = [0.0, 0.0]
fix = ["x"]
[[supports]]
point = [0.0, 1.5]
fix = ["x"]
[loading]
kind = "pressure"
group = "top"
value = {PRESSURE}
steps = 1
[[contact]]
slave = "upper_bottom"
master = "lower_top"
method = "penalty"
gamma = 10.0
"""


def scene(overrides=()):
    return scene_from_dict(apply_overrides(tomllib.loads(TWO_BLOCKS), list(overrides)))


def problem_of(overrides=()):
    s = scene(overrides)
    return DamageProblem(s, build_mesh(s.geometry, MPI.COMM_WORLD, gdim=2))


def solved(overrides=()):
    problem = problem_of(overrides)
    result = run_steps(problem, lambda record: None, log=lambda line: None)
    assert result.converged, result.reason
    return problem


def nitsche(problem):
    return problem.scene.contacts[0].method == "nitsche"


def patch_errors(problem):
    """Max relative error of sigma_yy = -p over all cells, and of the slave gaps: ``g = -p/k``
    (penalty) or ``g = 0`` (Nitsche, consistent), as ``max |g k / p - g_exact k / p|``: the
    gap error relative to the penalty's penetration ``p / k``."""
    W = compat.scalar_space(problem.mesh, "DG", 0)
    s = fem.Function(W)
    params = problem.scene.materials["lower"]
    s.interpolate(fem.Expression(problem.effective_stress(problem.u, params)[1, 1],
                                 W.element.interpolation_points()))
    owned = W.dofmap.index_map.size_local
    comm = problem.comm
    stress = comm.allreduce(float(np.max(np.abs(s.x.array[:owned] + PRESSURE))) / PRESSURE,
                            op=MPI.MAX)
    tp = problem.pairing
    tp.transfer(compat.petsc_vec(problem.u))
    imap = problem.V.dofmap.index_map
    start = imap.local_range[0]
    slave, _, _ = tp.projections[0]
    local = slave[(slave >= start) & (slave < imap.local_range[1])] - start
    gap = (tp.offset.x.array + problem.u.x.array - tp.u_m.x.array).reshape(-1, 2)[local, 1]
    # k = gamma E / h, h the diameter of the (uniform) slave cells.
    ds = tp.pairs[0].ds
    h = (comm.allreduce(fem.assemble_scalar(fem.form(ufl.CellDiameter(problem.mesh) * ds)),
                        op=MPI.SUM)
         / comm.allreduce(fem.assemble_scalar(fem.form(1.0 * ds)), op=MPI.SUM))
    k = problem.scene.contacts[0].gamma * params.E / h
    exact = 0.0 if nitsche(problem) else -1.0
    gap_error = comm.allreduce(float(np.max(np.abs(gap * k / PRESSURE - exact), initial=0.0)),
                               op=MPI.MAX)
    return stress, gap_error


def displacement_error(problem):
    """Max error of u against the closed form (plane stress), relative to max |u|.

    Lower block: ``u = (nu p x / E, -p y / E)``; the upper block moves down by the same
    plus the penetration ``p / k`` (``u_y`` of the slave is ``u_y`` of the master + g; no
    penetration with Nitsche).
    """
    params = problem.scene.materials["lower"]
    E, nu_ = params.E, params.nu
    k = problem.scene.contacts[0].gamma * E / np.hypot(0.1, 1.0 / upper_facets(problem))
    X = problem.V.tabulate_dof_coordinates()[:, :2]
    exact = np.column_stack([nu_ * PRESSURE * X[:, 0] / E, -PRESSURE * X[:, 1] / E])
    upper = np.zeros(len(X), dtype=bool)
    cell_dofs = compat.dofmap_array(problem.V)
    upper[cell_dofs[problem.bodies[1].cells].ravel()] = True
    if not nitsche(problem):
        exact[upper, 1] -= PRESSURE / k
    u = problem.u.x.array.reshape(-1, 2)
    owned = problem.V.dofmap.index_map.size_local
    comm = problem.comm
    err = comm.allreduce(float(np.max(np.abs(u - exact)[:owned], initial=0.0)), op=MPI.MAX)
    scale = comm.allreduce(float(np.max(np.abs(exact), initial=0.0)), op=MPI.MAX)
    return err / scale


def upper_facets(problem):
    g = problem.scene.geometry
    n = g.lower_divisions or round(1.0 / g.mesh_size)
    return n if g.interface == "matched" else (g.upper_divisions or int(np.ceil(1.3 * n)))


@pytest.mark.parametrize("overrides", [
    [],  # matched interface, mortar (= node-to-node)
    ['contact.0.projection="nodal"'],  # matched interface, node-to-node
    ['geometry.interface="nonmatching"'],  # 10 vs 13 facets, mortar
    ['geometry.interface="nonmatching"', 'contact.0.projection="lumped_mortar"'],
    ['geometry.interface="nonmatching"', "geometry.lower_divisions=7",
     "geometry.upper_divisions=11"],
])
def test_patch_test_passes(overrides):
    problem = solved(overrides)
    stress, gap = patch_errors(problem)
    assert stress < 1e-8, stress
    assert gap < 1e-8, gap
    assert problem.bodies[1].name == "upper"
    assert displacement_error(problem) < 1e-8  # the same closed form serially and on 2 ranks
    assert problem.pairing.force() == pytest.approx(PRESSURE, rel=1e-10)


def _random_state(problem, solver, seed: int, shift=None):
    """A state x of random displacements of 2e-6 (gaps of both signs along the interface),
    plus ``shift`` if given, and a random direction dx; the residual evaluated at x (as SNES
    does: F at x sets u and u_m before J). Both vanish on the Dirichlet dofs, where the
    residual is x - g."""
    x = solver.x.duplicate()
    rnd = PETSc.Random().create(problem.comm)
    rnd.setSeed(seed)
    x.setRandom(rnd)
    x.shift(-0.5)
    x.scale(2e-6)
    if shift is not None:
        x.axpy(1.0, compat.petsc_vec(shift))
    dx = x.duplicate()
    dx.setRandom(rnd)
    for vec in (x, dx):
        fem_petsc.set_bc(vec, problem.bcs)
    solver._residual(solver.snes, x, x.duplicate())
    return x, dx


def _assert_coupled_jacobian(solver, x, dx, eps: float = 1e-12) -> None:
    """The solver's coupled Jacobian at x against central differences of its residual."""
    solver._jacobian(solver.snes, x, solver.A, solver.A)
    Jdx = x.duplicate()
    solver.A.mult(dx, Jdx)
    fp, fm = x.duplicate(), x.duplicate()
    for sign, f in ((1.0, fp), (-1.0, fm)):
        y = x.copy()
        y.axpy(sign * eps, dx)
        solver._residual(solver.snes, y, f)
    fp.axpy(-1.0, fm)
    fp.scale(0.5 / eps)
    fp.axpy(-1.0, Jdx)
    assert fp.norm() < 1e-6 * Jdx.norm(), fp.norm() / Jdx.norm()


def test_nodal_interpolation_fails_the_patch_test_on_a_nonmatching_mesh():
    """The documented negative check: P^T of plain interpolation is no consistent load."""
    problem = solved(['geometry.interface="nonmatching"', 'contact.0.projection="nodal"'])
    stress, _ = patch_errors(problem)
    assert 0.01 < stress < 0.1, stress
    assert problem.pairing.force() == pytest.approx(PRESSURE, rel=1e-8)  # the sum is right


def test_interface_is_split():
    problem = problem_of(['geometry.interface="nonmatching"'])
    slave, master, P = problem.pairing.projections[0]
    assert (len(slave), len(master)) == (14, 11)
    assert not set(slave) & set(master)  # the bodies share no node
    np.testing.assert_allclose(P.sum(axis=1), 1.0, atol=1e-12)  # constants are reproduced


@pytest.mark.parametrize("theta", [1, 0, -1])
@pytest.mark.parametrize("interface", ["matched", "nonmatching"])
def test_nitsche_patch_test_passes(interface, theta):
    """Slave-sided Nitsche: the uniform stress, and no penetration (Nitsche is consistent: the
    exact solution, g = 0, solves the discrete equations; measured |g| < 1e-11 p / k, the
    solver's tolerance)."""
    problem = solved([f'geometry.interface="{interface}"', 'contact.0.method="nitsche"',
                      f"contact.0.theta={theta}"])
    stress, gap = patch_errors(problem)
    assert stress < 1e-8, stress
    assert gap < 1e-8, gap
    assert displacement_error(problem) < 1e-8
    assert problem.pairing.force() == pytest.approx(PRESSURE, rel=1e-10)


@pytest.mark.parametrize("overrides", [
    ['contact.0.projection="mortar"'],
    ['contact.0.projection="nodal"'],
    ['contact.0.method="nitsche"', "contact.0.theta=1"],
    ['contact.0.method="nitsche"', "contact.0.theta=0"],
    ['contact.0.method="nitsche"', "contact.0.theta=-1"],
])
def test_jacobian_matches_finite_differences(overrides):
    """J = J_bulk + (I - P)^T (dr/du + dr/du_m P) [+ dr_s/du + dr_s/du_m P, Nitsche's
    slave-only term] against central differences of R (non-matching interface)."""
    problem = problem_of(['geometry.interface="nonmatching"', *overrides])
    problem.set_load(1.0)
    solver = DisplacementSolver(problem)
    x, dx = _random_state(problem, solver, seed=7)
    _assert_coupled_jacobian(solver, x, dx)
    solver.destroy()
    problem.destroy()


@pytest.mark.parametrize("method", ["penalty", "nitsche"])
def test_the_kept_coupling_follows_the_active_set(method):
    """The coupling's matrices are kept from one Jacobian to the next (their patterns and
    products made once): at three states in a row, each with its own active set, the
    Jacobian still matches central differences, and its pattern stays the same."""
    problem = problem_of(['geometry.interface="nonmatching"', f'contact.0.method="{method}"'])
    problem.set_load(1.0)
    solver = DisplacementSolver(problem)
    patterns, active = [], []
    for seed in (3, 11, 29):
        x, dx = _random_state(problem, solver, seed=seed)
        _assert_coupled_jacobian(solver, x, dx)
        offsets, columns, _ = solver.A.getValuesCSR()
        patterns.append((offsets.copy(), columns.copy()))
        active.append(problem.pairing.nodal()["trial_pressure"] > 0)
    assert all(np.array_equal(p[0], patterns[0][0]) and np.array_equal(p[1], patterns[0][1])
               for p in patterns)
    changed = [not np.array_equal(a, active[0]) for a in active[1:]]
    assert problem.comm.allreduce(any(changed), op=MPI.LOR)  # the states differ in contact
    solver.destroy()
    problem.destroy()


@pytest.mark.parametrize("state", ["stick", "slip"])
@pytest.mark.parametrize("method, theta", [("penalty", 1), ("nitsche", 1), ("nitsche", 0),
                                           ("nitsche", -1)])
def test_friction_jacobian_matches_finite_differences(method, theta, state):
    """The coupled Jacobian with Coulomb friction between the bodies against central
    differences (non-matching interface, the state of the frictionless test).

    The committed state ``u_n`` (and ``P u_n``) is a smooth field of 2e-6, so the slip
    increment is ~2e-6 and the trial traction ``k |du_T|`` ~1e5 Pa against pressures of the
    same order: with ``mu = 1e3`` every node in contact sticks, with ``mu = 1e-3`` every one
    slips (checked). Step and tolerance are those of the frictionless test.
    """
    mu = 1e3 if state == "stick" else 1e-3
    problem = problem_of(['geometry.interface="nonmatching"', f'contact.0.method="{method}"',
                          f"contact.0.theta={theta}", f"contact.0.friction={mu}"])
    problem.set_load(1.0)
    solver = DisplacementSolver(problem)
    pair = problem.pairing
    pair.friction.u_committed.interpolate(
        lambda x: np.vstack([2e-6 * np.sin(3 * x[0] + x[1]), 1e-6 * np.cos(2 * x[0])]))
    pair.P.mult(compat.petsc_vec(pair.friction.u_committed), compat.petsc_vec(pair.u_m_committed))
    compat.scatter_forward(pair.u_m_committed)
    x, dx = _random_state(problem, solver, seed=5)
    status = pair.friction.nodal()["status"]
    counts = [pair.comm.allreduce(int(np.sum(status == s)), op=MPI.SUM) for s in (STICK, SLIP)]
    expected = 0 if state == "stick" else 1
    assert counts[expected] > 3 and counts[1 - expected] == 0, counts
    _assert_coupled_jacobian(solver, x, dx)
    solver.destroy()
    problem.destroy()


@pytest.mark.parametrize("overrides, message", [
    (['contact.0.master="nowhere"'], "contact[0].master: no such boundary group 'nowhere'"),
    (['contact.0.slave="nowhere"'], "contact[0].slave: no such boundary group 'nowhere'"),
])
def test_missing_group(overrides, message):
    with pytest.raises(SceneError) as err:
        problem_of(overrides)
    assert str(err.value).startswith(message)
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("overrides, message", [
    (['contact.0.obstacle="plane"'], "contact[0]: give exactly one of obstacle"),
    (['contact.0.projection="nearest"'], "contact[0].projection: must be one of"),
    (['contact.0.method="nitsche"', "contact.0.theta=2"], "contact[0].theta: must be 1, 0 or"),
    (["geometry.upper_width=0.5"], "geometry.cell: two_blocks makes quadrilaterals only"),
])
def test_bad_two_body_entries(overrides, message):
    with pytest.raises(SceneError) as err:
        scene(overrides)
    assert str(err.value).startswith(message)


@pytest.mark.parametrize("interface", ["matched", "nonmatching"])
def test_narrower_upper_block_on_triangles(interface):
    """An offset, narrower upper block: the lower top splits (lower_free); equilibrium holds."""
    problem = solved(["geometry.upper_width=0.5", "geometry.upper_offset=0.25",
                      'geometry.cell="triangle"', "supports.2.point=[0.25, 1.5]",
                      f'geometry.interface="{interface}"'])
    assert "lower_free" in problem.mesh_data.boundaries
    assert problem.pairing.force() == pytest.approx(0.5 * PRESSURE, rel=1e-8)


def test_builtin_scene_reports_the_interface_force(shared_tmp):
    """The built-in two_blocks scene writes the force through the interface: under a uniform
    pressure p on the top of width w (thickness t) it is p w t, to the solver's tolerance."""
    from contactdamage.run import run_scene
    from contactdamage.scene import load_scene

    scene = load_scene("two_blocks", ["output.fields=false", "output.plots=false"])
    summary = run_scene(scene, shared_tmp / "tb", quiet=True)
    g = scene.geometry
    expected = scene.loading.value * (g.upper_width or g.width) * scene.model.thickness
    rows = np.genfromtxt(shared_tmp / "tb" / "history.csv", delimiter=",", names=True)
    assert summary["interface_force"] == pytest.approx(expected, rel=1e-8)
    assert float(np.atleast_1d(rows["interface_force"])[-1]) == pytest.approx(expected, rel=1e-8)


# --- Hertz: a cylinder on an elastic block --------------------------------------------------------


def test_hertz_cylinder_on_elastic_block():
    """The built-in hertz_block scene: the quarter disk (R = 0.1 m) on a 10 R x 10 R block of
    the same concrete, meshed apart, the arc paired with its vertical projection on the
    block's top through the mortar P. Identical bodies: E* = E / (2 (1 - nu^2)); a/R = 0.049,
    element size a/39 at the contact on both sides. The fitted a and p0 are within 1 % of
    Hertz (measured +0.019 % and +0.011 %, serial and on 2 ranks alike): the penalty error is
    O(1/gamma) (gamma = 100: a penetration p0 h / (gamma E) ~ 2e-8 m; gamma = 10 to 1000 moves
    the fit by 0.02-0.05 %), a 20 R block changes it by 1e-6, the (a/R)^2 curvature terms
    are O(0.2 %), and the mesh error of the fit is far below h/a = 2.6 %. The nodal peak
    and the p^2 edge are looser (0.1-0.2 %)."""
    from contactdamage.post import hertz
    from contactdamage.scene import load_scene
    from contactdamage.studies import hertz as hertz_study

    s = load_scene("hertz_block", ["output.fields=false", "output.plots=false"])
    problem = DamageProblem(s, build_mesh(s.geometry, MPI.COMM_WORLD, gdim=2))
    result = run_steps(problem, lambda record: None, log=lambda line: None)
    assert result.converged, result.reason
    R, q = s.geometry.radius, s.loading.value
    body, block = s.materials["cylinder"], s.materials["block"]
    P = 2 * R * q
    a, p0 = hertz.closed_form(P, R, body.E, body.nu, block.E, block.nu)
    assert (a, p0) == hertz_study.closed_form(s)
    assert a / R < 0.05
    x, p = hertz_study.contact_pressures(problem)
    a_fit, p0_fit = hertz.fit(x, p)
    assert abs(a_fit / a - 1) < 0.01, a_fit / a - 1
    assert abs(p0_fit / p0 - 1) < 0.01, p0_fit / p0 - 1
    assert abs(hertz.edge(x, p) / a - 1) < 0.01
    assert abs(p.max() / p0 - 1) < 0.01
    assert problem.pairing.force() == pytest.approx(P / 2, rel=1e-10)  # the quarter's half


def test_curved_master_is_refused():
    """The master must be straight: with the arc as master the scene is refused."""
    from contactdamage.scene import load_scene

    s = load_scene("hertz_block", ['contact.0.slave="block_top"', 'contact.0.master="contact"',
                                   "geometry.fine_size=2e-3", "geometry.mesh_size=0.02"])
    with pytest.raises(SceneError) as err:
        DamageProblem(s, build_mesh(s.geometry, MPI.COMM_WORLD, gdim=2))
    assert str(err.value).startswith("contact[0]: the master group must be straight")


@pytest.mark.parametrize("projection", ["mortar", "lumped_mortar", "nodal"])
def test_the_touching_node_starts_active(projection):
    """The cylinder touches the block at x = 0 only, and nothing else holds it vertically.
    Its gap there must start exactly at 0 (active), or the first Jacobian lets the cylinder
    float (the lumped mortar at 9.8e4 dofs failed every cut of its first step: its
    tangential offset, which P does not reduce to 0 at the interface's end, entered the gap
    as 5e-22 m through a normal that was vertical to rounding)."""
    from contactdamage.scene import load_scene

    s = load_scene("hertz_block", ["geometry.fine_size=5e-4", "geometry.mesh_size=0.02",
                                   "geometry.coarse_size=0.2",
                                   f'contact.0.projection="{projection}"'])
    problem = DamageProblem(s, build_mesh(s.geometry, MPI.COMM_WORLD, gdim=2))
    nodes = problem.pairing.nodal()
    touching = np.flatnonzero(np.abs(nodes["x"][:, 0]) < 1e-12)
    comm = problem.comm
    assert comm.allreduce(len(touching), op=MPI.SUM) == 1
    assert np.all(nodes["gap"][touching] == 0.0)
    assert comm.allreduce(float(np.min(nodes["gap"], initial=np.inf)), op=MPI.MIN) == 0.0
    # Only the offset's normal part is kept: the gap is all it enters.
    normal = problem.pairing.normals[0]
    offset = problem.pairing.offset.x.array.reshape(-1, 2)
    tangential = offset @ np.array([normal[1], -normal[0]])
    assert np.all(np.abs(tangential) <= 1e-15 * np.abs(offset).max())
    problem.destroy()


@pytest.mark.parametrize("projection", ["mortar", "lumped_mortar", "nodal"])
def test_a_matched_interface_starts_closed(projection):
    """On the eccentric blocks' matched interface every slave node starts touching: its
    gap is exactly 0, so the first Jacobian holds the upper block. gmsh places the two
    sides' nodes 1e-12 m apart; the mortar once dropped the slivers of overlap that leaves,
    its rows fell short of 1 by 9e-10, 78 of the 101 slave nodes at mesh_size 0.005 started
    1e-10 m open, and the first step took 66 Newton iterations instead of 7. At 0.0125 (this
    test's mesh, cheap) the old mortar left 11 of the 41 open."""
    from contactdamage.scene import load_scene

    s = load_scene("eccentric_blocks", ["geometry.mesh_size=0.0125",
                                        f'contact.1.projection="{projection}"'])
    problem = DamageProblem(s, build_mesh(s.geometry, MPI.COMM_WORLD, gdim=2))
    gap = problem.pairing.nodal()["gap"]
    comm = problem.comm
    assert comm.allreduce(len(gap), op=MPI.SUM) == 41
    assert comm.allreduce(float(np.max(np.abs(gap), initial=0.0)), op=MPI.MAX) == 0.0
    problem.destroy()


def test_mortar_rows_reproduce_constants_on_nearly_coincident_nodes():
    """P of a straight interface whose two sides' nodes differ by 1e-12 m: each row sums
    to 1 and a linear field is reproduced, to rounding (1e-14; the dropped slivers of
    overlap once left 1e-9)."""
    from contactdamage.pairing import projection_matrix

    rng = np.random.default_rng(5)
    xm = np.linspace(0.0, 1.0, 41)
    xs = xm[8:33] + rng.uniform(-1e-12, 1e-12, 25)
    xs[0], xs[-1] = xm[8], xm[32]

    def side(x, first):
        nodes = np.column_stack((np.arange(len(x) - 1), np.arange(1, len(x)))) + first
        points = np.stack((np.column_stack((x[:-1], np.full(len(x) - 1, 0.5))),
                           np.column_stack((x[1:], np.full(len(x) - 1, 0.5)))), axis=1)
        return nodes, points

    for kind in ("mortar", "lumped_mortar"):
        _, _, P = projection_matrix(side(xs, 100), side(xm, 0), kind)
        assert np.abs(P.sum(axis=1) - 1.0).max() < 1e-14
        if kind == "mortar":
            assert np.abs(P @ xm - xs).max() < 1e-14


def test_curved_slave_jacobian_matches_finite_differences():
    """The coupled Jacobian with a curved slave (the arc on the block, coarse mesh) against
    central differences, the cylinder pushed 0.1 mm into the block (about 9 arc nodes in
    contact) plus a random perturbation."""
    from contactdamage.scene import load_scene

    s = load_scene("hertz_block", ["geometry.fine_size=5e-4", "geometry.mesh_size=0.02",
                                   "geometry.coarse_size=0.2"])
    problem = DamageProblem(s, build_mesh(s.geometry, MPI.COMM_WORLD, gdim=2))
    problem.set_load(1.0)
    solver = DisplacementSolver(problem)
    push = fem.Function(problem.V)
    push.interpolate(lambda x: np.vstack([0.0 * x[0], -1e-4 * (x[1] > 1e-12)]))
    x, dx = _random_state(problem, solver, seed=11, shift=push)
    pr = problem.pairing
    active = pr.comm.allreduce(
        int(np.sum(fem.petsc.assemble_vector(fem.form(ufl.conditional(
            ufl.gt(pr.pairs[0].pressure, 0), 1.0, 0.0) * ufl.TestFunction(problem.V)[1]
            * pr.pairs[0].ds)).array > 0)), op=MPI.SUM)
    assert active >= 3, active
    _assert_coupled_jacobian(solver, x, dx)
    solver.destroy()
    problem.destroy()


def test_nitsche_symmetry_term_stays_on_the_slave():
    """The master receives only the interface traction ``P^T int [P]_- nu . v``, which does
    not depend on theta; the theta sigma_n(v) term is the slave's own (it is no traction and
    is not sent through P^T). At one random non-equilibrium state the residual on the lower
    (master) body is the same for theta = 1 and -1 while the upper (slave) body's differs.
    (The patch test cannot see this: at its exact solution [P]_- = sigma_n(u) and the slave
    term vanishes.)"""
    residuals = []
    for theta in (1, -1):
        problem = problem_of(['geometry.interface="nonmatching"', 'contact.0.method="nitsche"',
                              f"contact.0.theta={theta}"])
        problem.set_load(1.0)
        solver = DisplacementSolver(problem)
        x = solver.x.duplicate()
        rnd = PETSc.Random().create(problem.comm)
        rnd.setSeed(3)
        x.setRandom(rnd)
        x.shift(-0.5)
        x.scale(2e-6)
        fem_petsc.set_bc(x, problem.bcs)
        f = x.duplicate()
        solver._residual(solver.snes, x, f)
        dofs = compat.dofmap_array(problem.V)
        owned = problem.V.dofmap.index_map.size_local
        sides = []
        for body in problem.bodies:  # lower (master), upper (slave)
            nodes = np.unique(dofs[body.cells].ravel())
            nodes = nodes[nodes < owned]
            sides.append(f.array.reshape(-1, 2)[nodes].copy())
        residuals.append(sides)
        solver.destroy()
        problem.destroy()
    comm = MPI.COMM_WORLD
    scale = comm.allreduce(float(np.max(np.abs(residuals[0][1]), initial=0.0)), op=MPI.MAX)
    master = comm.allreduce(float(np.max(np.abs(residuals[0][0] - residuals[1][0]),
                                         initial=0.0)), op=MPI.MAX)
    slave = comm.allreduce(float(np.max(np.abs(residuals[0][1] - residuals[1][1]),
                                        initial=0.0)), op=MPI.MAX)
    assert master < 1e-12 * scale, master / scale
    assert slave > 1e-3 * scale, slave / scale


@pytest.mark.serial
def test_overlapping_bodies_are_rejected(tmp_path, capsys):
    """Two blocks meshed 1 mm into each other: a one-line error naming the pair, exit 2.

    (serial: the mesh file is written by this process; the check itself is collective.)
    """
    import gmsh

    from contactdamage import cli

    path = tmp_path / "overlap.msh"
    gmsh.initialize(["-noenv"], readConfigFiles=False)
    gmsh.option.setNumber("General.Terminal", 0)
    occ = gmsh.model.occ
    lower, upper = occ.addRectangle(0, 0, 0, 1, 1), occ.addRectangle(0, 0.999, 0, 1, 0.5)
    occ.synchronize()
    for dim, tag, name in ((2, lower, "lower"), (2, upper, "upper")):
        gmsh.model.setPhysicalName(2, gmsh.model.addPhysicalGroup(dim, [tag]), name)
    for name, y, low in (("bottom", 0.0, True), ("lower_top", 1.0, True),
                         ("upper_bottom", 0.999, False), ("top", 1.499, False)):
        curves = [c for _, c in gmsh.model.getEntities(1)
                  if abs(occ.getCenterOfMass(1, c)[1] - y) < 1e-6
                  and (gmsh.model.getAdjacencies(1, c)[0][0] == lower) == low]
        gmsh.model.setPhysicalName(1, gmsh.model.addPhysicalGroup(1, curves), name)
    gmsh.option.setNumber("Mesh.MeshSizeMax", 0.25)
    gmsh.model.mesh.generate(2)
    gmsh.write(str(path))
    gmsh.finalize()
    text = TWO_BLOCKS.replace('generator = "two_blocks"', f'generator = "file"\npath = "{path}"')
    scene_file = tmp_path / "scene.toml"
    scene_file.write_text(text.replace("[0.0, 1.5]", "[0.0, 1.499]"))
    assert cli.main(["run", str(scene_file), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = stderr_once(capsys).strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: contact: the bodies of 'upper_bottom'/'lower_top' start "
                          "overlapping by 0.001"), err
    assert not (tmp_path / "out").exists()  # nothing is written for a rejected scene


PUSHED_BLOCK = """
name = "pushed_block"
[geometry]
generator = "two_blocks"
width = 0.2
height = 0.1
upper_width = 0.1
upper_height = 0.1
upper_offset = 0.05
mesh_size = 0.01
interface = "nonmatching"
[model]
hypothesis = "plane_strain"
[materials.lower]
elastic = true
preset = "compression"
[materials.upper]
elastic = true
preset = "compression"
[[supports]]
group = "bottom"
fix = ["x", "y"]
[loading]
kind = "pressure"
group = "top"
value = 2.0e6
steps = 20
ramp_to = 0.5
[[contact]]
slave = "upper_bottom"
master = "lower_top"
friction = 0.6
[[contact]]
slave = "upper_left"
obstacle = "plane"
point = [0.05, 0.1]
normal = [1.0, 0.0]
motion = [2.0e-4, 0.0]
motion_from = 0.5
"""


def test_a_block_pressed_on_another_and_pushed_by_a_plate_slides(shared_tmp):
    """A user's scene: a block pressed (2 MPa) on a base block, with Coulomb friction
    mu = 0.6 between them, then pushed sideways by a rigid plate that touches its side
    from the start. Its first step, from rest, settles at 2e-5 N (1e-9 of its forces: the
    plate's and the interface's penalties at gaps of rounding): that step's equilibrium
    tolerance is residual_tolerance of the load it balances, as it is of the internal
    forces at every later step (before, the internal forces at rest, zero, left no
    tolerance to settle at, and the step failed at every cut). Once it slides, the plate
    pushes with mu times the pressure's resultant, and the interface's friction resists
    with as much (Coulomb's closed form, to the penalty's and Newton's rounding)."""
    from contactdamage.run import run_scene

    scene = scene_from_dict(apply_overrides(tomllib.loads(PUSHED_BLOCK), [
        "output.fields=false", "output.plots=false"]))
    summary = run_scene(scene, shared_tmp / "pushed", quiet=True)
    assert summary["converged"], summary["reason"]
    last = np.genfromtxt(shared_tmp / "pushed" / "history.csv", delimiter=",", names=True)[-1]
    N = 2.0e6 * 0.1  # the pressure's resultant on the upper block's top (per metre)
    assert last["contact1_force"] == pytest.approx(0.6 * N, rel=1e-8)
    assert last["interface_tangential_force"] == pytest.approx(0.6 * N, rel=1e-8)
