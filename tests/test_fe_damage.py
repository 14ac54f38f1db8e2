"""The finite-element damage solver against closed forms.

Every scene here is homogeneous (rollers on the base, one corner held horizontally, the top
pulled or pressed), so linear elements represent the exact solution and the only error is
rounding: tolerances of 1e-8 relative leave room for the LU solves and the staggered loop's
damage tolerance (1e-12 here, so its effect on the stress is ~1e-12 relative).
"""

import json
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import SUBPROCESS_ENV

from mpi4py import MPI

from contactdamage.geometry import build_mesh
from contactdamage.problem import DamageProblem
from contactdamage.run import run_scene
from contactdamage.scene import load_scene
from contactdamage.stepping import run_steps
from contactdamage.studies import block


def uniaxial_stress_closed_form(strain: np.ndarray, p, tension: bool) -> np.ndarray:
    """σ_yy of a plane-stress bar under uniaxial stress, written from Mazars' formulas.

    Tension: ε̃ = ε (lateral strains are contractions), α_t = 1, D = D_t(ε̃).
    Compression: ε_xx = ε_zz = -ν ε > 0, so ε̃ = √2 ν |ε|, α_c = 1, D = D_c(ε̃).
    D is clipped to [0, D_max] and, the loading being monotonic, never has to be held.
    """
    if tension:
        kappa, A, B = strain, p.A_t, p.B_t
    else:
        kappa, A, B = math.sqrt(2) * p.nu * np.abs(strain), p.A_c, p.B_c
    kappa = np.maximum(kappa, p.kappa0)
    d = 1 - p.kappa0 * (1 - A) / kappa - A * np.exp(-B * (kappa - p.kappa0))
    d = np.where(kappa > p.kappa0, np.clip(d, 0.0, p.D_max), 0.0)
    return (1 - d) * p.E * strain


@pytest.mark.parametrize("name, cell, final, regularisation, scheme", [
    ("block_tension", "triangle", 3.0e-4, "local", "staggered"),
    ("block_compression", "triangle", -3.0e-3, "local", "staggered"),
    ("block_compression", "quadrilateral", -3.0e-3, "local", "staggered"),
    # A nonlocal average of a uniform field is the field itself (both operators reproduce
    # constants exactly), so the nonlocal models must give the same closed form.
    ("block_tension", "triangle", 3.0e-4, "gradient", "staggered"),
    ("block_compression", "quadrilateral", -3.0e-3, "integral", "staggered"),
    # Newton with the damage tangent instead of the staggered loop.
    ("block_tension", "quadrilateral", 3.0e-4, "local", "newton"),
    ("block_compression", "triangle", -3.0e-3, "local", "newton"),
])
def test_homogeneous_block_follows_point_law(shared_tmp, name, cell, final, regularisation,
                                             scheme):
    steps = 15
    scene = load_scene(name, [f'model.regularisation="{regularisation}"', "model.length=0.3",
                              f'solver.scheme="{scheme}"',
                              f"geometry.cell={cell!r}".replace("'", '"'),
                              "geometry.mesh_size=0.25", f"loading.value={final}",
                              f"loading.steps={steps}", "solver.damage_tolerance=1e-12",
                              "solver.residual_tolerance=1e-10", "output.fields=false",
                              "output.plots=false"])
    summary = run_scene(scene, shared_tmp / "out", quiet=True)
    assert summary["converged"]
    rows = np.genfromtxt(shared_tmp / "out" / "history.csv", delimiter=",", names=True)
    strain = rows["displacement"] / scene.geometry.height
    stress = rows["force"] / (scene.geometry.width * scene.model.thickness)
    expected = uniaxial_stress_closed_form(strain, scene.materials["block"], "tension" in name)
    np.testing.assert_allclose(stress, expected, rtol=1e-8)
    assert len(rows) == steps  # no step was cut: the homogeneous case converges at once
    assert summary["D_max"] > 0.3  # the range covers real softening, not just elasticity


def _implex_block(folder, name: str, final: float, steps: int) -> tuple[np.ndarray, ...]:
    """The homogeneous block under IMPL-EX with uniform steps (no lag tolerance): strain,
    stress, and the committed damage of each step."""
    scene = load_scene(name, ['model.regularisation="local"', 'solver.scheme="implex"',
                              "solver.implex_tolerance=1e3", "geometry.mesh_size=0.25",
                              f"loading.value={final}", f"loading.steps={steps}",
                              "solver.residual_tolerance=1e-10", "output.fields=false",
                              "output.plots=false"])
    summary = run_scene(scene, folder, quiet=True)
    assert summary["converged"] and summary["step_cuts"] == 0
    rows = np.genfromtxt(folder / "history.csv", delimiter=",", names=True)
    strain = rows["displacement"] / scene.geometry.height
    stress = rows["force"] / (scene.geometry.width * scene.model.thickness)
    return scene.materials["block"], strain, stress, rows["D_max"]


@pytest.mark.parametrize("name, final", [("block_tension", 3.0e-4),
                                         ("block_compression", -3.0e-3)])
def test_implex_extrapolates_the_point_law(shared_tmp, name, final):
    """IMPL-EX on the homogeneous block, in closed form: each step is in equilibrium with
    the damage carried on linearly from the two steps before, D~ = clip(2 D_n - D_(n-1),
    D_n, D_max) (D~ = D_0 = 0 for the first step), and its committed damage is the point
    law's at its strain. Both to rounding (1e-8). Its stress error against the implicit
    law is the lag of the extrapolation: first order where damage starts inside a step,
    so 4x the steps must cut it to below 1/2 (measured: 22 % to 5.1 % of the peak stress in
    tension, 4.5 % to 0.55 % in compression; the closed form of the scheme above already
    fixes every value)."""
    errors = []
    for steps in (15, 60):
        p, strain, stress, damage = _implex_block(shared_tmp / f"implex{steps}", name, final,
                                                  steps)
        law = uniaxial_stress_closed_form(strain, p, "tension" in name)
        D_law = 1 - law / (p.E * strain)
        np.testing.assert_allclose(damage, D_law, rtol=1e-8, atol=1e-12)
        D_n = np.concatenate([[0.0], D_law[:-1]])
        D_before = np.concatenate([[0.0, 0.0], D_law[:-2]])
        extrapolated = np.clip(2 * D_n - D_before, D_n, p.D_max)
        np.testing.assert_allclose(stress, (1 - extrapolated) * p.E * strain, rtol=1e-8)
        assert damage[-1] > 0.3  # the range covers real softening
        errors.append(np.max(np.abs(stress - law)) / np.max(np.abs(law)))
    assert errors[1] < 0.5 * errors[0], errors


def test_compression_peak_is_three_times_threshold(shared_tmp):
    """Thesis VI-1.1-b: the compressive peak is about 3x the threshold stress, at about -2e-3."""
    scene = load_scene("block_compression", ["geometry.mesh_size=0.5", "loading.steps=80",
                                             "output.fields=false", "output.plots=false"])
    summary = run_scene(scene, shared_tmp / "out", quiet=True)
    rows = np.genfromtxt(shared_tmp / "out" / "history.csv", delimiter=",", names=True)
    threshold = block.damage_threshold(scene.materials["block"], tension=False)
    ratio = summary["peak_force"] / scene.geometry.width / threshold
    peak_strain = rows["displacement"][np.argmax(np.abs(rows["force"]))] / scene.geometry.height
    # The closed-form peak is 2.878x at -1.86e-3 (tests/test_mazars.py); the 80-step grid
    # (5e-5 in strain) samples it to within 1e-3 relative.
    assert ratio == pytest.approx(2.878, rel=2e-3)
    assert peak_strain == pytest.approx(-1.86e-3, abs=5e-5)


@pytest.mark.parametrize("hypothesis, degree, cell", [
    ("plane_stress", 1, "triangle"), ("plane_strain", 1, "triangle"),
    ("plane_stress", 2, "triangle"), ("plane_strain", 1, "quadrilateral"),
])
def test_elastic_patch_test_is_exact(hypothesis, degree, cell):
    """A uniform pressure on an unstructured mesh: the exact field is linear, so every nodal
    displacement must be exact to rounding (1e-10 relative to the largest displacement)."""
    pressure = 1e5  # far below the damage threshold
    scene = load_scene("block_compression", [
        f'model.hypothesis="{hypothesis}"', f"model.degree={degree}", f'geometry.cell="{cell}"',
        "geometry.mesh_size=0.3", 'loading.kind="pressure"', f"loading.value={pressure}",
        "loading.steps=1", "output.fields=false", "output.plots=false"])
    p = scene.materials["block"]
    problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD))
    result = run_steps(problem, lambda record: None, log=lambda line: None)
    assert result.converged
    if hypothesis == "plane_stress":
        eps_yy, eps_xx = -pressure / p.E, p.nu * pressure / p.E
    else:
        eps_yy = -(1 - p.nu**2) * pressure / p.E
        eps_xx = p.nu * (1 + p.nu) * pressure / p.E
    x = problem.V.tabulate_dof_coordinates()
    exact = np.column_stack([eps_xx * x[:, 0], eps_yy * x[:, 1]]).ravel()
    u = problem.u.x.array
    np.testing.assert_allclose(u, exact, rtol=0, atol=1e-10 * abs(eps_yy))
    assert float(np.max(problem.state.committed.D)) == 0.0


def _check_failed_run(out, reason: str, expected_rows: int) -> None:
    """Exit 3 left a summary with the reason, and history and XDMF hold the converged steps."""
    MPI.COMM_WORLD.barrier()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"] is False
    assert reason in summary["reason"]
    rows = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    assert len(rows) == summary["steps"] == expected_rows
    # The XDMF time series holds exactly the converged steps (and the initial state, time 0)
    # and is valid XML.
    root = ET.parse(out / "fields.xdmf").getroot()
    assert root.findall(".//Grid[@GridType='Collection']"), "no time series"
    assert len({t.get("Value") for t in root.iter("Time")}) == expected_rows + 1
    loads = [float(i.get("Value")) for i in root.iter("Information")
             if i.get("Name") == "load_factor"]
    np.testing.assert_allclose(loads[1:], rows["load_factor"], rtol=1e-15)


def test_forced_failure_staggered(shared_tmp):
    """One staggered iteration is not enough once damage grows: the run must stop cleanly."""
    from contactdamage import cli

    out = shared_tmp / "fail"
    code = cli.main(["run", "block_compression", "--out", str(out), "--quiet",
                     "--set", "solver.max_staggered_iterations=1",
                     "--set", "solver.max_step_cuts=0",
                     "--set", "geometry.mesh_size=0.5", "--set", "output.plots=false"])
    assert code == cli.EXIT_NOT_CONVERGED
    # Steps without damage growth converge in one iteration; the first step where the
    # closed-form D becomes positive is the one that fails (D_c < 0 just above κ0 is clipped,
    # so that is a few steps after the threshold).
    scene = load_scene("block_compression")
    strains = scene.loading.value / scene.loading.steps * np.arange(1, scene.loading.steps + 1)
    elastic = uniaxial_stress_closed_form(strains, scene.materials["block"], False) \
        == scene.materials["block"].E * strains
    expected_rows = int(np.argmin(elastic))
    assert expected_rows >= 3
    _check_failed_run(out, "did not reach the damage tolerance", expected_rows)


def test_a_stalled_accelerated_loop_falls_back_on_the_plain_loop(shared_tmp):
    """Where Anderson stops (here made to, by an iteration limit of 2 through its PETSc
    prefix), the step's damage loop starts again from the step's start as the plain loop:
    the run is the plain loop's, step for step, with Anderson's sweeps added to the count
    of the steps it could not settle."""
    from petsc4py import PETSc

    # The local notched bar's first two damaging steps (steps 8 and 9) take the plain loop
    # 34 and 53 sweeps.
    common = ['model.regularisation="local"', 'solver.scheme="staggered"', "solver.max_steps=9",
              "output.fields=false", "output.plots=false"]
    runs = {}
    opts = PETSc.Options()
    for name, extra in (("plain", ['solver.damage_acceleration="none"']),
                        ("fallback", [])):
        if name == "fallback":
            opts["cd_damage_snes_max_it"] = 2
        try:
            summary = run_scene(load_scene("notched_bar", [*common, *extra]),
                                shared_tmp / name, quiet=True)
        finally:
            opts.delValue("cd_damage_snes_max_it")
        assert "step budget" in summary["reason"]
        runs[name] = np.genfromtxt(shared_tmp / name / "history.csv", delimiter=",",
                                   names=True)
    plain, fallback = runs["plain"], runs["fallback"]
    for column in ("load_factor", "force", "D_max"):
        np.testing.assert_allclose(fallback[column], plain[column], rtol=1e-12)
    settled = plain["staggered_iterations"] > 3  # more than Anderson's 2 iterations give
    assert settled.sum() == 2 and fallback["D_max"][-1] > 0.2
    # Anderson's limit stops it after its first evaluation and 2 iterations: 3 sweeps.
    np.testing.assert_array_equal(fallback["staggered_iterations"][settled],
                                  plain["staggered_iterations"][settled] + 3)
    np.testing.assert_array_equal(fallback["staggered_iterations"][~settled], 1)


def test_forced_failure_newton(shared_tmp):
    """One Newton iteration is not enough once damage grows in the clamped block (its
    elastic steps need one): the run stops at the first step that damages, which a normal
    run of the same scene tells."""
    from contactdamage import cli

    common = ["run", "block_compression", "--quiet", "--set", 'solver.scheme="newton"',
              "--set", 'supports.0.fix=["x", "y"]', "--set", "loading.value=-1e-3",
              "--set", "loading.steps=10", "--set", "geometry.mesh_size=0.5",
              "--set", "output.plots=false"]
    assert cli.main(common + ["--out", str(shared_tmp / "ok")]) == 0
    MPI.COMM_WORLD.barrier()
    normal = np.genfromtxt(shared_tmp / "ok" / "history.csv", delimiter=",", names=True)
    expected_rows = int(np.argmax(normal["D_max"] > 0))
    assert expected_rows >= 1
    code = cli.main(common + ["--out", str(shared_tmp / "fail"), "--set", "solver.snes_max_it=1",
                              "--set", "solver.max_step_cuts=0"])
    assert code == cli.EXIT_NOT_CONVERGED
    _check_failed_run(shared_tmp / "fail", "displacement Newton failed", expected_rows)


def _run_serial_and_parallel(tmp_path, args: list[str]):
    """Run the CLI serially and under mpirun -n 2; return both histories."""
    import subprocess
    import sys

    args = ["-m", "contactdamage", "run", *args, "--quiet", "--set", "output.plots=false"]
    serial = subprocess.run([sys.executable, *args, "--out", str(tmp_path / "s")],
                            env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=600)
    assert serial.returncode == 0, serial.stderr
    parallel = subprocess.run(["mpirun", "-n", "2", sys.executable, *args,
                               "--out", str(tmp_path / "p")], env=SUBPROCESS_ENV,
                              capture_output=True, text=True, timeout=600)
    assert parallel.returncode == 0, parallel.stderr
    assert json.loads((tmp_path / "p" / "summary.json").read_text())["mpi_size"] == 2
    return (np.genfromtxt(tmp_path / "s" / "history.csv", delimiter=",", names=True),
            np.genfromtxt(tmp_path / "p" / "history.csv", delimiter=",", names=True))


@pytest.mark.serial
@pytest.mark.parametrize("regularisation", ["gradient", "integral"])
def test_parallel_nonlocal_gives_serial_history(tmp_path, regularisation):
    """The notched bar up to the peak, nonlocal: 2 ranks reproduce the serial history.

    Tolerance 1e-7 relative: the staggered loop stops at a damage change of 1e-10, the
    operators agree across partitions to 1e-12 (tests/test_nonlocal.py), and LU solves on
    different orderings differ by rounding only.
    """
    s, p = _run_serial_and_parallel(tmp_path, [
        "notched_bar", "--set", f'model.regularisation="{regularisation}"',
        "--set", "geometry.mesh_size=0.01", "--set", "loading.value=2.2e-5",
        "--set", "loading.steps=11", "--set", "solver.damage_tolerance=1e-10",
        "--set", 'solver.scheme="staggered"',
        "--set", "solver.residual_tolerance=1e-9"])
    assert len(s) == len(p) == 11
    np.testing.assert_allclose(p["force"], s["force"], rtol=1e-7)
    np.testing.assert_allclose(p["D_max"], s["D_max"], rtol=1e-7, atol=1e-10)
    assert s["D_max"][-1] > 0.1  # damage did develop


@pytest.mark.serial
def test_parallel_run_gives_serial_history(tmp_path):
    """mpirun -n 2 reproduces the serial reaction history to 1e-8 relative.

    The scene is clamped at the base (non-homogeneous damage) and stops before the peak,
    where the solution is unique (a 12th step, to 1.2 mm, is at the peak: there the staggered
    loop stalls on Debian 13's mesh); the staggered tolerance 1e-10 keeps the loop's own
    error far below 1e-8.
    """
    s, p = _run_serial_and_parallel(tmp_path, [
        "block_compression", "--set", 'supports.0.fix=["x", "y"]',
        "--set", "loading.value=-1.1e-3", "--set", "loading.steps=11",
        "--set", "solver.damage_tolerance=1e-10", "--set", "solver.residual_tolerance=1e-9"])
    assert len(s) == len(p) == 11
    np.testing.assert_allclose(p["force"], s["force"], rtol=1e-8)
    np.testing.assert_allclose(p["D_max"], s["D_max"], rtol=1e-8, atol=1e-12)
    assert s["D_max"][-1] > 0.05  # damage did develop


@pytest.mark.serial
def test_xdmf_time_series_is_complete(shared_tmp):
    """fields.xdmf holds one temporal collection (as ParaView and meshio read it) with one grid
    per converged step and the initial state; each grid carries every field, whose HDF5
    dataset exists with the announced size."""
    import h5py

    scene = load_scene("block_tension", ["geometry.mesh_size=0.5", "loading.steps=3",
                                         "output.plots=false"])
    summary = run_scene(scene, shared_tmp / "x", quiet=True)
    root = ET.parse(shared_tmp / "x" / "fields.xdmf").getroot()
    collections = [g for g in root.iter("Grid") if g.get("CollectionType") == "Temporal"]
    assert len(collections) == 1
    grids = collections[0].findall("Grid")
    assert [float(g.find("Time").get("Value")) for g in grids] == [0, 1, 2, 3]
    loads = [float(g.find("Information[@Name='load_factor']").get("Value")) for g in grids]
    assert loads == pytest.approx([0, 1 / 3, 2 / 3, 1.0])
    expected = {"displacement", "D", "D_t", "D_c", "equivalent_strain", "sigma_xx", "sigma_yy",
                "sigma_xy", "sigma_zz", "sigma_1", "sigma_2", "sigma_3", "von_mises"}

    def dataset(item) -> np.ndarray:
        """The array an XDMF DataItem names (``file:/path``, relative to the XML)."""
        file, path = item.text.split(":", 1)
        with h5py.File(shared_tmp / "x" / file, "r") as h5:
            return h5[path][()]

    for grid in grids:
        attributes = {a.get("Name"): a for a in grid.findall("Attribute")}
        assert set(attributes) == expected
        for name, attribute in attributes.items():
            item = attribute.find("DataItem")
            rows = int(item.get("Dimensions").split()[0])
            data = dataset(item)
            assert data.shape[0] == rows and data.dtype == np.float64
            if name == "displacement":
                assert rows == summary["num_dofs"] // 2
                assert attribute.get("Center") == "Node"
            else:
                assert rows == summary["num_cells"]
                assert attribute.get("Center") == "Cell"
    # Uniform tension beyond the peak: every cell carries the same, non-zero damage.
    d = dataset(grids[-1].find("Attribute[@Name='D']/DataItem"))
    assert d.min() > 0.5 and np.ptp(d) < 1e-10


@pytest.mark.parametrize("scene_name, overrides", [
    ("block_compression_friction", []),  # rigid contact with friction: facet terms
    ("eccentric_blocks", ['model.regularisation="gradient"']),  # two bodies: a wider pattern
])
def test_the_kept_cell_jacobian_follows_the_damage(scene_name, overrides):
    """The bulk's Jacobian is kept while its coefficients are unchanged: with new damage it
    is assembled again (and with the old back again: one state is kept), with nothing
    changed it is not, and each time the Jacobian equals one assembled from the whole form
    (to rounding: the facet terms are summed apart)."""
    from petsc4py import PETSc

    import dolfinx.fem.petsc as fem_petsc

    from contactdamage import compat

    scene = load_scene(scene_name, overrides)
    problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))
    problem.set_load(0.3)
    A, b = problem.create_jacobian(), problem.create_residual()
    x = compat.petsc_vec(problem.u).copy()
    rng = np.random.default_rng(5 + MPI.COMM_WORLD.rank)
    x.array[:] = 1e-5 * rng.standard_normal(len(x.array))
    problem.assemble_residual(x, b)

    def whole_form():
        B = fem_petsc.create_matrix(problem.jacobian_form)
        fem_petsc.assemble_matrix(B, problem.jacobian_form, bcs=problem.bcs)
        B.assemble()
        if problem.pairing is not None:
            B = problem.pairing.create_matrix(B)  # the union pattern, the coupling added
        return B

    def difference():
        problem.assemble_jacobian(A)
        B = whole_form()
        B.axpy(-1.0, A, PETSc.Mat.Structure.DIFFERENT_NONZERO_PATTERN)
        return B.norm(PETSc.NormType.FROBENIUS) / A.norm(PETSc.NormType.FROBENIUS)

    kept = problem.cell_jacobian
    assert difference() < 1e-14
    first = kept.assemblies
    D0 = problem.D.x.array.copy()
    if MPI.COMM_WORLD.rank == 0:  # one rank's change: every rank assembles (collective)
        problem.D.x.array[:] = 0.5 * rng.random(len(D0))
    assert difference() < 1e-14
    assert kept.assemblies == first + 1
    problem.D.x.array[:] = D0
    assert difference() < 1e-14
    assert kept.assemblies == first + 2
    assert difference() < 1e-14
    assert kept.assemblies == first + 2  # nothing changed: kept
    problem.destroy()


def test_the_residual_lifts_the_dirichlet_values_only_where_they_are_not_met():
    """The residual's lifting ``A (g - x)`` is skipped where x meets the Dirichlet values
    (it is exactly zero there); where it does not, it is assembled. Checked against the
    residual assembled the way it was before: the whole lifting, always."""
    from petsc4py import PETSc

    import dolfinx.fem.petsc as fem_petsc

    from contactdamage import compat

    scene = load_scene("block_tension", ["geometry.mesh_size=0.25"])  # displacement loading
    problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))
    problem.set_load(0.5)
    b = problem.create_residual()
    x = compat.petsc_vec(problem.u).copy()
    rng = np.random.default_rng(7 + MPI.COMM_WORLD.rank)
    x.array[:] = 1e-5 * rng.standard_normal(len(x.array))
    x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)

    def always_lifted(x):
        ref = b.duplicate()
        ref.set(0.0)
        problem.assemble_residual(x, ref)  # x becomes u: the same state for both
        with ref.localForm() as local:
            local.set(0.0)
        fem_petsc.assemble_vector(ref, problem.residual_form)
        compat.apply_lifting(ref, [problem.jacobian_form], [problem.bcs], [x], -1.0)
        ref.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        compat.set_bc(ref, problem.bcs, x, -1.0)
        return ref

    for meets in (False, True):
        if meets:  # x takes the Dirichlet values
            compat.set_bc(x, problem.bcs)
            x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        assert problem._off_dirichlet(x, b) is not meets
        problem.assemble_residual(x, b)
        ref = always_lifted(x)
        ref.axpy(-1.0, b)
        assert ref.norm() == 0.0  # bit for bit, lifted or skipped
    problem.destroy()
