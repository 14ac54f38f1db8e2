"""Coulomb friction against rigid obstacles: Jacobian, sliding block, built-in scene.

The same tests run serially and under ``mpirun -n 2``.
"""

import numpy as np
import pytest
from conftest import stderr_once
from jacobian_check import damage_and_direction, probed_fd_error
from test_contact import BLOCK, _with, block_scene, circle_state, solved

from mpi4py import MPI

from contactdamage.friction import SLIP, STICK
from contactdamage.geometry import build_mesh
from contactdamage.problem import DamageProblem
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

# --- Jacobian --------------------------------------------------------------------------------


@pytest.mark.parametrize("state", ["stick", "slip"])
@pytest.mark.parametrize("method, theta", [("penalty", 1), ("nitsche", 1), ("nitsche", 0),
                                           ("nitsche", -1)])
def test_friction_jacobian_matches_finite_differences(method, theta, state):
    """The contact Jacobian with friction against central differences of the residual.

    The state of the frictionless test (``test_contact``): a circle obstacle moved 0.015
    into the unit block, a smooth displacement of 1e-4, non-uniform damage; and a committed
    displacement ``u_n`` of 2e-4, so that the slip increment is ~3e-4 and the trial
    tangential traction ``k |du_T|`` is ~0.02 against pressures of 0.3 to 1. With
    ``mu = 1`` every active node sticks; with ``mu = 1e-3`` every one slips. The step is
    that of the frictionless test (``1e-7 L / |du|``, same error budget: ~1e-9 measured,
    tolerance 1e-6), and the test checks that no node changes status within it.
    """
    mu = 1.0 if state == "stick" else 1e-3
    problem = circle_state(method, theta, f"contact.0.friction={mu}")
    contact = problem.contact
    contact.friction.u_committed.interpolate(
        lambda x: np.vstack([-2e-4 * (1 + x[0]), 1e-4 * x[0]]))
    direction = damage_and_direction(problem)
    error, (status_plus, status_minus, status) = probed_fd_error(
        problem, contact.residual, direction, lambda: contact.friction.nodal()["status"])
    assert np.array_equal(status_plus, status) and np.array_equal(status_minus, status)
    expected = STICK if state == "stick" else SLIP
    active = status > 0
    assert problem.comm.allreduce(int(active.sum())) >= 3
    assert np.all(status[active] == expected)
    if problem.comm.rank == 0:
        print(f"\n{method} theta={theta} {state}: |J du - FD| / |J du| = {error:.2e}")
    assert error < 1e-6


def test_no_friction_terms_when_mu_is_zero():
    """mu = 0 builds no friction term: the residual form is the frictionless one."""
    problem = DamageProblem(block_scene(), build_mesh(block_scene().geometry, MPI.COMM_WORLD,
                                                      gdim=2))
    assert not problem.contact.friction.active


# --- sliding block ---------------------------------------------------------------------------

# The block of test_contact, its top held horizontally, pressed by q on top (load factor 0 to
# 0.5, then held), then pulled by its base: the plane moves horizontally by d (0.5 to 1).
# Proportional loading (q and d together) makes the first Newton iterate guess slip at zero
# pressure and it cycles; the normal load has to come first.
SLIDING = BLOCK.replace('[[supports]]\npoint = [0.0, 0.0]\nfix = ["x"]',
                        '[[supports]]\ngroup = "top"\nfix = ["x"]')
assert SLIDING != BLOCK


def _gather(values, comm):
    return np.concatenate(comm.allgather(np.asarray(values)))


@pytest.mark.parametrize("method", ["penalty", "nitsche"])
@pytest.mark.parametrize("mu, d, expected", [(0.5, 5e-6, "stick"), (0.1, 1e-3, "slip")])
def test_sliding_block(method, mu, d, expected):
    """Below the friction limit (mu = 0.5, d = 5e-6: the base shear is 0.05 mu q) every
    base node sticks and the slip is ~1e-3 (penalty) or ~4e-2 (Nitsche) of the plane's step.
    Past it (mu = 0.1, d = 1e-3, over 100 x the limit) every base node slips, its traction
    is mu p to rounding, the slip is opposite to the plane's motion, and the tangential
    force is mu times the normal one. (With mu = 0.5 the couple mu q W H of the base shear
    and the held top lifts a corner off: eccentricity mu H > W / 6. mu = 0.1 keeps the
    whole base pressed.)

    The stick traction is not uniform (free sides; and the base, stuck while q comes on,
    keeps the friction of the Poisson expansion, of either sign); the slip traction is mu p
    with p itself not uniform (the couple of the base shear and the held top)."""
    q = 1.0e6
    scene = _with(SLIDING, [f'contact.0.method="{method}"', f"contact.0.friction={mu}",
                            f"contact.0.motion=[{d}, 0.0]", "loading.steps=4",
                            "loading.ramp_to=0.5", "contact.0.motion_from=0.5",
                            "solver.residual_tolerance=1e-9"])
    problem = solved(scene)
    comm = problem.comm
    fr = problem.contact.friction
    nodes = fr.nodal()
    status = _gather(nodes["status"], comm)
    traction = _gather(nodes["tangential_traction"], comm)
    slip = _gather(nodes["slip"], comm)
    pressure = _gather(nodes["pressure"], comm)
    normal = problem.contact.force()
    tangential = fr.force()
    if comm.rank == 0:
        print(f"\n{method} d={d}: status {sorted(set(status))}, t/(mu p) "
              f"{np.min(traction / (mu * pressure)):.6f}..{np.max(traction / (mu * pressure)):.6f}"
              f", slip {slip.min():.3e}..{slip.max():.3e}, T/N {tangential / normal:.10f}")
    assert normal == pytest.approx(q * scene.geometry.width, rel=1e-8)
    step = d / 2  # the plane's motion in each of the two pulling steps
    if expected == "stick":
        assert np.all(status == STICK)
        assert np.max(np.abs(traction) / (mu * pressure)) < 0.6
        assert tangential > 0.01 * mu * normal  # the base does carry a shear
        # Penalty: the spring stretches by the change of traction over k = gamma E / h
        # (~1e5 Pa / 9e11 Pa/m), 1e-3 of the step. Nitsche: the discrete slip is
        # (sigma_T(u_h) - t_T) / gamma_h, the gap between the stress of the cells and the
        # weak traction over gamma_h (measured 3.7e-2 of the step at gamma = 10; it falls
        # as 1 / gamma). Either is far from the rigid slip of a whole step.
        tolerance = 1e-1 if method == "nitsche" else 1e-2
        np.testing.assert_allclose(slip, 0.0, atol=tolerance * step)
    else:
        assert np.all(status == SLIP)
        assert np.all(traction > 0)  # the plane drags the body along its motion (+x)
        np.testing.assert_allclose(traction, mu * pressure, rtol=1e-8)
        assert np.all(slip < 0)
        assert tangential == pytest.approx(mu * normal, rel=1e-8)


def test_each_obstacle_on_a_group_holds_its_own_spring():
    """A second frictional obstacle on the same facet group, which never touches it (a plane
    1 m below the base), changes nothing: the sticking block's tangential force over the two
    pulling steps is that of the block on its base alone. Each penalty pair keeps its own
    spring stretch; when the pairs shared one, its lumped projection counted the group's
    nodes once per pair and halved the stretch at every commit, so the sticking traction
    relaxed from step to step."""
    base = [f"contact.0.friction={0.5}", "contact.0.motion=[5e-6, 0.0]", "loading.steps=4",
            "loading.ramp_to=0.5", "contact.0.motion_from=0.5",
            "solver.residual_tolerance=1e-9"]
    far = ["contact.1.slave=bottom", "contact.1.obstacle=plane", "contact.1.point=[0.0, -1.0]",
           "contact.1.normal=[0.0, 1.0]", "contact.1.friction=0.5"]
    forces = []
    for overrides in (base, base + far):
        problem = solved(_with(SLIDING, overrides))
        forces.append(problem.contact.friction.pair_forces()[0])
        problem.destroy()
    assert forces[0] > 0.01 * 0.5 * 1.0e6  # the base carries a shear (test_sliding_block)
    assert forces[1] == pytest.approx(forces[0], rel=1e-9)


@pytest.mark.parametrize("scene, overrides", [
    # A block on a plane, slipping outwards under its Poisson expansion (mu = 0.05).
    ("block_compression_friction", ["materials.block.elastic=true", "contact.0.friction=0.05",
                                    "loading.steps=4"]),
    # A beam on two frictional rollers (both on the group "bottom"), bent by a third.
    ("", []),
])
def test_an_elastic_body_slipping_keeps_the_energy_balance(shared_tmp, scene, overrides):
    """With elastic bodies and penalty friction the trapezoidal energy balance has no
    remainder (contactdamage.energy): W = Psi + Psi_c + Phi_f holds to the equilibrium
    tolerance at every step, while the friction dissipates 0.1 % (plane) and 5 % (rollers)
    of the work. Measured: 5e-16 on the plane and 3e-9 on the rollers (whose tangent turns
    with the contact point). Charging a step's slip at its end traction alone, as before,
    put the first slipping step off by its whole dissipation (1.0e-3 on the plane, 5.4e-2
    on the rollers); the two rollers' shared spring (test above), by 1.0e-2."""
    quiet = ["output.fields=false", "output.plots=false", *overrides]
    folder = shared_tmp / f"slipping_{scene or 'rollers'}"
    summary = run_scene(load_scene(scene, quiet) if scene else _with(BEAM_ON_ROLLERS, quiet),
                        folder, quiet=True)
    assert summary["converged"], summary["reason"]
    rows = np.genfromtxt(folder / "history.csv", delimiter=",", names=True)
    assert rows["damage_dissipation"].max() == 0.0
    assert rows["friction_dissipation"][-1] > 1e-3 * rows["external_work"][-1]
    assert rows["energy_error"].max() < 1e-6


def test_two_obstacles_on_one_group_report_each_its_own_nodes(shared_tmp):
    """The beam's two rollers touch the same group: contact_nodes.csv lists its nodes once
    per roller, each roller's pressure its own, and a roller's nodal pressures times their
    lumped lengths sum to its force in history.csv (the lumped projection keeps the
    integral), to the precision of the file's 10 significant digits: a node's length, from
    two coordinates of up to 0.4 m rounded to 5e-11 m and 1 cm apart, carries up to 5e-9 of
    itself (measured 1.4e-10 on DOLFINx 0.9, 6e-11 on 0.5). When the pairs shared one set of
    nodes, the mass counted such nodes twice and the pressures read half."""
    folder = shared_tmp / "rollers_nodes"
    run_scene(_with(BEAM_ON_ROLLERS, ["output.fields=false", "output.plots=false"]), folder,
              quiet=True)
    nodes = np.genfromtxt(folder / "contact_nodes.csv", delimiter=",", names=True)
    last = np.genfromtxt(folder / "history.csv", delimiter=",", names=True)[-1]
    bottom = None
    for i in (0, 1):
        rows = nodes[nodes["contact"] == i]
        x = np.sort(rows["x"])
        assert bottom is None or np.array_equal(x, bottom)  # the same nodes, once each
        bottom = x
        length = np.gradient(x) * np.where((x == x[0]) | (x == x[-1]), 0.5, 1.0)
        force = np.sum(rows["pressure"][np.argsort(rows["x"])] * length) * 0.1  # thickness
        assert force == pytest.approx(last[f"contact{i}_force"], rel=1e-8)
        assert force > 0.4 * last["contact2_force"]  # each roller carries its half


BEAM_ON_ROLLERS = """
name = "beam_on_rollers"
[geometry]
generator = "block"
width = 0.4
height = 0.1
mesh_size = 0.01
[model]
hypothesis = "plane_stress"
thickness = 0.1
[materials.block]
elastic = true
E = 31.0e9
nu = 0.2
[[supports]]
point = [0.2, 0.0]
fix = ["x"]
[loading]
kind = "none"
steps = 4
""" + "".join(f"""
[[contact]]
slave = "bottom"
obstacle = "circle"
centre = [{x}, -0.02]
radius = 0.02
friction = 0.2""" for x in (0.03, 0.37)) + """
[[contact]]
slave = "top"
obstacle = "circle"
centre = [0.2, 0.12]
radius = 0.02
motion = [0.0, -3.0e-5]
"""


# --- built-in scene ---------------------------------------------------------------------------


def test_block_compression_friction_runs(shared_tmp):
    """The built-in scene (base in frictional contact, mu = 0.5) runs and writes the
    friction outputs; shortened here to 4 steps to 0.1 mm (elastic, below the damage threshold)."""
    scene = load_scene("block_compression_friction",
                       ["loading.steps=4", "loading.value=-1e-4", "output.plots=false"])
    out = shared_tmp / "friction_out"
    summary = run_scene(scene, out, quiet=True)
    assert summary["converged"]
    assert summary["stick_width"] > 0
    assert "tangential_force" in summary
    rows = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    assert "tangential_force" in rows.dtype.names
    xdmf = (out / "fields.xdmf").read_text()
    for name in ("contact_tangential_traction", "contact_slip", "contact_status"):
        assert f'Name="{name}"' in xdmf


# --- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize("addition, expected", [
    ("[loading]\nramp_to = 0.0", "loading.ramp_to: must be in (0, 1]"),
    ("[loading]\nramp_to = 1.5", "loading.ramp_to: must be in (0, 1]"),
    ("[[contact]]\nmotion_from = 1.0", "contact[0].motion_from: must be in [0, 1)"),
    ("[[contact]]\nmotion_from = -0.1", "contact[0].motion_from: must be in [0, 1)"),
])
def test_bad_two_stage_keys_give_one_line_error(tmp_path, capsys, addition, expected):
    from contactdamage import cli

    section, line = addition.split("\n")
    assert section in BLOCK
    path = tmp_path / "scene.toml"
    path.write_text(BLOCK.replace(section + "\n", addition + "\n", 1))
    assert cli.main(["check", str(path)]) == cli.EXIT_BAD_INPUT
    err = stderr_once(capsys).strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {expected}"), err


@pytest.mark.parametrize("name, overrides", [
    # A rigid plane with friction and a rigid circle: the punch, elastic.
    ("punch", ["materials.block.elastic=true", "geometry.mesh_size=0.02",
               "contact.0.friction=0.1", 'model.regularisation="local"']),
    # A pressure load and two bodies in contact (frictionless: see below).
    ("eccentric_blocks", ["contact.0.friction=0", "contact.1.friction=0"]),
])
def test_displacement_potential_is_the_residuals_potential(name, overrides):
    """The merit of the energy line search (energy.displacement_potential): its central
    differences along a direction equal the residual's work along it, in a state with
    penetration at every contact and (punch) a base that slips everywhere. The friction
    radius mu p is not differentiated (docs/stability.md, 16): the punch's direction leaves
    the base's normal components alone, so that p, and the radius, stay fixed along it."""
    from dolfinx import fem

    from contactdamage import compat, energy
    from contactdamage.solver import DisplacementSolver

    scene = load_scene(name, ["output.fields=false", "output.plots=false", *overrides])
    problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))
    solver = DisplacementSolver(problem)
    problem.set_load(0.5)
    form = energy.displacement_potential(problem)
    assert form is not None
    V = problem.V
    x = V.tabulate_dof_coordinates()[:, :2]
    # Squeezed down by 1 um at the base and 1e-3 of the height over the block (the upper
    # block 1 um more), stretched and sheared sideways: every contact penetrated, the base's
    # nodes slipping.
    u = problem.u.x.array.reshape(-1, 2)
    u[:, 0] = 2e-5 * x[:, 0] + 1e-5 * x[:, 1] + 1e-6
    u[:, 1] = -1e-6 - 1e-3 * x[:, 1]
    for body in problem.bodies:
        if body.name == "upper":  # 1 um into the lower block
            u[compat.dofmap_array(V)[body.cells].ravel(), 1] -= 1e-6
    held = np.concatenate([np.zeros(0, dtype=np.int32),
                           *(bc.dof_indices()[0] for bc in problem.bcs)])
    problem.u.x.array[held] = 0.0
    state = compat.petsc_vec(problem.u).copy()
    rng = np.random.default_rng(3)
    direction = state.duplicate()
    values = rng.standard_normal(direction.getLocalSize()).reshape(-1, 2)
    if name == "punch":
        on_base = np.abs(x[: len(values), 1]) < 1e-12
        values[on_base, 1] = 0.0
    values.ravel()[held[held < values.size]] = 0.0
    direction.array[:] = values.ravel() * 1e-9
    F = state.duplicate()
    problem.assemble_residual(state, F)
    if name == "punch":  # every base node slips but the held corner
        nodes = problem.contact.friction.nodal()
        base = (nodes["contact"] == 0) & (np.linalg.norm(nodes["x"], axis=1) > 1e-12)
        assert np.all(nodes["status"][base] == SLIP)
    work = F.dot(direction)

    def potential(sign):
        y = state.copy()
        y.axpy(sign, direction)
        problem.assemble_residual(y, F)  # y becomes u, and what follows it
        return problem.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    difference = 0.5 * (potential(1) - potential(-1))
    assert difference == pytest.approx(work, rel=1e-6)
    solver.destroy()
    problem.destroy()
