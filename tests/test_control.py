"""Indirect displacement control (``[control]``): path following through snap-backs.

The exact check is a bar in uniaxial tension with a weak band (lower threshold kappa0) of
length L_w in the middle of its length L, local Mazars model, nu = 0 so that each zone is
in a homogeneous uniaxial state that bilinear quadrilaterals represent exactly. With the
band's strain eps_w, the band stress sigma(eps_w) = (1 - D_t(eps_w)) E eps_w is carried
elastically by the rest, so the load point moves by

    U = eps_w L_w + sigma(eps_w) / E (L - L_w),     F = sigma(eps_w) H t.

With L / L_w = 10 > 1 + e (the steepest softening slope of the tension set is -E/e) the
curve snaps back: U falls from 10 µm at the peak to 5.7 µm and rises again. Controlled on
the band's elongation, the band's strain is imposed directly, so the damage loop converges
in two sweeps and the only errors are the secant tolerance (1e-9 of the final value) and
LU round-off: measured 1.1e-9 relative on U and 2.4e-9 on F. Controlled on the largest
strain (or its increments) the damage loop's tolerance shows: 7e-6 (5e-6) on U with the
default 1e-6, 1.5e-10 (3e-10) with 1e-10, which these tests use; the tolerance 1e-6 leaves
room for other MPI partitions.
"""

import math
import tomllib

import numpy as np
import pytest
from conftest import stderr_once

from mpi4py import MPI

from contactdamage import cli, mazars
from contactdamage.geometry import build_mesh
from contactdamage.problem import DamageProblem
from contactdamage.run import run_scene
from contactdamage.scene import SceneError, load_scene, resolved_table, scene_from_dict, to_toml

L, H, LW, T = 0.1, 0.01, 0.01, 0.01
A = 0.5 * (L - LW)  # the band is [A, A + LW]


def write_weak_bar(path) -> None:
    """Structured quadrilateral mesh of the bar: bodies ``weak`` (first) and ``strong``."""
    import gmsh

    gmsh.initialize(["-noenv"], readConfigFiles=False)
    gmsh.option.setNumber("General.Terminal", 0)
    occ = gmsh.model.occ
    pieces = [occ.addRectangle(x, 0, 0, w, H) for x, w in ((0, A), (A, LW), (A + LW, A))]
    occ.fragment([(2, pieces[0])], [(2, t) for t in pieces[1:]])
    occ.synchronize()
    surfaces = [t for _, t in gmsh.model.getEntities(2)]
    weak = [t for t in surfaces if abs(occ.getCenterOfMass(2, t)[0] - 0.5 * L) < 1e-9]
    ends = {name: [t for _, t in gmsh.model.getEntities(1)
                   if abs(occ.getCenterOfMass(1, t)[0] - x) < 1e-9]
            for name, x in (("left", 0.0), ("right", L))}
    for tag, (dim, name, tags) in enumerate(
            [(2, "weak", weak), (2, "strong", [t for t in surfaces if t not in weak]),
             (1, "left", ends["left"]), (1, "right", ends["right"])]):
        gmsh.model.addPhysicalGroup(dim, tags, tag + 1)
        gmsh.model.setPhysicalName(dim, tag + 1, name)
    for _, c in gmsh.model.getEntities(1):
        xmin, _, _, xmax, _, _ = gmsh.model.getBoundingBox(1, c)
        n = 1 if xmax - xmin < 1.01 * LW else 9
        gmsh.model.mesh.setTransfiniteCurve(c, n + 1)
    for t in surfaces:
        gmsh.model.mesh.setTransfiniteSurface(t)
        gmsh.model.mesh.setRecombine(2, t)
    gmsh.model.mesh.generate(2)
    gmsh.write(str(path))
    gmsh.finalize()


@pytest.fixture
def weak_bar(shared_tmp):
    path = shared_tmp / "weak_bar.msh"
    if MPI.COMM_WORLD.rank == 0:
        write_weak_bar(path)
    MPI.COMM_WORLD.barrier()
    return path


def weak_bar_scene(path, control: dict | None, steps: int = 25, value: float = 1e-5) -> dict:
    data = {
        "name": "weak_bar",
        "geometry": {"generator": "file", "path": str(path), "width": L, "height": H},
        "model": {"hypothesis": "plane_stress", "thickness": T},
        # The strong zone's threshold is never reached: its stress is at most the band's peak.
        "materials": {"weak": {"preset": "tension", "nu": 0.0},
                      "strong": {"preset": "tension", "nu": 0.0, "kappa0": 1.5e-4}},
        "supports": [{"group": "left", "fix": ["x"]}, {"point": [0.0, 0.0], "fix": ["y"]}],
        "loading": {"kind": "displacement", "group": "right", "component": "x",
                    "value": value, "steps": steps},
        # The damage loop to 1e-10: with a strain control only the point of the largest
        # strain is imposed and the others follow through the loop (1e-6 leaves ~5e-6 on U).
        "solver": {"damage_tolerance": 1e-10},
        "output": {"fields": False, "plots": False},
    }
    if control is not None:
        data["control"] = control
    return data


def closed_form(eps_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(U, F) of the weak-band bar at band strains eps_w, from the Mazars point law."""
    p = mazars.MazarsParameters(**{**mazars.TENSION.__dict__, "nu": 0.0})
    eps3 = np.zeros((len(eps_w), 3, 3))
    eps3[:, 0, 0] = eps_w
    D = mazars.update(eps3, mazars.MazarsState.initial(len(eps_w), p), p).D
    sigma = (1 - D) * p.E * eps_w
    return eps_w * LW + sigma / p.E * (L - LW), sigma * H * T


def history(folder):
    return np.genfromtxt(folder / "history.csv", delimiter=",", names=True)


OPENING = {"kind": "opening", "points": [[A, 0.0], [A + LW, 0.0]], "component": "x",
           "value": 5e-6, "steps": 25}


@pytest.mark.parametrize("control", [
    OPENING,
    # The band's strain itself, and its increments: the same path, other control measures.
    {"kind": "strain", "value": 5e-4, "steps": 25},
    {"kind": "strain_increment", "value": 5e-4, "steps": 25},
])
def test_weak_bar_follows_the_snap_back_exactly(shared_tmp, weak_bar, control):
    scene = scene_from_dict(weak_bar_scene(weak_bar, control))
    summary = run_scene(scene, shared_tmp / "ctl", quiet=True)
    assert summary["converged"], summary["reason"]
    rows = history(shared_tmp / "ctl")
    eps_w = rows["control"] / (LW if control["kind"] == "opening" else 1.0)
    assert eps_w[-1] == pytest.approx(5e-4, rel=1e-9)
    U, F = closed_form(eps_w)
    assert np.max(np.abs(rows["displacement"] - U)) < 1e-6 * np.max(U)
    assert np.max(np.abs(rows["force"] - F)) < 1e-6 * np.max(F)
    # The path went through the snap-back: the load point moved back by over 40 %.
    peak = int(np.argmax(rows["force"]))
    assert rows["displacement"][peak:].min() < 0.6 * rows["displacement"][peak]
    assert rows["load_factor"][peak:].min() < 0.6 * rows["load_factor"][peak]
    assert rows["force"][-1] < 0.1 * rows["force"][peak]


def test_weak_bar_under_displacement_control_jumps(shared_tmp, weak_bar):
    """The same bar pulled to twice its peak displacement: no step lands on the softening
    branch, the staggered loop jumps from the peak to the broken bar (D = D_max) in one
    step. It "converges", but to a state the closed form never passes through on the way."""
    summary = run_scene(scene_from_dict(weak_bar_scene(weak_bar, None, value=2e-5)),
                        shared_tmp / "disp", quiet=True)
    rows = history(shared_tmp / "disp")
    forces = rows["force"] / summary["peak_force"]
    peak = int(np.argmax(forces))
    assert np.all(forces[peak + 1:] < 0.05)  # one step from the peak to below 5 % of it
    assert rows["D_max"][peak + 1] == pytest.approx(0.9999)
    assert "control" not in rows.dtype.names


def notched_bar(extra: list[str]):
    return load_scene("notched_bar", [
        'model.regularisation="local"', "geometry.mesh_size=0.01", "loading.value=2.4e-5",
        "loading.steps=24", "output.fields=false", "output.plots=false", *extra])


def test_notched_bar_local_past_the_snap_back(shared_tmp):
    """Local model, h = l_c / 2. Displacement control with the staggered loop loses the path
    at the peak (measured
    serially: 3912 N at 12 µm, then 178 N at 13 µm, one step later; under mpirun -n 2 it
    may stop there instead, or stop after the jump, as in docs/nonlocal.md); control on
    the largest strain increment follows it continuously: the load factor falls from 0.460
    to 0.323, the load point moves back from 11.0 to 7.7 µm, and the force falls to 30 % of
    its peak (where the run stops, control.min_load_fraction) with no step dropping it by
    more than 6 %."""
    rows_disp = run_scene(notched_bar(['solver.scheme="staggered"', "solver.max_step_cuts=2"]),
                          shared_tmp / "disp", quiet=True)
    disp = history(shared_tmp / "disp")
    # It loses the path: it stops at the peak, or jumps past the softening branch in one
    # step (and may stop after the jump), depending on round-off (serially it jumps, under
    # mpirun -n 2 it may stop).
    forces = disp["force"] / rows_disp["peak_force"]
    jumped = len(forces) > 1 and -np.min(np.diff(forces)) > 0.5
    assert jumped or not rows_disp["converged"]

    # Up to 8 cuts in a row: serially no step needs more than 4 (the path is the same with
    # either), but under mpirun -n 2 the parallel round-off, which changes from run to run,
    # has twice left one step past the snap-back (control 1.75e-3) unsettled after 4 cuts
    # ("the damage loop stopped contracting"), in 2 of about 10 fresh-clone CI runs.
    scene = notched_bar(['control.kind="strain_increment"', "control.value=4e-3",
                         "control.steps=80", "control.min_load_fraction=0.2",
                         "solver.max_step_cuts=8"])
    summary = run_scene(scene, shared_tmp / "ctl", quiet=True)
    assert summary["converged"], summary["reason"]
    assert "force fell below 20 %" in summary["reason"]
    rows = history(shared_tmp / "ctl")
    peak = int(np.argmax(rows["force"]))
    assert rows["force"][-1] < 0.2 * summary["peak_force"]
    assert -np.min(np.diff(rows["force"])) < 0.15 * summary["peak_force"]
    assert rows["displacement"][peak:].min() < 0.9 * rows["displacement"][peak]
    assert rows["load_factor"][peak:].min() < 0.85 * rows["load_factor"][peak]
    assert summary["peak_force"] == pytest.approx(rows_disp["peak_force"], rel=0.05)


def test_control_round_trips_through_the_resolved_scene(weak_bar):
    scene = scene_from_dict(weak_bar_scene(weak_bar, OPENING))
    again = scene_from_dict(tomllib.loads(to_toml(resolved_table(scene))))
    assert again.control == scene.control
    assert scene_from_dict(weak_bar_scene(weak_bar, None)).control is None


def test_control_points_must_be_vertices(weak_bar):
    bad = {**OPENING, "points": [[A, 0.0], [A + 0.3 * LW, 0.0]]}
    scene = scene_from_dict(weak_bar_scene(weak_bar, bad))
    mesh_data = build_mesh(scene.geometry, MPI.COMM_WORLD)
    with pytest.raises(SceneError, match=r"^control\.points\[1\]: no mesh vertex at"):
        DamageProblem(scene, mesh_data)


BAD = [
    ({"kind": "arc_length"}, "control.kind: must be one of opening, strain"),
    ({"points": [[0.0, 0.0]]}, "control.points: expected two points"),
    ({"points": [[0.0, 0.0], [1.0]]}, "control.points[1]: expected 2 coordinates"),
    ({"points": [0.0, 1.0]}, "control.points: expected a list of points"),
    ({"points": [[0.0, 0.0], [0.0, 0.0]]}, "control.points: the two points must differ"),
    ({"component": "z"}, "control.component: must be one of x, y"),
    ({"value": 0.0}, "control.value: must be non-zero"),
    ({"kind": "strain", "value": -1e-3}, "control.value: must be > 0"),
    ({"steps": 0}, "control.steps: must be >= 1"),
    ({"min_load_fraction": 1.0}, "control.min_load_fraction: must be in [0, 1)"),
    ({"tolerance": 0.0}, "control.tolerance: must be > 0"),
    ({"speed": 1.0}, "control.speed: unknown key"),
]


@pytest.mark.parametrize("change, expected", BAD)
def test_bad_control_is_one_line_error(tmp_path, capsys, change, expected):
    table = {"kind": "opening", "points": [[0.0, 0.0], [1.0, 0.0]], "value": 1e-5, **change}
    text = to_toml({"control": table})
    path = tmp_path / "scene.toml"
    path.write_text(load_text() + "\n" + text + "\n")
    assert cli.main(["check", str(path)]) == cli.EXIT_BAD_INPUT
    err = stderr_once(capsys).strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"error: {expected}"), err


@pytest.mark.parametrize("override, expected", [
    ("loading.ramp_to=0.5", "control: needs loading.ramp_to = 1"),
    ('solver.scheme="newton"', "control: works with solver.scheme = 'staggered' only"),
])
def test_control_needs_a_following_load_and_the_staggered_scheme(tmp_path, capsys, override,
                                                                 expected):
    path = tmp_path / "scene.toml"
    path.write_text(load_text() + '\n[control]\nkind = "strain"\nvalue = 1e-3\n')
    assert cli.main(["check", str(path), "--set", override]) == cli.EXIT_BAD_INPUT
    err = stderr_once(capsys).strip()
    assert err.startswith(f"error: {expected}"), err
    assert len(err.splitlines()) == 1, err
    assert cli.main(["check", str(path)]) == 0


def load_text() -> str:
    """A small valid scene (block in tension) to add a [control] section to."""
    return """
name = "t"
[geometry]
generator = "block"
mesh_size = 0.5
[materials.block]
preset = "tension"
[[supports]]
group = "bottom"
fix = ["y"]
[[supports]]
point = [0.0, 0.0]
fix = ["x"]
[loading]
kind = "displacement"
value = 1e-4
steps = 2
"""


def test_closed_form_has_a_snap_back():
    """The test bar's geometry is past the snap-back limit L / L_w = 1 + e."""
    assert L / LW > 1 + math.e
    U, _ = closed_form(np.linspace(1e-4, 5e-4, 401))
    assert np.min(np.diff(U)) < 0


def test_control_with_contact_matches_the_load_controlled_state(shared_tmp):
    """Hertz cylinder on a rigid plane (Nitsche), elastic and frictionless, so the state
    depends on the load factor only. Controlled on the cylinder's approach u_y(0, R) -
    u_y(0, 0), the secant on λ wraps a nonlinear contact solve. Pressing the cylinder
    with the load factor the control found must give the same state: measured 6e-16
    relative on the mean displacement of the top (tolerance 1e-8 for the SNES tolerance
    and other partitions). The approach is not linear in λ here (0.0153, 0.0322, 0.0511,
    0.0702 for equal steps) because the contact width grows."""
    coarse = ["geometry.mesh_size=0.02", "geometry.fine_size=5e-4", "output.fields=false",
              "output.plots=false"]
    scene = load_scene("hertz", coarse + [
        'control.kind="opening"', "control.points=[[0.0, 0.0], [0.0, 0.1]]",
        'control.component="y"', "control.value=-4e-5", "control.steps=4"])
    summary = run_scene(scene, shared_tmp / "ctl", quiet=True)
    assert summary["converged"], summary["reason"]
    assert summary["control"] == pytest.approx(-4e-5, rel=1e-9)
    rows = history(shared_tmp / "ctl")
    lam = rows["load_factor"][-1]
    plain = load_scene("hertz", coarse + [f"loading.value={float(30e6 * lam)!r}",
                                          "loading.steps=4"])
    run_scene(plain, shared_tmp / "plain", quiet=True)
    ref = history(shared_tmp / "plain")
    assert rows["displacement"][-1] == pytest.approx(ref["displacement"][-1], rel=1e-8)
    assert rows["force"][-1] == pytest.approx(ref["force"][-1], rel=1e-12)


def test_displacement_control_stops_at_the_snap_back_instead_of_stalling(shared_tmp):
    """Newton on the local notched bar at its snap-back (12.4 µm): cut steps change nothing,
    "converge" without iterating, and the step grows and is cut again; without a floor on
    the increment the run went round for hours (9000+ steps at the same load factor). It
    must stop there, saying why, after a bounded number of steps."""
    summary = run_scene(notched_bar(['solver.scheme="newton"', "solver.damage_tolerance=1e-5",
                                     "loading.steps=48", 'solver.path="load"']),
                        shared_tmp / "newton", quiet=True)
    assert not summary["converged"]
    assert summary["steps"] < 100
    assert "snap-back" in summary["reason"]
    assert summary["load_factor"] == pytest.approx(0.515, abs=0.01)  # 12.4 µm of 24 µm
