"""Cattaneo-Mindlin: a cylinder pressed, then sheared, on a block of the same material.

Between elastically similar bodies the normal and tangential problems uncouple and the
stick half-width is exactly ``c = a sqrt(1 - Q / (mu P))`` (Hertz's ``a`` with
``E* = E / (2 (1 - nu^2))``). The built-in ``mindlin`` scene (two bodies, penalty, mortar)
on its mesh refined to ``h = 2.5e-4 m`` at the contact (``a / 19``). The same tests run
serially and under ``mpirun -n 2``.
"""

import math

import numpy as np
import pytest

from contactdamage.friction import STICK
from contactdamage.post.hertz import cattaneo_traction, stick_half_width
from contactdamage.studies import mindlin

MU = 0.5
H = 2.5e-4  # element size at the contact


def _run(overrides: list[str]):
    """Run the study's two-body scene at h = H; per step: P, Q and the gathered contact
    nodes."""
    steps = []

    def on_row(row, problem):
        friction = problem.pairing.friction
        steps.append((row["load_factor"], row["P"], friction.force(), friction.gathered()))

    settings = {**mindlin.DEFAULT, "fine_size": H, "mu": MU}
    problem, result, _ = mindlin.run(settings, *overrides, on_row=on_row)
    assert result.converged, result.reason
    return steps, mindlin.hertz(problem.scene)


@pytest.fixture(scope="module")
def penalty_run():
    return _run([])


def test_normal_stage_has_no_tangential_force(penalty_run):
    """Similar bodies: pressing them together produces no friction (to 1e-3 mu P).

    The residual ~7e-4 mu P comes from the finite bodies (a cylinder of radius R on a
    10 R block are not two half-spaces): still far below the tangential stage's 0.2 to 0.8.
    """
    steps, _ = penalty_run
    for lam, P, Q, _ in steps:
        if lam <= 0.5:
            assert Q < 1e-3 * MU * P


def test_stick_zone_matches_cattaneo_mindlin(penalty_run):
    """c / a = sqrt(1 - Q / (mu P)) within 2 % (the issue's tolerance) at Q / (mu P) up to 0.77.

    ``c`` is fitted to the slack ``mu p - |t|`` of the sticking nodes (``hertz.fit_stick``),
    ``a`` is Hertz's for the measured P, the formula uses the measured P and Q. Measured:
    +0.14, -0.13, +0.44, -0.25 % at Q / (mu P) = 0.20, 0.40, 0.59, 0.77. The tangential
    stage must reach Q / (mu P) > 0.7 so that the last check sees a stick zone of half the
    contact. (The fitted centre of the stick zone is off by up to 0.36 h = 0.02 a: the
    finite cylinder and block are not quite two half-spaces; not asserted.)
    """
    steps, hertz = penalty_run
    ratios = []
    for lam, P, Q, nodes in steps:
        if lam <= 0.5:
            continue
        a = hertz(P)[0]
        c = mindlin.fitted_stick_half_width(nodes, MU)
        assert c == pytest.approx(stick_half_width(a, P, Q, MU), rel=0.02)
        ratios.append(Q / (MU * P))
    assert max(ratios) > 0.7


def test_traction_profile_matches_cattaneo_mindlin(penalty_run):
    """The final traction against q(x) = mu p0 [sqrt(1 - x^2/a^2) - c/a sqrt(1 - x^2/c^2)].

    Bound: h / a (~5 %) of mu p0 in RMS over the contact nodes, the size of the nodal
    smearing of the traction's kink at the stick edge and of the square-root edge of the
    contact by P1 elements (measured 1.9 %).
    In the slip zones the traction is mu p exactly, so there the check is to 1e-8.
    """
    steps, hertz = penalty_run
    _, P, Q, nodes = steps[-1]
    a, p0 = hertz(P)
    c = stick_half_width(a, P, Q, MU)
    x, p, t = nodes["x"], nodes["pressure"], np.abs(nodes["tangential_traction"])
    touching = p > 0
    exact = cattaneo_traction(x[touching], a, p0, MU, c)
    rms = math.sqrt(np.mean((t[touching] - exact) ** 2)) / (MU * p0)
    print(f"rms {rms:.4f}")
    assert rms < H / a
    slipping = touching & (nodes["status"] != STICK)
    assert np.allclose(t[slipping], MU * p[slipping], rtol=1e-8)
    assert slipping.sum() >= 8  # both slip zones are resolved


def test_builtin_scene_writes_the_interface_outputs(shared_tmp):
    """The built-in scene (coarse, 4 steps) through the results contract: the two-body pair's
    pressure, gap, traction, slip and status in fields.xdmf, its normal and tangential forces
    in history.csv, its contact and stick widths in summary.json."""
    from contactdamage.run import run_scene
    from contactdamage.scene import load_scene

    scene = load_scene("mindlin", ["geometry.fine_size=1e-3", "loading.steps=4",
                                   "output.plots=false"])
    out = shared_tmp / "mindlin_out"
    summary = run_scene(scene, out, quiet=True)
    assert summary["converged"]
    assert 0 < summary["interface_stick_width"] < summary["interface_width"]
    assert 0 < summary["interface_tangential_force"] < MU * summary["interface_force"]
    rows = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    assert {"interface_force", "interface_tangential_force"} <= set(rows.dtype.names)
    xdmf = (out / "fields.xdmf").read_text()
    for name in ("pressure", "gap", "tangential_traction", "slip", "status"):
        assert f'Name="interface_{name}"' in xdmf
