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
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from petsc4py import PETSc

# GMRES on the kept factorisation stops at this relative (true, right-preconditioned)
# residual, or at REFACTOR_ATOL of the Newton test's absolute tolerance: the update's
# error is then far below what Newton asks of the next residual.
KEPT_RTOL = 1e-8
REFACTOR_ATOL = 1e-2
# After GMRES failed on kept factorisations this many times in a row, factorise at this
# many solves before trying again.
MAX_BACKOFF = 8


def direct_options(kind: str) -> dict:
    """PETSc options of the linear solver ``kind`` (``solver.linear_solver``)."""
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
    iterations on kept factorisations, and the seconds spent in solves with a new
    factorisation and in those on a kept one."""

    solves: int = 0
    factorisations: int = 0
    kept_iterations: int = 0
    fresh_seconds: float = 0.0
    kept_seconds: float = 0.0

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
    """

    def __init__(self, comm, prefix: str, kind: str, refactor_iterations: int):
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

    def set_atol(self, atol: float) -> None:
        """The absolute residual at which a kept-factorisation solve may stop (N): a
        fraction of the Newton test's own (:data:`REFACTOR_ATOL`)."""
        rtol, _, dtol, max_it = self.kept.getTolerances()
        self.kept.setTolerances(rtol=rtol, atol=REFACTOR_ATOL * atol, divtol=dtol,
                                max_it=max_it)

    def _fresh(self, A: PETSc.Mat, P: PETSc.Mat, b: PETSc.Vec, x: PETSc.Vec) -> None:
        start = time.perf_counter()
        self.pc.setReusePreconditioner(False)
        self.direct.setOperators(A, P)
        self.direct.solve(b, x)
        self.counts.factorisations += 1
        self.counts.fresh_seconds += time.perf_counter() - start
        self.due = False

    def solve(self, ksp: PETSc.KSP, b: PETSc.Vec, x: PETSc.Vec) -> None:
        A, P = ksp.getOperators()
        self.counts.solves += 1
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


def configure(ksp: PETSc.KSP, prefix: str, kind: str, refactor_iterations: int
              ) -> KeptFactorisation | None:
    """Make ``ksp`` keep its factorisation between solves (with ``refactor_iterations``
    0: count its solves, each with a factorisation of its own), unless the linear solver
    is iterative or the user set ``-<prefix>ksp_type``.

    Returns:
        The context (its ``counts`` and ``set_atol``), or None where the KSP is left as it
        is.
    """
    if kind == "gamg":
        return None
    if PETSc.Options().hasName(prefix + "ksp_type"):
        return None
    context = KeptFactorisation(ksp.getComm(), prefix, kind, refactor_iterations)
    ksp.setType(PETSc.KSP.Type.PYTHON)
    ksp.setPythonContext(context)
    ksp.getPC().setType(PETSc.PC.Type.NONE)  # the context's own PC factorises
    return context
