"""The kept factorisation (contactdamage.linear) against direct solves."""

import numpy as np
import pytest

from mpi4py import MPI

from petsc4py import PETSc

from contactdamage import linear
from contactdamage.scene import Solver, load_scene


def _laplacian(comm, n: int, shift: dict[int, float]) -> PETSc.Mat:
    """The 1D Dirichlet Laplacian (2 on the diagonal, -1 beside it) plus ``shift`` on the
    diagonal rows given: a change of rank len(shift)."""
    A = PETSc.Mat().createAIJ((n, n), nnz=3, comm=comm)
    start, end = A.getOwnershipRange()
    for i in range(start, end):
        A.setValue(i, i, 2.0 + shift.get(i, 0.0))
        if i > 0:
            A.setValue(i, i - 1, -1.0)
        if i < n - 1:
            A.setValue(i, i + 1, -1.0)
    A.assemble()
    return A


def _direct(A: PETSc.Mat, b: PETSc.Vec) -> PETSc.Vec:
    ksp = PETSc.KSP().create(A.getComm())
    ksp.setOperators(A)
    ksp.setType("preonly")
    ksp.getPC().setType("lu")
    ksp.getPC().setFactorSolverType("mumps")
    x = b.duplicate()
    ksp.solve(b, x)
    ksp.destroy()
    return x


class _Scene:
    """What linear.configure reads of a problem: its scene's solver settings and materials,
    and the linear solver they resolve to (one rank, no dofs: MUMPS for "auto")."""

    def __init__(self, solver: Solver, materials: dict | None = None):
        self.solver, self.materials = solver, materials or {}
        self.scene = self
        self.linear_solver = linear.solver_kind(self, 0, 1)


def test_auto_linear_solver_takes_amg_only_where_it_was_measured_to_win():
    """``linear_solver = "auto"``: BoomerAMG on 2 ranks or more from AMG_FROM_DOFS dofs where
    every body is elastic (benchmarks/results/scaling_amg.md), MUMPS elsewhere; a kind the
    scene names is kept."""
    elastic, damaging = load_scene("hertz"), load_scene("notched_bar")
    assert elastic.solver.linear_solver == "auto" == damaging.solver.linear_solver
    large = linear.AMG_FROM_DOFS
    assert linear.solver_kind(elastic, large, 2) == "amg"
    assert linear.solver_kind(elastic, large - 1, 2) == "mumps"
    assert linear.solver_kind(elastic, 10 * large, 1) == "mumps"
    assert linear.solver_kind(damaging, 10 * large, 4) == "mumps"
    for kind in ("mumps", "lu", "gamg", "amg"):
        named = load_scene("hertz", [f'solver.linear_solver="{kind}"'])
        assert linear.solver_kind(named, 10, 2) == kind


def _outer(comm, refactor_iterations: int, kept_rank: int = 0):
    ksp = PETSc.KSP().create(comm)
    context = linear.configure(ksp, "test_kept_", _Scene(Solver(
        refactor_iterations=refactor_iterations, kept_rank=kept_rank)))
    return ksp, context


@pytest.mark.parametrize("refactor_iterations", [0, 4])
def test_kept_factorisation_solves_as_a_direct_solve(refactor_iterations):
    """A rank-2 change of the operator: with a kept factorisation GMRES needs at most
    rank + 1 = 3 iterations and no new factorisation; the solution is the direct solve's
    to the GMRES tolerance (1e-8 of |b|, the operator's condition number ~ n^2 / 4 times
    that at most in x). With refactor_iterations = 0 every solve factorises."""
    comm = MPI.COMM_WORLD
    n = 200
    A = _laplacian(comm, n, {})
    b = A.createVecLeft()
    b.setArray(np.sin(np.arange(*b.getOwnershipRange()) * 0.1) + 1.0)
    ksp, context = _outer(comm, refactor_iterations)
    ksp.setOperators(A)
    x = b.duplicate()
    ksp.solve(b, x)
    assert context.counts.factorisations == 1
    # The same matrix object changed in place, as SNES changes its Jacobian.
    changed = _laplacian(comm, n, {50: 3.0, 120: -0.5})
    changed.copy(A)
    ksp.setOperators(A)
    ksp.solve(b, x)
    exact = _direct(changed, b)
    error = x.copy()
    error.axpy(-1.0, exact)
    assert error.norm() <= 1e-8 * (n * n / 4) * exact.norm()
    if refactor_iterations:
        assert context.counts.factorisations == 1
        assert 1 <= context.counts.kept_iterations <= 3
    else:
        assert context.counts.factorisations == 2
        assert context.counts.kept_iterations == 0
    assert context.counts.solves == 2
    for obj in (ksp, A, changed, b, x, exact, error):
        obj.destroy()


def test_kept_factorisation_gives_way_to_a_new_one():
    """An operator far from the factorised one (a full-rank change): GMRES fails within
    2 x refactor_iterations, the solve factorises and is exact, and the next solve
    factorises too (the back-off)."""
    comm = MPI.COMM_WORLD
    n = 200
    A = _laplacian(comm, n, {})
    b = A.createVecLeft()
    b.set(1.0)
    ksp, context = _outer(comm, 2)
    ksp.setOperators(A)
    x = b.duplicate()
    ksp.solve(b, x)
    far = _laplacian(comm, n, {i: 0.3 * (1 + i % 7) for i in range(n)})
    far.copy(A)
    ksp.setOperators(A)
    ksp.solve(b, x)
    assert context.counts.factorisations == 2
    assert context.counts.kept_iterations == 4  # the failed GMRES: 2 x 2 iterations
    exact = _direct(far, b)
    error = x.copy()
    error.axpy(-1.0, exact)
    assert error.norm() <= 1e-12 * exact.norm()
    ksp.solve(b, x)  # the back-off: a new factorisation although A is unchanged
    assert context.counts.factorisations == 3
    for obj in (ksp, A, far, b, x, exact, error):
        obj.destroy()


def _changed_in_place(A: PETSc.Mat, B: PETSc.Mat) -> None:
    """A's values become B's (the same pattern): SNES's Jacobian assembled anew."""
    B.copy(A, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)


def _error(x: PETSc.Vec, exact: PETSc.Vec) -> float:
    error = x.copy()
    error.axpy(-1.0, exact)
    value = error.norm() / exact.norm()
    error.destroy()
    return value


@pytest.mark.parametrize("dense_columns", [8, 0], ids=["dense", "sparse"])
def test_low_rank_update_solves_as_a_direct_solve(monkeypatch, dense_columns):
    """A change in the rows and columns of three dofs (two diagonal shifts and a
    nonsymmetric off-diagonal pair): the kept factorisation is updated, not renewed, and
    the solution is the direct solve's. The update accepts a residual of UPDATE_RTOL |b|,
    so the relative error is below cond(A) UPDATE_RTOL; this Laplacian's cond is 4/(pi/n)^2
    at most (1.6e4 at n = 200). The second change reuses the columns of the first. The
    columns come from a dense solve with b, or from a sparse one (more than DENSE_COLUMNS)."""
    monkeypatch.setattr(linear, "UPDATE_MIN_DOFS", 0)
    monkeypatch.setattr(linear, "DENSE_COLUMNS", dense_columns)
    comm = MPI.COMM_WORLD
    n = 200
    A = _laplacian(comm, n, {})
    b = A.createVecLeft()
    b.setArray(np.sin(np.arange(*b.getOwnershipRange()) * 0.1) + 1.0)
    ksp, context = _outer(comm, 0, kept_rank=10)
    ksp.setOperators(A)
    x = b.duplicate()
    ksp.solve(b, x)
    changed = _laplacian(comm, n, {50: 3.0, 120: -0.5})
    start, end = changed.getOwnershipRange()
    if start <= 50 < end:
        changed.setValue(50, 51, -2.5)  # in the pattern: -1 beside the diagonal
    changed.assemble()
    bound = linear.UPDATE_RTOL * 4 / (np.pi / n) ** 2
    for repeat in range(2):
        _changed_in_place(A, changed)
        ksp.setOperators(A)
        ksp.solve(b, x)
        exact = _direct(changed, b)
        assert _error(x, exact) <= bound
        exact.destroy()
        assert context.counts.factorisations == 1
        assert context.counts.updates == repeat + 1
        assert context.counts.update_columns == 3  # dofs 50, 51, 120, solved for once
    for obj in (ksp, A, changed, b, x):
        obj.destroy()


def test_low_rank_update_gives_way_to_a_factorisation(monkeypatch):
    """A change in more dofs than kept_rank: the solve factorises and is exact, and the next
    solve factorises without trying an update (the back-off), although A is unchanged."""
    monkeypatch.setattr(linear, "UPDATE_MIN_DOFS", 0)
    comm = MPI.COMM_WORLD
    n = 200
    A = _laplacian(comm, n, {})
    b = A.createVecLeft()
    b.set(1.0)
    ksp, context = _outer(comm, 0, kept_rank=10)
    ksp.setOperators(A)
    x = b.duplicate()
    ksp.solve(b, x)
    wide = _laplacian(comm, n, {i: 0.5 for i in range(0, n, 10)})  # 20 dofs
    _changed_in_place(A, wide)
    ksp.setOperators(A)
    ksp.solve(b, x)
    exact = _direct(wide, b)
    assert _error(x, exact) <= 1e-12
    assert (context.counts.factorisations, context.counts.updates) == (2, 0)
    ksp.solve(b, x)
    assert (context.counts.factorisations, context.counts.updates) == (3, 0)
    ksp.solve(b, x)  # the back-off spent: an update of an unchanged A, no column
    assert (context.counts.factorisations, context.counts.updates) == (3, 1)
    assert context.counts.update_columns == 0
    assert _error(x, exact) <= 1e-12
    for obj in (ksp, A, wide, b, x, exact):
        obj.destroy()


def test_small_systems_are_factorised(monkeypatch):
    """Below UPDATE_MIN_DOFS a factorisation is cheaper than an update's bookkeeping."""
    comm = MPI.COMM_WORLD
    A = _laplacian(comm, 200, {})
    b = A.createVecLeft()
    b.set(1.0)
    ksp, context = _outer(comm, 0, kept_rank=10)
    ksp.setOperators(A)
    x = b.duplicate()
    for _ in range(3):
        ksp.solve(b, x)
    assert (context.counts.factorisations, context.counts.updates) == (3, 0)
    for obj in (ksp, A, b, x):
        obj.destroy()


def test_updates_are_on_by_default_for_elastic_bodies_only():
    """kept_rank = -1, the default: AUTO_RANK where every body is elastic (Hertz), 0 where one
    can damage (the notched bar); a value the scene gives is kept."""
    assert linear.kept_rank(load_scene("hertz")) == linear.AUTO_RANK
    assert linear.kept_rank(load_scene("notched_bar")) == 0
    assert linear.kept_rank(load_scene("notched_bar", ["solver.kept_rank=200"])) == 200
    assert linear.kept_rank(load_scene("hertz", ["solver.kept_rank=0"])) == 0


def test_user_factorisation_options_reach_mumps():
    """-<prefix>mat_mumps_* reaches the factorisation, as it reached the direct solve before
    the context (here ICNTL(14), the workspace margin)."""
    opts = PETSc.Options()
    opts["test_mumps_mat_mumps_icntl_14"] = 77
    try:
        comm = MPI.COMM_WORLD
        A = _laplacian(comm, 50, {})
        b = A.createVecLeft()
        b.set(1.0)
        x = b.duplicate()
        ksp = PETSc.KSP().create(comm)
        context = linear.configure(ksp, "test_mumps_", _Scene(Solver(refactor_iterations=4)))
        ksp.setOperators(A)
        ksp.solve(b, x)
        assert context.pc.getFactorMatrix().getMumpsIcntl(14) == 77
        for obj in (ksp, A, b, x):
            obj.destroy()
    finally:
        opts.delValue("test_mumps_mat_mumps_icntl_14")


def test_user_ksp_type_is_left_alone():
    opts = PETSc.Options()
    opts["test_user_ksp_type"] = "gmres"
    try:
        ksp = PETSc.KSP().create(MPI.COMM_WORLD)
        assert linear.configure(ksp, "test_user_", _Scene(Solver(refactor_iterations=4))) is None
        assert linear.configure(ksp, "test_other_", _Scene(Solver(
            linear_solver="gamg", refactor_iterations=4))) is None
        ksp.destroy()
    finally:
        opts.delValue("test_user_ksp_type")


def test_run_with_kept_factorisations_equals_direct(tmp_path_factory):
    """The staggered loop of a damaging block with friction (Jacobians that change by the
    damage and the active set): keeping factorisations changes the path by far less than
    the solver's tolerances, and makes fewer factorisations than solves."""
    from contactdamage.run import run_scene
    from contactdamage.scene import load_scene

    comm = MPI.COMM_WORLD
    summaries = {}
    for r in (0, 4):
        scene = load_scene("block_compression_friction", [
            "geometry.mesh_size=0.05", "loading.steps=8", "loading.value=-1.0e-3",
            "solver.scheme=\"staggered\"",
            "solver.energy_tolerance=0.0", f"solver.refactor_iterations={r}",
            "output.fields=false", "output.plots=false"])
        out = comm.bcast(str(tmp_path_factory.mktemp(f"kept{r}")) if comm.rank == 0 else None)
        summaries[r] = run_scene(scene, out, comm, quiet=True)
        history = np.genfromtxt(f"{out}/history.csv", delimiter=",", names=True)
        summaries[r]["forces"] = history["force"]
    direct, kept = summaries[0], summaries[4]
    assert direct["converged"] and kept["converged"]
    assert direct["factorisations"] == direct["linear_solves"] > 0
    assert kept["factorisations"] < kept["linear_solves"]
    scale = np.abs(direct["forces"]).max()
    # Equilibrium is met to residual_tolerance = 1e-6 of the internal forces.
    assert np.abs(kept["forces"] - direct["forces"]).max() <= 1e-6 * scale
    assert kept["D_max"] == pytest.approx(direct["D_max"], abs=1e-6)


def test_run_with_low_rank_updates_equals_direct(tmp_path_factory):
    """Hertz at 1.3e4 dofs: an elastic cylinder, whose Jacobians change only where contact
    nodes enter or leave the active set. With solver.kept_rank the run factorises where many
    nodes enter at once (the first contact) and updates at the other solves, in the same
    Newton iterations, and its answer is the direct run's to Newton's tolerance (snes_rtol
    1e-10 of the first residual, so 1e-8 relative on the forces leaves a hundredfold margin
    for the conditioning)."""
    from contactdamage.run import run_scene

    comm = MPI.COMM_WORLD
    summaries = {}
    for rank in (0, -1):  # -1: the default, on for this elastic scene
        scene = load_scene("hertz", ["geometry.fine_size=1.25e-4", f"solver.kept_rank={rank}",
                                     "output.fields=false", "output.plots=false"])
        out = comm.bcast(str(tmp_path_factory.mktemp(f"rank{rank}")) if comm.rank == 0
                         else None)
        summaries[rank] = run_scene(scene, out, comm, quiet=True)
        summaries[rank]["forces"] = np.genfromtxt(f"{out}/history.csv", delimiter=",",
                                                  names=True)["force"]
    direct, updated = summaries[0], summaries[-1]
    assert direct["num_dofs"] > linear.UPDATE_MIN_DOFS
    assert direct["converged"] and updated["converged"]
    assert direct["factorisations"] == direct["linear_solves"] and direct["kept_updates"] == 0
    assert updated["snes_iterations"] == direct["snes_iterations"]
    assert updated["factorisations"] + updated["kept_updates"] == updated["linear_solves"]
    assert updated["factorisations"] <= updated["linear_solves"] // 4
    np.testing.assert_allclose(updated["forces"], direct["forces"], rtol=1e-8)
    for key in ("contact_force", "contact_width"):
        assert updated[key] == pytest.approx(direct[key], rel=1e-8)
