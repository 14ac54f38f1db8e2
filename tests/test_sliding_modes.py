"""Rigid motions that friction alone holds (contactdamage.rigid_modes.sliding_modes) and the
Newton pre-check that finds their amplitudes (contactdamage.solver.SlidingModeSearch).

At mu = 0.02 every contact node of the eccentric blocks slips in the first step, so the
Jacobian is singular along each block's sideways motion (docs/stability.md, section 10).
The exact solution has one sticking node per contact, where the slip changes sign, and no
net tangential force on either block (nothing else loads them sideways): both are checked.
"""

import json

import numpy as np
import pytest

from contactdamage.rigid_modes import canonical_basis

ECCENTRIC_002 = ["contact.0.friction=0.02", "contact.1.friction=0.02",
                 "geometry.mesh_size=0.05"]


def test_canonical_basis_is_fixed_by_the_span():
    """Any basis of span{e_0, e_4} gives e_0, e_4; any of span{e_0 + e_3} gives it."""
    rng = np.random.default_rng(1)
    e = np.eye(6)
    rotation = np.linalg.qr(rng.standard_normal((2, 2)))[0]
    free = np.column_stack([e[0], e[4]]) @ rotation
    np.testing.assert_allclose(canonical_basis(free), np.column_stack([e[0], e[4]]),
                               atol=1e-12)
    one = ((e[0] + e[3]) / np.sqrt(2))[:, None] * -1.0
    np.testing.assert_allclose(canonical_basis(one)[:, 0], e[0] + e[3], atol=1e-12)
    assert canonical_basis(np.zeros((6, 0))).shape == (6, 0)


def _problem(overrides):
    from mpi4py import MPI

    from contactdamage.geometry import build_mesh
    from contactdamage.problem import DamageProblem
    from contactdamage.scene import load_scene

    scene = load_scene("eccentric_blocks", overrides)
    return DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))


def test_the_eccentric_blocks_slide_sideways_one_block_at_a_time():
    """The modes friction alone holds are each block's translation along x, alone."""
    from contactdamage import compat
    from contactdamage.rigid_modes import sliding_modes

    problem = _problem(ECCENTRIC_002)
    modes, size = sliding_modes(problem)
    assert len(modes) == 2
    assert size == pytest.approx(0.5 * np.hypot(1.0, 1.0))
    dofs = compat.dofmap_array(problem.V)
    for mode, body in zip(modes, problem.bodies, strict=True):
        nodal = mode.reshape(-1, 2)
        inside = np.zeros(len(nodal), dtype=bool)
        inside[dofs[body.cells].ravel()] = True
        assert np.all(nodal[inside] == [1.0, 0.0])  # a rank may hold no node of a body
        assert np.all(nodal[~inside] == 0.0)
    problem.destroy()

    frictionless = _problem(["contact.0.friction=0", "contact.1.friction=0"])
    assert sliding_modes(frictionless) == ([], 0.0)
    frictionless.destroy()


def test_all_slipping_contacts_converge(shared_tmp):
    """mu = 0.02, elastic blocks: the step that every contact node slips in converges (it
    failed in 6 cuts before the search), with one sticking node per contact and no net
    tangential force.

    The net tangential force is the residual's sum along a block's sideways motion, which
    the search drives below 0.1 x SNES's absolute tolerance and Newton to its relative one
    (1e-10 |f_int|): 1e-6 of the normal force is a margin of 1e4 over that.
    """
    from contactdamage.run import run_scene
    from contactdamage.scene import load_scene

    scene = load_scene("eccentric_blocks", ECCENTRIC_002 + [
        "materials.lower.elastic=true", "materials.upper.elastic=true", "loading.steps=2",
        "output.plots=false", "output.fields=false"])
    summary = run_scene(scene, shared_tmp / "mu002", quiet=True)
    assert summary["converged"], summary["reason"]
    for normal, tangential in (("contact_force", "tangential_force"),
                               ("interface_force", "interface_tangential_force")):
        assert summary[normal] == pytest.approx(17.5e6 * 0.5, rel=1e-6)
        assert abs(summary[tangential]) <= 1e-6 * summary[normal]
    nodes = np.genfromtxt(shared_tmp / "mu002" / "contact_nodes.csv", delimiter=",",
                          names=True)
    for interface in (0, 1):
        status = nodes["status"][nodes["interface"] == interface]
        assert (status == 1).sum() == 1  # stick: exactly one node, where the slip turns
        assert (status == 2).sum() >= 10  # slip: every other closed node


@pytest.mark.slow
def test_the_eccentric_blocks_at_mu_002_stop_at_their_limit_load(shared_tmp):
    """With damage (the scene as it is, staggered, local) the blocks carry 0.79 of the
    pressure: the run stops there, saying that the load is at its limit point."""
    from contactdamage.run import run_scene
    from contactdamage.scene import load_scene

    scene = load_scene("eccentric_blocks", ECCENTRIC_002[:2] + [
        "output.plots=false", "output.fields=false"])
    summary = run_scene(scene, shared_tmp / "limit", quiet=True)
    assert not summary["converged"]
    assert "limit point" in summary["reason"]
    assert summary["load_factor"] == pytest.approx(0.7896, abs=1e-3)
    assert abs(summary["tangential_force"]) <= 1e-6 * summary["contact_force"]


@pytest.mark.slow
@pytest.mark.xfail(strict=False, reason="stops at load factor 0.707 in an exact two-iterate "
                   "cycle of the dissipation-controlled Newton; whether it gets past is decided "
                   "by rounding (docs/stability.md, section 12)")
def test_newton_follows_the_eccentric_blocks_past_their_limit_load(shared_tmp):
    """solver.scheme = "newton": dissipation control takes the blocks past the peak of the
    pressure, whose load factor then falls."""
    from contactdamage.run import run_scene
    from contactdamage.scene import load_scene

    scene = load_scene("eccentric_blocks", ECCENTRIC_002[:2] + [
        'solver.scheme="newton"', "solver.max_steps=22", "output.plots=false",
        "output.fields=false"])
    out = shared_tmp / "past"
    run_scene(scene, out, quiet=True)
    history = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    peak = int(np.argmax(history["load_factor"]))
    assert 0.785 < history["load_factor"][peak] < 0.795
    assert peak < len(history) - 1
    assert history["load_factor"][-1] < history["load_factor"][peak] - 5e-3
    assert json.loads((out / "summary.json").read_text())["steps"] == len(history)


@pytest.mark.serial
def test_parallel_sliding_search_gives_the_serial_answer(tmp_path):
    """The all-slipping step on 2 ranks: the same displacements and contact forces.

    Tolerance 1e-8 relative: Newton stops at 1e-10 |f_int| and the roots along the sliding
    modes at 0.1 of that; the partition changes only the rounding of the sums."""
    from test_fe_damage import _run_serial_and_parallel

    args = ["eccentric_blocks", *[a for o in ECCENTRIC_002 + [
        "materials.lower.elastic=true", "materials.upper.elastic=true", "loading.steps=2",
        "output.fields=false"] for a in ("--set", o)]]
    s, p = _run_serial_and_parallel(tmp_path, args)
    for key in ("displacement", "force", "contact_force", "interface_force"):
        np.testing.assert_allclose(p[key], s[key], rtol=1e-8)
    # the net tangential forces are zero to the tolerance (1e-6 of the normal force)
    for key in ("tangential_force", "interface_tangential_force"):
        assert np.all(np.abs(p[key]) <= 1e-6 * np.abs(p["contact_force"]))
