"""The linear solves of Newton: a direct factorisation, kept while it still serves.

A Newton iteration of a contact problem changes its Jacobian little: a few contact nodes
enter or leave the active set, a few points damage further. Factorising each Jacobian anew
costs, at 1e5 dofs on OpenBLAS, 7 to 8 GMRES iterations preconditioned by a factorisation
already made (benchmarks/results/newton_cost.md). With ``solver.refactor_iterations > 0``
the KSP here (:class:`KeptFactorisation`) keeps the last factorisation as the
preconditioner of GMRES on the new Jacobian: a low-rank change of rank r converges in about
r + 1 iterations. It factorises again when a solve took more than ``refactor_iterations``
iterations, or failed, and it solves with a fresh factorisation exactly as a direct solve
would (one application, no Krylov test). With ``refactor_iterations = 0`` (the default:
the staggered loop can stall on kept factorisations, docs/solver.md) every solve is that
direct one, and the context only counts.

With ``solver.kept_rank = r > 0`` a solve first tries an exact update of the kept
factorisation: where the new Jacobian J differs from the factorised F only in the rows and
columns of a few dofs S (contact nodes entering or leaving the active set, a frictional
node switching, points damaging further under a frozen-damage Newton), J = F + E M Eᵀ with
E the columns of the identity at S and M = (J − F)[S, S], and Woodbury's identity solves
J x = b with one re-solve and |S| columns F⁻¹ E, each computed once per factorisation
(:class:`LowRankUpdate`). It checks its own residual, and factorises afresh when |S| passes
r or the update's residual is not at round-off.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from petsc4py import PETSc

# GMRES on the kept factorisation stops at this relative (true, right-preconditioned)
# residual, or at REFACTOR_ATOL of the Newton test's absolute tolerance: the update's
# error is then far below what Newton asks of the next residual.
KEPT_RTOL = 1e-8
REFACTOR_ATOL = 1e-2
# After GMRES failed on kept factorisations this many times in a row, factorise at this
# many solves before trying again.
MAX_BACKOFF = 8
# An update's columns F⁻¹ e_j take |S| vectors: at most this many numbers in all (0.4 GB),
# whatever solver.kept_rank allows. Its dense solve costs |S|³, a 2D factorisation about
# n^1.5: |S| is held below UPDATE_SPAN √n so that the first stays small beside the second.
UPDATE_ENTRIES = 5e7
UPDATE_SPAN = 2.0
# Below this many dofs a factorisation costs about as much as an update's bookkeeping
# (Hertz on Akantu's meshes, the load steps with updates against without, alternating: a
# wash at 874 and 1538 dofs, 0.5 at 3350 and 9320; 1 ms against 3 ms on the frictional-base
# block at 700 dofs).
UPDATE_MIN_DOFS = 2_000
# Hertz, 9.2e4 dofs, in re-solves: a numeric factorisation costs about 8; 64 new columns
# cost 4 in MUMPS's sparse multiple right-hand-side solve (one rank), 8 in its dense one. A
# solve that needs more new columns than this factorises instead (the load steps: 0.80 of
# their time with 32, 5 factorisations instead of 11).
UPDATE_NEW_COLUMNS = 64
# Up to this many new columns are solved for in one dense solve with the right-hand side;
# more, in a sparse solve and a re-solve (the same case: 1.8 against 1.9 re-solves at 8
# columns, 4.8 against 3.1 at 32).
DENSE_COLUMNS = 8
# solver.kept_rank = -1 (the default) where every body is elastic.
AUTO_RANK = 500
# An entry of J − F counts as a change above this fraction of F's largest row sum (the
# unchanged ones are equal to the bit: the same inputs assembled the same way).
CHANGE_TOLERANCE = 1e-14
# An update whose residual |J x − b| passes this fraction of |b| (or the Newton test's
# share, set_atol) is replaced by a fresh factorisation: Woodbury loses digits where the
# capacity matrix I + M F⁻¹ is ill-conditioned (a stiff penalty node leaving contact).
UPDATE_RTOL = 1e-10
# Before it gives way, an update that misses UPDATE_RTOL is refined this many times (x +=
# J⁻¹ (b − J x) by the same update: a re-solve each).
UPDATE_REFINEMENTS = 2


# hypre's BoomerAMG with the coarsening and interpolation meant for it at scale: HMIS
# coarsening, extended+i interpolation truncated to 4 entries a row, one level of aggressive
# coarsening. On Hertz (2D, Nitsche) from 1.3e4 to 3.6e5 dofs GMRES takes 18-20 iterations a
# Newton solve at every size, and the run's time grows as dofs^1.13 on 2 ranks (1.19
# serially) up to 1.25e6 dofs (benchmarks/results/scaling_amg.md). hypre's defaults
# (Falgout coarsening, classical interpolation) need half the iterations but cost 54 ms a
# V-cycle at 9.2e4 dofs against 14, and 0.29 s a set-up against 0.13: 20.5 s of KSP time in
# the run against 11.2 s.
AMG_OPTIONS = {"ksp_type": "gmres", "ksp_gmres_restart": 200, "ksp_rtol": 1e-8,
               "pc_type": "hypre", "pc_hypre_type": "boomeramg",
               "pc_hypre_boomeramg_coarsen_type": "HMIS",
               "pc_hypre_boomeramg_interp_type": "ext+i",
               "pc_hypre_boomeramg_P_max": 4, "pc_hypre_boomeramg_agg_nl": 1}
ITERATIVE = ("gamg", "amg")
# solver.linear_solver = "auto" (the default) takes BoomerAMG from this many dofs on 2 ranks
# or more where every body is elastic, MUMPS otherwise. On Hertz its time over MUMPS's, on 2
# ranks, is 1.19 at 3.6e5 dofs, 0.86 at 1.25e6 and 0.76 at 2.8e6, with half the memory
# (benchmarks/results/scaling_amg.md, scaling_amg_large.md; 0.89 and 0.76 again in
# scaling_amg_auto.md): the log-linear crossing of the first two is near 7e5. Serially MUMPS
# is ahead at every size measured (1.23 at 1.25e6 dofs). On a damaging frictional block before
# its peak AMG took 0.83 and 1.02 of MUMPS's time at 8.0e5 dofs on 2 ranks in two rounds
# (scaling_amg_damage.md), a gain within the noise, and past a peak it fails where MUMPS
# passes (docs/solver.md): damaging bodies stay on MUMPS.
AMG_FROM_DOFS = 700_000


def _every_body_elastic(scene) -> bool:
    """Whether every material of ``scene`` is elastic (``elastic = true``)."""
    from contactdamage.scene import ElasticParameters

    return all(isinstance(p, ElasticParameters) for p in scene.materials.values())


def solver_kind(scene, num_dofs: int, ranks: int) -> str:
    """``solver.linear_solver`` of ``scene``, with ``"auto"`` resolved for a problem of
    ``num_dofs`` displacement dofs on ``ranks`` ranks (see :data:`AMG_FROM_DOFS`)."""
    kind = scene.solver.linear_solver
    if kind != "auto":
        return kind
    large = ranks >= 2 and num_dofs >= AMG_FROM_DOFS
    return "amg" if large and _every_body_elastic(scene) else "mumps"


def direct_options(kind: str) -> dict:
    """PETSc options of the linear solver ``kind`` (``solver.linear_solver``)."""
    if kind == "amg":
        return dict(AMG_OPTIONS)
    if kind == "gamg":
        # GMRES, not CG: the contact terms leave GAMG's smoothed preconditioner indefinite
        # on fine meshes (CG stopped with DIVERGED_INDEFINITE_PC on Hertz at 9e4 dofs), and
        # friction makes the operator nonsymmetric.
        return {"ksp_type": "gmres", "ksp_gmres_restart": 200, "pc_type": "gamg",
                "ksp_rtol": 1e-12}
    if kind == "mumps":
        return {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
    return {"ksp_type": "preonly", "pc_type": "lu"}


@dataclass
class SolveCounts:
    """What the linear solves of one solver cost: solves, factorisations, Krylov
    iterations on kept factorisations, the seconds spent in solves with a new
    factorisation and in those on a kept one, and the solves by an exact low-rank update of
    a kept factorisation with the columns F⁻¹ e_j they computed; of those updates that
    needed no new column, the number and the seconds of their re-solves y = F⁻¹ b alone
    (the others solve for y with their columns)."""

    solves: int = 0
    factorisations: int = 0
    kept_iterations: int = 0
    fresh_seconds: float = 0.0
    kept_seconds: float = 0.0
    updates: int = 0
    update_columns: int = 0
    resolves: int = 0
    resolve_seconds: float = 0.0

    def add(self, other: SolveCounts) -> None:
        for name, value in vars(other).items():
            setattr(self, name, getattr(self, name) + value)


def total(*contexts: KeptFactorisation | None) -> SolveCounts:
    """The counts of ``contexts`` summed (None: a KSP left direct, not counted)."""
    counts = SolveCounts()
    for context in contexts:
        if context is not None:
            counts.add(context.counts)
    return counts


class LowRankUpdate:
    """Solves with the factorisation of F a matrix J that differs from F in the rows and
    columns of a few dofs S only: J = F + E M Eᵀ, x = y − Z (I + M W)⁻¹ M y_S with
    y = F⁻¹ b, Z = F⁻¹ E and W = Eᵀ Z (Woodbury's identity). The columns Z are kept for the
    next Jacobians of the same factorisation, so a dof costs one solve per factorisation.

    Args:
        direct: The preonly KSP that holds the factorisation of F.
        max_rank: The largest |S| to update; a wider change asks for a factorisation.
    """

    def __init__(self, direct: PETSc.KSP, max_rank: int):
        self.direct = direct
        self.comm = direct.getComm().tompi4py()
        self.max_rank = max_rank
        self.rank_limit = 0  # set by each factorisation: max_rank, or less on large systems
        self.atol = 0.0
        self.refusal = ""  # why the last refused update was: "wide", "columns", "inaccurate"
        self.resolve_seconds = 0.0  # its re-solve F⁻¹ b
        self.factor = None  # F's CSR on this rank: row offsets, global columns, values
        self.scale = 0.0
        self.first_row = 0
        self.dofs = np.empty(0, dtype=np.int64)  # the global dofs of Z's columns, in order
        self.Z = np.empty((0, 0))  # F⁻¹ e_j on this rank's rows; spare columns beyond dofs
        self._rhs = np.empty((0, 0))  # the dense solve's right-hand sides [E b]

    def factorised(self, F: PETSc.Mat) -> None:
        """Start again from F, whose factorisation was just made."""
        n = max(F.getSize()[0], 1)
        self.rank_limit = 0 if n < UPDATE_MIN_DOFS else min(
            self.max_rank, int(UPDATE_ENTRIES // n), int(UPDATE_SPAN * n**0.5))
        self.dofs = np.empty(0, dtype=np.int64)
        if self.rank_limit == 0:
            self.factor, self.Z = None, np.empty((0, 0))
            return
        self.factor = F.getValuesCSR()  # a copy: F's values are assembled over
        self.scale = F.norm(PETSc.NormType.NORM_INFINITY)  # at least its largest entry
        self.first_row = F.getOwnershipRange()[0]
        # Z at the width of one change (|S| <= rank_limit, and the dense solve's y in a spare
        # column): np.empty only reserves it, and a page is touched when a column is first
        # written. Kept for the next F of the same size, whose columns overwrite the last's.
        shape = (len(self.factor[0]) - 1, self.rank_limit + 1)
        if self.Z.shape != shape:
            self.Z = np.empty(shape, order="F")  # columns contiguous

    def _change(self, J: PETSc.Mat) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """J − F on this rank's rows, as global rows, columns and values (None: J has
        another sparsity pattern, or changed in more rows than the rank limit)."""
        from mpi4py import MPI

        offsets, columns, values = J.getValuesCSR()
        f_offsets, f_columns, f_values = self.factor
        same = np.array_equal(offsets, f_offsets) and np.array_equal(columns, f_columns)
        if not self.comm.allreduce(same, op=MPI.LAND):
            return None
        # One pass over the values (the unchanged ones are equal to the bit), then the
        # tolerance on the few that differ.
        changed = np.flatnonzero(values != f_values)
        diff = values[changed] - f_values[changed]
        kept = np.abs(diff) > CHANGE_TOLERANCE * self.scale
        changed, diff = changed[kept], diff[kept]
        rows = self.first_row + np.searchsorted(offsets, changed, side="right") - 1
        # the rows come sorted: count them before any sort (a damage sweep changes most)
        count = int(np.count_nonzero(np.diff(rows))) + 1 if len(rows) else 0
        if self.comm.allreduce(count, op=MPI.SUM) > self.rank_limit:
            return None
        return rows, columns[changed], diff

    def _add_columns(self, dofs: np.ndarray, rhs: PETSc.Vec, y: PETSc.Vec) -> None:
        """Z's columns for the global ``dofs`` (sorted, the same on every rank), solving
        F z = e_j, and ``y`` = F⁻¹ ``rhs``.

        With MUMPS, a few columns are solved for with ``rhs`` in one dense multiple
        right-hand-side solve, which reads the factor once for all; more than
        :data:`DENSE_COLUMNS` in a sparse one on one rank (MUMPS's forward substitution then
        skips the zeros of e_j: half the time at 64 columns), then ``rhs`` alone."""
        local, size = rhs.getLocalSize(), rhs.getSize()
        start = self.first_row
        owned = np.flatnonzero((dofs >= start) & (dofs < start + local))
        held, k = len(self.dofs), len(dofs)
        # Serial only: on 2 ranks PETSc 3.18's sparse MUMPS solve returned wrong columns
        # (the update's residual test refused them: tests/test_linear.py).
        sparse = k > DENSE_COLUMNS and self.comm.size == 1
        width = k + (0 if sparse else 1)  # the dense solve's last column: y, in a spare one
        if held + width > self.Z.shape[1]:  # the union of the changes outgrew one change
            grown = np.empty((len(self.Z), max(2 * self.Z.shape[1], held + width)),
                             order="F")
            grown[:, :held] = self.Z[:, :held]
            self.Z = grown
        columns = self.Z[:, held:held + k]  # a view, written below
        try:
            if sparse:  # E as the transpose of an AIJ matrix, which MUMPS reads as sparse
                Et = PETSc.Mat().createAIJ(((None, k), (local, size)), nnz=(1, 1),
                                           comm=self.comm)
                Et.setUp()
                for j in owned:
                    Et.setValue(j, dofs[j], 1.0)
                Et.assemble()
                B = PETSc.Mat().createTranspose(Et)
                Et.destroy()  # B holds its own reference
            else:  # [E b] in a buffer kept for it (no fresh memory to touch at each batch)
                if len(self._rhs) != local or self._rhs.shape[1] < width:  # (wider: 2 ranks)
                    self._rhs = np.empty((local, max(width, DENSE_COLUMNS + 1)), order="F")
                dense = self._rhs[:, :width]
                dense[:] = 0.0
                dense[dofs[owned] - start, owned] = 1.0
                dense[:, -1] = rhs.array_r
                B = PETSc.Mat().createDense(((local, size), (None, width)), array=dense,
                                            comm=self.comm)
            # X is Z's own next columns: MUMPS writes the solution where it is kept.
            X = PETSc.Mat().createDense(((local, size), (None, width)),
                                        array=self.Z[:, held:held + width], comm=self.comm)
            self.direct.getPC().getFactorMatrix().matSolve(B, X)
            if sparse:
                self.direct.solve(rhs, y)
            else:
                y.array[:] = self.Z[:, held + k]
            B.destroy()
            X.destroy()
        except PETSc.Error:  # a factorisation without multiple right-hand sides
            e, z = rhs.duplicate(), rhs.duplicate()
            for j, dof in enumerate(dofs):
                e.zeroEntries()
                if start <= dof < start + local:
                    e.array[dof - start] = 1.0
                self.direct.solve(e, z)
                columns[:, j] = z.array_r
            self.direct.solve(rhs, y)
            e.destroy()
            z.destroy()
        self.dofs = np.concatenate([self.dofs, dofs])

    def solve(self, J: PETSc.Mat, b: PETSc.Vec, x: PETSc.Vec) -> int | None:
        """x = J⁻¹ b by the update (collective). Returns the number of new columns it
        computed, or None where it does not serve (then factorise J; ``refusal`` says why):
        another pattern or a change wider than the rank limit ("wide"), more new columns
        than a factorisation costs ("columns"), or a residual above round-off
        ("inaccurate")."""
        from mpi4py import MPI

        self.refusal = "wide"
        if self.rank_limit == 0:
            return None
        self.direct.getPC().setReusePreconditioner(True)  # the solves below are with F's
        change = self._change(J)
        if change is None:
            return None
        rows, columns, diff = change
        S = np.unique(np.concatenate(self.comm.allgather(np.concatenate([rows, columns]))))
        if len(S) > self.rank_limit:
            return None
        new = np.setdiff1d(S, self.dofs)
        self.refusal = "columns"  # a new factorisation, of J, is then cheaper
        if len(new) > UPDATE_NEW_COLUMNS:
            return None
        y = b.duplicate()
        if len(new):
            self._add_columns(new, b, y)  # y with the columns: no re-solve of its own
        else:
            start = time.perf_counter()
            self.direct.solve(b, y)
            self.resolve_seconds = time.perf_counter() - start
        held = len(self.dofs)
        order = np.argsort(self.dofs)
        columns_of_S = order[np.searchsorted(self.dofs, S, sorter=order)]
        Z = self.Z[:, :held]  # a view: the columns of S are picked by t's zeros below
        local = len(Z)
        mine = np.flatnonzero((S >= self.first_row) & (S < self.first_row + local))
        at = S[mine] - self.first_row  # this rank's rows among S
        W = np.zeros((len(S), len(S)))
        W[mine] = Z[np.ix_(at, columns_of_S)]
        W = self.comm.allreduce(W, op=MPI.SUM)
        M = np.zeros((len(S), len(S)))
        M[np.searchsorted(S, rows), np.searchsorted(S, columns)] = diff
        M = self.comm.allreduce(M, op=MPI.SUM)
        capacity = np.eye(len(S)) + M @ W

        def woodbury(y_local: np.ndarray) -> np.ndarray | None:
            """J⁻¹ r on this rank's rows, from y = F⁻¹ r."""
            y_S = np.zeros(len(S))
            y_S[mine] = y_local[at]
            y_S = self.comm.allreduce(y_S, op=MPI.SUM)
            try:
                t = np.linalg.solve(capacity, M @ y_S) if len(S) else y_S
            except np.linalg.LinAlgError:
                return None
            weights = np.zeros(held)
            weights[columns_of_S] = t
            return y_local - Z @ weights

        tolerance = max(UPDATE_RTOL * b.norm(), self.atol)
        for refinement in range(UPDATE_REFINEMENTS + 1):
            if refinement:  # iterative refinement: x += J⁻¹ (b - J x), one re-solve each
                r = y.copy()
                r.scale(-1.0)
                self.direct.solve(r, y)
                r.destroy()
            solved = woodbury(y.array_r)
            if solved is None:
                break
            if refinement:
                x.array[:] += solved
            else:
                x.array[:] = solved
            J.mult(x, y)
            y.axpy(-1.0, b)
            residual = y.norm()
            if residual <= tolerance:  # not a NaN either
                y.destroy()
                return len(new)
        y.destroy()
        self.refusal = "inaccurate"
        return None


class KeptFactorisation:
    """A petsc4py KSP context (``KSP.Type.PYTHON``): GMRES preconditioned by the last
    factorisation, which is renewed when it stops serving.

    Two inner KSPs share one PC (LU by the solver's factorisation package): ``direct``
    (preonly) right after a factorisation, ``kept`` (right-preconditioned GMRES) while the
    factorisation is older than the operator.

    Args:
        comm: The communicator.
        prefix: Options prefix of the outer KSP, which the factorisation reads; the GMRES
            on a kept factorisation reads ``<prefix>kept_``.
        kind: ``solver.linear_solver`` (``"mumps"`` or ``"lu"``).
        refactor_iterations: A solve that needed more GMRES iterations than this is
            followed by a new factorisation.
        kept_rank: The widest change of the Jacobian (in dofs) that a solve updates the
            kept factorisation for (:class:`LowRankUpdate`); 0: none.
    """

    def __init__(self, comm, prefix: str, kind: str, refactor_iterations: int,
                 kept_rank: int = 0):
        options = direct_options(kind)
        self.refactor_iterations = refactor_iterations
        self.direct = PETSc.KSP().create(comm)
        self.direct.setType(PETSc.KSP.Type.PREONLY)
        self.pc = self.direct.getPC()
        self.pc.setType(options["pc_type"])
        if "pc_factor_mat_solver_type" in options:
            self.pc.setFactorSolverType(options["pc_factor_mat_solver_type"])
        self.kept = PETSc.KSP().create(comm)
        self.kept.setType(PETSc.KSP.Type.GMRES)
        self.kept.setPCSide(PETSc.PC.Side.RIGHT)
        self.kept.setPC(self.pc)
        limit = max(2 * refactor_iterations, 1)
        self.kept.setTolerances(rtol=KEPT_RTOL, atol=0.0, max_it=limit)
        self.kept.setGMRESRestart(limit)
        self.kept.setOptionsPrefix(prefix + "kept_")  # the GMRES reads <prefix>kept_ksp_*
        self.kept.setFromOptions()
        # The factorisation reads the outer KSP's own options (-<prefix>pc_*,
        # -<prefix>mat_mumps_*), as the direct solve did before this context (the KSP's
        # prefix above was handed to its PC too).
        self.pc.setOptionsPrefix(prefix)
        self.pc.setFromOptions()
        self.due = True  # factorise at the next solve
        self.backoff = 0  # the fresh factorisations that followed the last failure
        self.fresh_left = 0  # those still to come
        self.counts = SolveCounts()
        self.update = LowRankUpdate(self.direct, kept_rank) if kept_rank > 0 else None
        self.update_backoff = 0  # the solves factorised without trying after a refusal
        self.update_skip = 0  # those still to come

    def set_atol(self, atol: float) -> None:
        """The absolute residual at which a kept-factorisation solve may stop (N): a
        fraction of the Newton test's own (:data:`REFACTOR_ATOL`)."""
        rtol, _, dtol, max_it = self.kept.getTolerances()
        self.kept.setTolerances(rtol=rtol, atol=REFACTOR_ATOL * atol, divtol=dtol,
                                max_it=max_it)
        if self.update is not None:
            self.update.atol = REFACTOR_ATOL * atol

    def _fresh(self, A: PETSc.Mat, P: PETSc.Mat, b: PETSc.Vec, x: PETSc.Vec) -> None:
        start = time.perf_counter()
        self.pc.setReusePreconditioner(False)
        self.direct.setOperators(A, P)
        self.direct.solve(b, x)
        if self.update is not None:
            self.update.factorised(P)
        self.counts.factorisations += 1
        self.counts.fresh_seconds += time.perf_counter() - start
        self.due = False

    def solve(self, ksp: PETSc.KSP, b: PETSc.Vec, x: PETSc.Vec) -> None:
        A, P = ksp.getOperators()
        self.counts.solves += 1
        if self.update is not None and self.update.rank_limit > 0 and not self.due \
                and self.fresh_left == 0 and A.handle == P.handle:
            if self.update_skip > 0:  # the last updates were refused: GMRES, or factorise
                self.update_skip -= 1
                self.due = self.refactor_iterations == 0
            else:
                start = time.perf_counter()
                columns = self.update.solve(A, b, x)
                if columns is not None:
                    self.counts.updates += 1
                    self.counts.update_columns += columns
                    if columns == 0:  # a re-solve of its own (else one with the columns)
                        self.counts.resolves += 1
                        self.counts.resolve_seconds += self.update.resolve_seconds
                    self.counts.kept_seconds += time.perf_counter() - start
                    self.update_backoff = 0
                    ksp.setConvergedReason(self.direct.getConvergedReason())
                    ksp.setIterationNumber(1)
                    return
                self.due = self.refactor_iterations == 0  # else GMRES on F, below
                if self.update.refusal != "columns":
                    # The change is too wide (damage everywhere, between the staggered
                    # loop's solves or in a monolithic Newton), or the update inaccurate:
                    # factorise, and at the next 1, 2, 4 ... 8 solves before trying again.
                    # (Too many new columns: the factorisation of J serves the next.)
                    self.update_backoff = min(2 * self.update_backoff or 1, MAX_BACKOFF)
                    self.update_skip = self.update_backoff
        if self.due or self.fresh_left > 0 or self.refactor_iterations == 0:
            self.fresh_left = max(self.fresh_left - 1, 0)
            self._fresh(A, P, b, x)
            ksp.setConvergedReason(self.direct.getConvergedReason())
            ksp.setIterationNumber(1)
            return
        start = time.perf_counter()
        self.pc.setReusePreconditioner(True)
        self.kept.setOperators(A, P)
        self.kept.solve(b, x)
        its = self.kept.getIterationNumber()
        self.counts.kept_iterations += its
        self.counts.kept_seconds += time.perf_counter() - start
        if self.kept.getConvergedReason() < 0:
            # The kept factorisation no longer serves: the operator changes too much from
            # one solve to the next (an active set in motion). Factorise at the next
            # 1, 2, 4 ... solves before trying to keep one again.
            self._fresh(A, P, b, x)
            ksp.setConvergedReason(self.direct.getConvergedReason())
            self.backoff = min(2 * self.backoff or 1, MAX_BACKOFF)
            self.fresh_left = self.backoff
        else:
            ksp.setConvergedReason(self.kept.getConvergedReason())
            self.due = its > self.refactor_iterations
            self.backoff = 0
        ksp.setIterationNumber(its)

    def destroy(self, ksp: PETSc.KSP) -> None:
        """Called by PETSc when the outer KSP is destroyed."""
        self.kept.destroy()
        self.direct.destroy()


def kept_rank(scene) -> int:
    """``solver.kept_rank`` of ``scene``, with -1 (the default) resolved: :data:`AUTO_RANK`
    where every body is elastic, 0 where one can damage (its Jacobian changes between
    solves wherever damage grows, and at 1e4-1e5 dofs the updates cost as much as they
    save there: docs/solver.md)."""
    rank = scene.solver.kept_rank
    if rank >= 0:
        return rank
    return AUTO_RANK if _every_body_elastic(scene) else 0


def configure(ksp: PETSc.KSP, prefix: str, problem) -> KeptFactorisation | None:
    """Make ``ksp`` keep its factorisation between solves as the ``problem``'s solver
    settings say (``refactor_iterations`` and :func:`kept_rank` 0: count its solves, each
    with a factorisation of its own), unless its linear solver (``problem.linear_solver``)
    is iterative or the user set ``-<prefix>ksp_type``.

    Returns:
        The context (its ``counts`` and ``set_atol``), or None where the KSP is left as it
        is.
    """
    scene, kind = problem.scene, problem.linear_solver
    if kind in ITERATIVE:
        return None
    if PETSc.Options().hasName(prefix + "ksp_type"):
        return None
    context = KeptFactorisation(ksp.getComm(), prefix, kind,
                                scene.solver.refactor_iterations, kept_rank(scene))
    ksp.setType(PETSc.KSP.Type.PYTHON)
    ksp.setPythonContext(context)
    ksp.getPC().setType(PETSc.PC.Type.NONE)  # the context's own PC factorises
    return context
