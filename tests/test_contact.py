"""Contact against rigid obstacles: Jacobian, patch tests, Hertz, bad input.

The same tests run serially and under ``mpirun -n 2`` (except those marked serial); the
slow check that the Hertz errors fall under refinement is marked slow (the table of
``docs/contact.md`` is a study: ``demos/hertz.py --refinement``, ``make studies``).
"""

import json
import math
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from conftest import stderr_once
from jacobian_check import damage_and_direction, probed_fd_error

from mpi4py import MPI

from contactdamage import cli
from contactdamage.geometry import build_mesh
from contactdamage.problem import DamageProblem
from contactdamage.run import run_scene
from contactdamage.scene import load_scene, resolved_table, scene_from_dict, to_toml
from contactdamage.stepping import run_steps
from contactdamage.studies import hertz as hertz_study

QUIET = ["output.fields=false", "output.plots=false"]

# A unit block on its base, which is the slave group; the obstacle is set per test.
BLOCK = """
name = "block_on_obstacle"
[geometry]
generator = "block"
mesh_size = 0.25
cell = "quadrilateral"
[materials.block]
elastic = true
E = 31.0e9
nu = 0.2
[[supports]]
point = [0.0, 0.0]
fix = ["x"]
[loading]
kind = "pressure"
group = "top"
value = 1.0e6
steps = 1
[[contact]]
slave = "bottom"
obstacle = "plane"
point = [0.0, 0.0]
normal = [0.0, 1.0]
method = "penalty"
gamma = 10.0
"""


def block_scene(overrides=(), text=BLOCK):
    return scene_from_dict(tomllib.loads(text)) if not overrides else _with(text, overrides)


def _with(text, overrides):
    from contactdamage.scene import apply_overrides

    return scene_from_dict(apply_overrides(tomllib.loads(text), list(overrides)))


def solved(scene, comm=MPI.COMM_WORLD):
    problem = DamageProblem(scene, build_mesh(scene.geometry, comm, gdim=2))
    result = run_steps(problem, lambda record: None, log=lambda line: None)
    assert result.converged, result.reason
    return problem


# --- Jacobian --------------------------------------------------------------------------------


@pytest.mark.parametrize("method, theta", [("penalty", 1), ("nitsche", 1), ("nitsche", 0),
                                           ("nitsche", -1)])
def test_jacobian_matches_finite_differences(method, theta):
    """The assembled contact Jacobian against central differences of the contact residual.

    The state is active on part of the base (a circle obstacle moved 0.015 into the unit
    block, a smooth displacement of 1e-4, a non-uniform damage), so the gap, its normal
    and the Nitsche stress all vary. Away from the kinks the residual is smooth.

    The step is ``eps = 1e-7 L / |du|`` with ``L = max |x + u|`` (1 m), not ``1e-7 |u|``:
    the gap subtracts coordinates of order ``L`` (``|x + u - c| - R``), so its rounding
    error is ``~1e-16 L`` and a step scaled by ``|u| = 1e-4 L`` would leave a relative
    error ``1e-16 / (1e-7 * 1e-4) = 1e-5`` (measured: 3e-5). With the step on the scale
    of ``x + u``, rounding contributes ``~1e-16 / 1e-7 = 1e-9`` and the truncation of
    central differences ``O(eps^2)`` is negligible: the measured errors are ~1e-9 and the
    tolerance is 1e-6, while a wrong Jacobian term (a missing ``d nu / du`` or ``theta``
    term) is of order one. The active nodes (gaps -0.015 to -0.005) and the nearest
    inactive ones (+0.0075) are far from the kink, and the test checks the active set is
    the same at ``u - eps du`` and ``u + eps du``.
    """
    problem = circle_state(method, theta)
    direction = damage_and_direction(problem)
    contact = problem.contact
    error, (active_plus, active_minus, active) = probed_fd_error(
        problem, contact.residual, direction, lambda: contact.nodal()["trial_pressure"] > 0)
    assert np.array_equal(active_plus, active) and np.array_equal(active_minus, active)
    assert problem.comm.allreduce(int(active.sum())) >= 3  # a real active zone
    if problem.comm.rank == 0:
        print(f"\n{method} theta={theta}: |J du - FD| / |J du| = {error:.2e}")
    assert error < 1e-6


def circle_state(method: str, theta: int, *overrides: str) -> DamageProblem:
    """The Jacobian tests' state: the unit block pushed 0.015 into a circle obstacle (E = 1,
    gamma = 10), at load factor 1, with the smooth displacement of 1e-4."""
    scene = block_scene([
        'geometry.cell="triangle"', "geometry.mesh_size=0.1", 'contact.0.obstacle="circle"',
        'contact.0.centre=[0.5, -2.0]', "contact.0.radius=2.0", "contact.0.motion=[0.0, 0.015]",
        f'contact.0.method="{method}"', f"contact.0.theta={theta}",
        "contact.0.gamma=10.0", "materials.block.E=1.0", "materials.block.nu=0.3", *overrides])
    scene = _unset(scene, "point")
    problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))
    problem.set_load(1.0)
    problem.u.interpolate(lambda x: np.vstack([1e-4 * np.sin(3 * x[0] + 1) * (1 + x[1]),
                                               1e-4 * np.cos(2 * x[0]) * (1 - x[1])]))
    return problem


def _unset(scene, key):
    """The scene without ``supports`` given by point (the Jacobian test needs no supports)."""
    import dataclasses

    return dataclasses.replace(scene, supports=tuple(s for s in scene.supports
                                                     if not getattr(s, key)))


# --- patch tests: a block on a rigid plane -----------------------------------------------------


def _base_values(problem):
    """Contact pressure and gap at the owned base nodes, and the penalty stiffness."""
    nodes = problem.contact.nodal()
    return nodes["pressure"], nodes["gap"]


@pytest.mark.parametrize("method, degree", [("penalty", 1), ("nitsche", 1), ("nitsche", 2)])
def test_block_pressed_on_plane_has_uniform_pressure(method, degree):
    """Uniform pressure q on top: the base carries q uniformly; the gap is -q/k (penalty)
    or 0 (Nitsche, consistent), to rounding. Structured quadrilaterals give every base
    facet the same cell diameter h, so the penalty stiffness k = gamma E / h is uniform.

    The block is loaded past the Mazars threshold (uniform damage D = 0.145), so the Nitsche
    gap is zero only if its normal stress is the damaged one, (1 - D) C:eps: with the
    undamaged stress the gap would be off by about D q / k.
    """
    q = 2.6e7  # Pa: above the compression threshold (11 MPa), below the peak (32 MPa)
    scene = _with(BLOCK.replace("elastic = true\nE = 31.0e9\nnu = 0.2",
                                'preset = "compression"'),
                  [f"loading.value={q}", "loading.steps=4", f'contact.0.method="{method}"',
                   f"model.degree={degree}",
                   "solver.damage_tolerance=1e-12", "solver.residual_tolerance=1e-10"])
    problem = solved(scene)
    pressure, gap = _base_values(problem)
    D = problem.comm.allreduce(float(np.max(problem.state.committed.D)), op=MPI.MAX)
    assert 0.05 < D < 0.9
    np.testing.assert_allclose(pressure, q, rtol=1e-8)
    k = scene.contacts[0].gamma * scene.materials["block"].E / (0.25 * math.sqrt(2))
    if method == "penalty":
        np.testing.assert_allclose(gap, -q / k, rtol=1e-8)
    else:
        np.testing.assert_allclose(gap, 0.0, atol=1e-8 * q / k)
    assert problem.contact.force() == pytest.approx(q * 1.0, rel=1e-10)
    assert problem.contact.width() == pytest.approx(1.0, rel=1e-12)


def test_plane_moving_into_block_compresses_it():
    """The obstacle's motion is part of the loading: the plane rises by d/2 while the top
    is lowered by d/2. Nitsche closes the gap exactly, so the block (plane stress, free
    sides) carries the uniaxial stress E d / H."""
    d = 2.0e-5
    scene = _with(BLOCK, ['loading.kind="displacement"', f"loading.value={-d / 2}",
                          f"contact.0.motion=[0.0, {d / 2}]", 'contact.0.method="nitsche"',
                          "loading.steps=2"])
    problem = solved(scene)
    pressure, gap = _base_values(problem)
    expected = scene.materials["block"].E * d / scene.geometry.height
    np.testing.assert_allclose(pressure, expected, rtol=1e-8)
    np.testing.assert_allclose(gap, 0.0, atol=1e-8 * d)
    _, force = problem.load_point()
    assert force == pytest.approx(-problem.contact.force(), rel=1e-8)


@pytest.mark.parametrize("side", ["outside", "inside"])
def test_circle_gap_matches_closed_form(side):
    """The UFL gap of a moved circle at the slave nodes against the signed distance."""
    R, centre = (2.0, (0.5, -2.0)) if side == "outside" else (0.8, (0.5, 0.5))
    scene = _with(BLOCK, ['contact.0.obstacle="circle"', f"contact.0.centre={list(centre)}",
                          f"contact.0.radius={R}", f'contact.0.side="{side}"',
                          "contact.0.motion=[0.01, -0.02]"])
    problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))
    problem.set_load(0.5)
    problem.u.interpolate(lambda x: np.vstack([1e-3 * x[0] ** 2, -1e-3 * x[0]]))
    nodes = problem.contact.nodal()
    x = nodes["x"]
    y = x + np.column_stack([1e-3 * x[:, 0] ** 2, -1e-3 * x[:, 0]])
    r = np.linalg.norm(y - np.array(centre) - 0.5 * np.array([0.01, -0.02]), axis=1)
    expected = r - R if side == "outside" else R - r
    np.testing.assert_allclose(nodes["gap"], expected, rtol=1e-12, atol=1e-14)


# --- Hertz ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["penalty", "nitsche"])
def test_hertz_cylinder_on_plane(method):
    """The built-in scene: a/R = 0.049, element size a/39 at the contact; a and p0 of
    the fitted profile, the edge and the peak nodal pressure all within 1 % of Hertz
    (measured: 0.03 to 0.18 %). Under mpirun the distributed run must reproduce the
    serial one, which each rank computes alone on ``COMM_SELF``."""
    problem = solved(load_scene("hertz", [f'contact.0.method="{method}"'] + QUIET))
    errors = hertz_study.errors(problem)
    if problem.comm.rank == 0:
        print("\n" + method + " " + " ".join(f"{k} {v:+.3e}" for k, v in errors.items()))
    assert errors["a/R"] <= 0.05
    for name in ("a_edge", "a_fit", "p0_max", "p0_fit"):
        assert abs(errors[name]) < 0.01, name
    assert abs(errors["force"]) < 1e-10
    if problem.comm.size > 1:  # each rank also solves the whole mesh alone: same numbers
        serial = hertz_study.errors(solved(load_scene("hertz", [f'contact.0.method="{method}"']
                                                + QUIET), MPI.COMM_SELF))
        for name in ("a_edge", "a_fit", "p0_max", "p0_fit"):
            assert errors[name] == pytest.approx(serial[name], abs=1e-9), name


@pytest.mark.parametrize("kind", ["gamg", "amg"])
def test_amg_gives_the_direct_solution(kind):
    """``solver.linear_solver = "gamg"`` (GMRES on smoothed-aggregation AMG) and ``"amg"``
    (GMRES on hypre's BoomerAMG, to 1e-8 relative) reach the solution MUMPS does: the last
    Newton step of each converges quadratically, far past the residual tolerance, so the
    errors against Hertz agree to rounding (measured: 4e-16 with GAMG, 1.3e-12 with
    BoomerAMG; 1e-9 allowed). CG, as before, stopped with an indefinite preconditioner once
    the contact terms entered at 9e4 dofs (docs/solver.md)."""
    direct = hertz_study.errors(solved(load_scene("hertz", QUIET)))
    amg = hertz_study.errors(solved(load_scene("hertz",
                                               [f'solver.linear_solver="{kind}"'] + QUIET)))
    for name, value in direct.items():
        assert amg[name] == pytest.approx(value, abs=1e-9), name


def test_auto_linear_solver_takes_amg_on_several_ranks_past_its_size(monkeypatch):
    """``linear_solver = "auto"`` (the default) with its size threshold brought down to
    Hertz's: BoomerAMG on 2 ranks (MUMPS serially), which reaches MUMPS's answer as in
    test_amg_gives_the_direct_solution."""
    from contactdamage import linear

    monkeypatch.setattr(linear, "AMG_FROM_DOFS", 1000)
    problem = solved(load_scene("hertz", QUIET))
    assert problem.linear_solver == ("amg" if MPI.COMM_WORLD.size >= 2 else "mumps")
    auto = hertz_study.errors(problem)
    direct = hertz_study.errors(solved(load_scene("hertz", ['solver.linear_solver="mumps"']
                                                  + QUIET)))
    for name, value in direct.items():
        assert auto[name] == pytest.approx(value, abs=1e-9), name


# --- bad input -----------------------------------------------------------------------------------

BAD = [
    ("friction = 0.0", "friction = -0.1", "contact[0].friction: must be >= 0"),
    ("gamma = 10.0", "gamma = 0.0", "contact[0].gamma: must be > 0, got 0.0"),
    ("gamma = 10.0", "gamma = -5.0", "contact[0].gamma: must be > 0, got -5.0"),
    ("gamma = 10.0", "gamma = 10.0\ntheta = 2", "contact[0].theta: must be 1, 0 or -1"),
    ('obstacle = "plane"', 'obstacle = "sphere"', "contact[0].obstacle: must be one of"),
    ('method = "penalty"', 'method = "mortar"', "contact[0].method: must be one of"),
    ('obstacle = "plane"', 'obstacle = "circle"\ncentre = [0.5, -1.0]',
     "contact[0].radius: must be > 0"),
    ("normal = [0.0, 1.0]", "normal = [0.0, 0.0]", "contact[0].normal: must be a non-zero"),
    ("point = [0.0, 0.0]\nnormal", "point = [0.0]\nnormal",
     "contact[0].point: expected 2 coordinates"),
    ('slave = "bottom"', "", "contact[0].slave: give the facet group"),
    ("friction = 0.0", "frcition = 0.0", "contact[0].frcition: unknown key"),
    ("gamma = 10.0", "gamma = 10.0\nmotion = [1.0]", "contact[0].motion: expected 2 components"),
    ("nu = 0.2", "nu = 0.2\nkappa0 = 1e-4", "materials.block.kappa0: not used by an elastic"),
    ("elastic = true", 'elastic = "yes"', "materials.block.elastic: expected true or false"),
]


@pytest.mark.parametrize("old, new, expected", BAD)
def test_bad_contact_entry_gives_one_line_error(tmp_path, capsys, old, new, expected):
    text = BLOCK.replace("friction = 0.0", "") + "friction = 0.0\n"
    assert old in text
    path = tmp_path / "scene.toml"
    path.write_text(text.replace(old, new))
    code = cli.main(["check", str(path)])
    err = stderr_once(capsys).strip()
    assert code == cli.EXIT_BAD_INPUT
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {expected}"), err


def test_contact_must_be_an_array(tmp_path, capsys):
    path = tmp_path / "scene.toml"
    path.write_text("contact = 3\n" + BLOCK.split("[[contact]]")[0])
    assert cli.main(["check", str(path)]) == cli.EXIT_BAD_INPUT
    assert stderr_once(capsys).startswith("error: contact: expected an array of tables")


@pytest.mark.parametrize("old, new, expected", [
    ('slave = "bottom"', 'slave = "base"', "contact[0].slave: no such boundary group 'base'"),
    ("point = [0.0, 0.0]\nnormal", "point = [0.0, 0.01]\nnormal",
     "contact[0]: the group 'bottom' starts inside the obstacle by 0.01 m"),
])
def test_mesh_level_contact_errors(tmp_path, capsys, old, new, expected):
    """Errors only the mesh can find: one line, exit 2, on every rank, nothing written."""
    assert old in BLOCK
    path = tmp_path / "scene.toml"
    path.write_text(BLOCK.replace(old, new))
    out = tmp_path / "out"
    code = cli.main(["run", str(path), "--out", str(out), "--quiet"])
    err = stderr_once(capsys).strip()
    assert code == cli.EXIT_BAD_INPUT
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {expected}"), err
    assert not out.exists()


@pytest.mark.serial
def test_overlap_from_the_command_line(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(BLOCK.replace("point = [0.0, 0.0]\nnormal", "point = [0.0, 0.01]\nnormal"))
    proc = subprocess.run([sys.executable, "-m", "contactdamage", "run", str(path), "--out",
                           str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


# --- the results contract with contact -----------------------------------------------------------


def test_hertz_run_writes_contact_outputs(shared_tmp):
    scene = load_scene("hertz", ["geometry.fine_size=5e-4", "loading.steps=2",
                                 "output.plots=false"])
    summary = run_scene(scene, shared_tmp / "out", quiet=True)
    assert summary["converged"]
    rows = np.genfromtxt(shared_tmp / "out" / "history.csv", delimiter=",", names=True)
    # The quarter cylinder carries half the line load 2 R q.
    expected = scene.geometry.radius * scene.loading.value * rows["load_factor"]
    np.testing.assert_allclose(rows["contact_force"], expected, rtol=1e-10)
    a, _ = hertz_study.closed_form(scene, rows["load_factor"][-1])
    assert summary["contact_width"] == pytest.approx(a, rel=0.1)  # a/h = 10 here
    assert summary["contact_force"] == pytest.approx(expected[-1], rel=1e-10)
    xdmf = (shared_tmp / "out" / "fields.xdmf").read_text()
    assert 'Name="contact_pressure"' in xdmf and 'Name="contact_gap"' in xdmf
    saved = json.loads((shared_tmp / "out" / "summary.json").read_text())
    assert saved["contact_width"] == summary["contact_width"]
    again = scene_from_dict(tomllib.loads((shared_tmp / "out" / "scene.toml").read_text()))
    assert again == scene
    assert resolved_table(again) == tomllib.loads(to_toml(resolved_table(scene)))


# --- the refinement study of docs/contact.md (make studies) ---------------------------------------


@pytest.mark.slow
def test_hertz_errors_fall_under_refinement():
    """The fitted half-width and peak pressure converge to Hertz under refinement at the
    contact, penalty (gamma 100) and Nitsche (theta 1): their summed errors |a_fit| + |p0_fit|
    at h = a/80 are below a third of those at a/10 and below 1e-3.

    Measured (docs/results/hertz_refinement.md): penalty 0.151 % -> 0.035 %, Nitsche
    0.132 % -> 0.033 %, 4.3 and 4.0 times smaller. The half-width's error is first order from
    a/20 on, but the coarsest mesh is luckier (its edge falls close to a node) and the fitted
    p0 levels off near 1e-4 (docs/contact.md), so a third holds with margin where an error
    that stays put fails it. 1e-3 is three times the measured 3.5e-4 and a tenth of the 1 %
    that test_hertz_cylinder_on_plane allows at a/39. The table of every size and of the
    penalty's gamma is a study, ``demos/hertz.py --refinement`` (``make studies``), not this
    test."""
    for method in hertz_study.METHODS:
        errors = [abs(e["a_fit"]) + abs(e["p0_fit"])
                  for e in (hertz_study.refinement_errors(method, division)
                            for division in (10, 80))]
        assert errors[-1] < errors[0] / 3, method  # the fitted errors fall with h
        assert errors[-1] < 1e-3, method
