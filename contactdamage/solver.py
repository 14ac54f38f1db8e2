"""Solving a scene: SNES for the displacement, the staggered damage loop, load-step control.

Per load step the displacement is solved by PETSc SNES with the damage frozen, then the
Mazars law updates the damage from the committed history and the new strains; the two
alternate until the damage change and the equilibrium residual are below tolerance, and
only then is the history committed. With ``solver.scheme = "newton"`` (local model) the
damage instead follows u inside the residual and the Jacobian carries the consistent
damage tangent, so each step is one SNES solve. A step that fails is cut in half and
retried; after ``max_step_cuts`` successive cuts the run stops and says why.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from mpi4py import MPI

from petsc4py import PETSc

import dolfinx.fem.petsc as fem_petsc

from contactdamage import compat
from contactdamage.problem import DamageProblem


def _set_from_options(snes: PETSc.SNES, prefix: str, defaults: dict) -> None:
    """Configure ``snes`` from ``defaults``, letting PETSc options given by the user win.

    The defaults are put in the options database only for the call and removed after, so
    that one run's choices never leak into the next solver created in the same process.
    """
    opts = PETSc.Options()
    added = [key for key in defaults if not opts.hasName(prefix + key)]
    for key in added:
        opts[prefix + key] = defaults[key]
    snes.setFromOptions()
    for key in added:
        opts.delValue(prefix + key)


class StepFailure(RuntimeError):
    """A load step did not converge (the message says why)."""


@dataclass
class StepRecord:
    """One converged load step, as written to ``history.csv``."""

    step: int
    load_factor: float
    displacement: float
    force: float
    staggered_iterations: int
    snes_iterations: int
    D_max: float
    wall_time_s: float


@dataclass
class RunResult:
    """How a run ended."""

    converged: bool
    reason: str
    history: list[StepRecord] = field(default_factory=list)
    cuts: int = 0


def _linear_solver_options(kind: str) -> dict:
    if kind == "gamg":
        return {"ksp_type": "cg", "pc_type": "gamg", "ksp_rtol": 1e-12}
    if kind == "mumps":
        return {"ksp_type": "preonly", "pc_type": "lu", "pc_factor_mat_solver_type": "mumps"}
    return {"ksp_type": "preonly", "pc_type": "lu"}


class DisplacementSolver:
    """PETSc SNES on the displacement residual of a problem (damage frozen).

    Args:
        problem: The problem whose ``residual_form`` and ``jacobian_form`` are solved.
        prefix: PETSc options prefix, so that ``-cd_snes_monitor`` etc. work from the
            command line.
    """

    def __init__(self, problem: DamageProblem, prefix: str = "cd_"):
        self.problem = problem
        s = problem.scene.solver
        self.b = fem_petsc.create_vector(problem.residual_form)
        self.A = fem_petsc.create_matrix(problem.jacobian_form)
        # Contact against a master body: J = J_bulk + (I - P)^T (dr/du + dr/du_m P).
        self.pairing = problem.pairing
        self.A_bulk = self.A
        if self.pairing is not None:
            fem_petsc.assemble_matrix(self.A_bulk, problem.jacobian_form, bcs=problem.bcs)
            self.A_bulk.assemble()
            self.A = self.pairing.create_matrix(self.A_bulk)
        self.x = compat.petsc_vec(problem.u).copy()
        self.snes = PETSc.SNES().create(problem.comm)
        self.snes.setOptionsPrefix(prefix)
        self.snes.setFunction(self._residual, self.b)
        self.snes.setJacobian(self._jacobian, self.A)
        # stol = 0: a short Newton step is no proof of convergence when the tangent is inexact.
        self.snes.setTolerances(rtol=s.snes_rtol, atol=s.snes_atol, stol=0.0,
                                max_it=s.snes_max_it)
        defaults = {"snes_type": "newtonls", "snes_linesearch_type": "basic",
                    **_linear_solver_options(s.linear_solver)}
        if problem.contact is not None or problem.pairing is not None:
            # Contact makes this a semismooth Newton on the active set: an iterate that
            # changes the set can raise |F| far past PETSc's divergence test (1e4 x |F0|)
            # and still converge in a few steps; backtracking on |F| stalls at the kinks.
            defaults["snes_divergence_tolerance"] = -1
        _set_from_options(self.snes, prefix, defaults)
        self.fallback = None
        if problem.contact is not None or problem.pairing is not None:
            # Semismooth Newton without a line search is fast on contact, but it can
            # oscillate when slip leaves a body held by a few sticking nodes (a near-free
            # rigid motion; the eccentric blocks at mu = 0.1): a trust-region Newton is the
            # second try of a step before it is cut (prefix cd_fallback_).
            self.fallback = PETSc.SNES().create(problem.comm)
            self.fallback.setOptionsPrefix(prefix + "fallback_")
            self.fallback.setFunction(self._residual, self.b)
            self.fallback.setJacobian(self._jacobian, self.A)
            self.fallback.setTolerances(rtol=s.snes_rtol, atol=s.snes_atol, stol=0.0,
                                        max_it=4 * s.snes_max_it)
            _set_from_options(self.fallback, prefix + "fallback_",
                              {**defaults, "snes_type": "newtontr"})

    def _residual(self, snes, x, b) -> None:
        p = self.problem
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        x.copy(compat.petsc_vec(p.u))
        compat.scatter_forward(p.u)
        if self.pairing is not None:
            self.pairing.transfer(x)
        if p.newton:
            p.update_damage()  # damage from the committed history and this iterate
        p.sync_coefficients()
        with b.localForm() as b_local:
            b_local.set(0.0)
        fem_petsc.assemble_vector(b, p.residual_form)
        fem_petsc.apply_lifting(b, [p.jacobian_form], bcs=[p.bcs], x0=[x], scale=-1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        if self.pairing is not None:
            self.pairing.add_residual(b)
        fem_petsc.set_bc(b, p.bcs, x, -1.0)

    def _jacobian(self, snes, x, A, P) -> None:
        bulk = self.A_bulk
        bulk.zeroEntries()
        fem_petsc.assemble_matrix(bulk, self.problem.jacobian_form, bcs=self.problem.bcs)
        bulk.assemble()
        if self.pairing is not None:
            self.pairing.add_jacobian(A, bulk)

    def solve(self) -> int:
        """Solve from the current ``u``; returns the number of Newton iterations.

        Raises:
            StepFailure: SNES diverged.
        """
        u_vec = compat.petsc_vec(self.problem.u)
        u_vec.copy(self.x)
        # The absolute tolerance follows the size of the forces: a good predictor can start
        # SNES at a residual that a fixed relative tolerance could never reduce further.
        s = self.problem.scene.solver
        atol = max(s.snes_atol, s.snes_rtol * self.internal_force_norm())
        self.snes.setTolerances(atol=atol)
        guess = self.x.copy() if self.fallback is not None else None
        self.snes.solve(None, self.x)
        reason = self.snes.getConvergedReason()
        iterations = self.snes.getIterationNumber()
        message = f"SNES diverged (reason {reason}) after {iterations} iterations"
        if reason <= 0 and self.fallback is not None:
            guess.copy(self.x)  # start again from the same guess
            self.fallback.setTolerances(atol=atol)
            self.fallback.solve(None, self.x)
            reason = self.fallback.getConvergedReason()
            iterations += self.fallback.getIterationNumber()
            message += (f", then the trust-region fallback (reason {reason}) after "
                        f"{self.fallback.getIterationNumber()}")
        if guess is not None:
            guess.destroy()
        if reason <= 0:
            raise StepFailure(message)
        self.x.copy(u_vec)
        compat.scatter_forward(self.problem.u)
        return iterations

    def residual_norm(self) -> float:
        """Norm of the free-dof residual at the current ``u`` and damage."""
        u_vec = compat.petsc_vec(self.problem.u)
        self._residual(self.snes, u_vec.copy(), self.b)
        return self.b.norm()

    def internal_force_norm(self) -> float:
        """Norm of the internal force vector: the scale the residual is measured against."""
        f = fem_petsc.assemble_vector(self.problem.internal_form)
        f.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        value = f.norm()
        f.destroy()
        return value

    def destroy(self) -> None:
        self.snes.destroy()
        if self.fallback is not None:
            self.fallback.destroy()
        self.A.destroy()
        if self.A_bulk is not self.A:
            self.A_bulk.destroy()
        self.b.destroy()
        self.x.destroy()


class DamageFixedPoint:
    """The staggered loop as a PETSc SNES fixed point on the damage at quadrature points.

    One evaluation of ``F(D) = D - Φ(D)`` projects ``D`` onto ``[D_n, D_max]``, solves the
    displacement with it frozen and returns the gap to the Mazars update ``Φ``. With SNES
    type ``nrichardson`` this is the plain staggered loop; the default ``anderson`` mixes
    the last few iterates, which cuts the iteration count of softening steps by one to two
    orders of magnitude (the plain loop contracts slowly once damage localises). Any other
    option can be set with the ``cd_damage_`` prefix, e.g. ``-cd_damage_snes_monitor``.

    Args:
        problem: The damage problem.
        displacement: Its displacement solver.
    """

    def __init__(self, problem: DamageProblem, displacement: DisplacementSolver,
                 prefix: str = "cd_damage_"):
        self.problem = problem
        self.displacement = displacement
        s = problem.scene.solver
        self.owned = problem.Q.dofmap.index_map.size_local
        self.x = compat.petsc_vec(problem.D).copy()
        self.f = self.x.duplicate()
        self.snes = PETSc.SNES().create(problem.comm)
        self.snes.setOptionsPrefix(prefix)
        self.snes.setFunction(self._gap, self.f)
        self.snes.setConvergenceTest(self._converged)
        self.snes.setTolerances(max_it=s.max_staggered_iterations)
        self.snes.setMaxFunctionEvaluations(10 * s.max_staggered_iterations + 10)
        kind = "anderson" if s.damage_acceleration == "anderson" else "nrichardson"
        _set_from_options(self.snes, prefix, {"snes_type": kind, "snes_anderson_m": 5,
                                              "snes_linesearch_type": "basic"})
        self.change = np.inf
        self.evaluations = 0
        self.snes_iterations = 0

    def _gap(self, snes, x, f) -> None:
        p = self.problem
        lower = p.committed.D[: self.owned]
        frozen = np.clip(x.array_r, lower, p.D_cap[: self.owned])
        p.D.x.array[: self.owned] = frozen
        compat.scatter_forward(p.D)
        self.snes_iterations += self.displacement.solve()
        self.evaluations += 1
        p.update_damage()  # Φ: writes the trial damage into p.D
        # The gap is taken from x itself, not from its projection: outside the bounds F then
        # still grows with x, and Anderson is pulled back instead of drifting where F is flat.
        f.array = x.array_r - p.trial.D[: self.owned]
        local = float(np.max(np.abs(f.array_r), initial=0.0))
        self.change = p.comm.allreduce(local, op=MPI.MAX)

    def _converged(self, snes, it, norms) -> int:
        if self.change < self.problem.scene.solver.damage_tolerance:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        if self.evaluations >= self.problem.scene.solver.max_staggered_iterations:
            return PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        return PETSc.SNES.ConvergedReason.ITERATING

    def solve(self) -> tuple[int, int]:
        """Run the loop from the current trial damage.

        Returns:
            (displacement solves, total Newton iterations).

        Raises:
            StepFailure: The loop or a displacement solve failed.
        """
        p = self.problem
        self.evaluations = self.snes_iterations = 0
        self.change = np.inf
        self.x.array = p.D.x.array[: self.owned]
        self.snes.solve(None, self.x)
        reason = self.snes.getConvergedReason()
        if reason <= 0:
            raise StepFailure(f"staggered loop did not converge in {self.evaluations} "
                              f"iterations (last damage change {self.change:.3e}, "
                              f"SNES reason {reason})")
        return self.evaluations, self.snes_iterations

    def destroy(self) -> None:
        self.snes.destroy()
        self.x.destroy()
        self.f.destroy()


def staggered_step(problem: DamageProblem, solver: DisplacementSolver,
                   fixed_point: DamageFixedPoint) -> tuple[int, int]:
    """Alternate displacement solves and damage updates until both have converged.

    Returns:
        (staggered iterations, total SNES iterations).

    Raises:
        StepFailure: SNES diverged or the loop hit its iteration limit.
    """
    s = problem.scene.solver
    if problem.newton:
        iterations, snes_total = 1, solver.solve()
    else:
        iterations, snes_total = fixed_point.solve()
    scale = max(solver.internal_force_norm(), np.finfo(float).tiny)
    residual = solver.residual_norm() / scale
    if residual >= s.residual_tolerance:
        # The damage settled but equilibrium under it did not: one more sweep settles it.
        snes_total += solver.solve()
        residual = solver.residual_norm() / scale
        iterations += 1
        if residual >= s.residual_tolerance:
            raise StepFailure(f"equilibrium residual {residual:.3e} above tolerance after the "
                              "damage converged")
    return iterations, snes_total


def _snap_back_hint(history: list[StepRecord]) -> str:
    """A hint for a failure past the peak load, where a snap-back is the likely cause."""
    forces = [abs(r.force) for r in history]
    if len(forces) < 2 or forces[-1] >= 0.98 * max(forces):
        return ""
    return (f"; the force had fallen to {100 * forces[-1] / max(forces):.0f} % of its peak, "
            "so this is likely a snap-back, which displacement control cannot follow "
            "(a nonlocal model, a larger length or a smaller specimen avoid it)")


def run_load_steps(problem: DamageProblem, on_step: Callable[[StepRecord], None],
                   log: Callable[[str], None] = print) -> RunResult:
    """Drive the load factor from 0 to 1 with adaptive steps.

    Args:
        problem: The problem to solve.
        on_step: Called after each converged step (output is written there).
        log: Where progress lines go (rank 0 only).

    Returns:
        How the run ended; every converged step has been passed to ``on_step``.
    """
    s = problem.scene.solver
    solver = DisplacementSolver(problem)
    fixed_point = DamageFixedPoint(problem, solver)
    u_vec = compat.petsc_vec(problem.u)
    u_prev = u_vec.copy()        # converged displacement of the last step
    increment = u_vec.copy()     # its increment, the predictor of the next step
    increment.zeroEntries()
    nominal = 1.0 / problem.scene.loading.steps
    dlam, lam, lam_increment = nominal, 0.0, 0.0
    stages = problem.load_stages()
    cuts_in_a_row, total_cuts, step = 0, 0, 0
    result = RunResult(converged=True, reason="reached load factor 1")
    start = time.perf_counter()
    try:
        while lam < 1.0 - 1e-12:
            target = min([1.0, lam + dlam] + [x for x in stages if x > lam + 1e-12])
            problem.set_load(target)
            # Predictor: the previous increment, scaled to this step's size, unless a new
            # stage of the load program starts here.
            u_prev.copy(u_vec)
            new_stage = any(abs(lam - x) <= 1e-12 for x in stages)
            if lam_increment > 0 and not new_stage:
                u_vec.axpy((target - lam) / lam_increment, increment)
            compat.scatter_forward(problem.u)
            if problem.contact is not None:  # friction: an obstacle starting to move
                problem.contact.friction.predict(lam, target)
            try:
                iterations, snes_its = staggered_step(problem, solver, fixed_point)
            except StepFailure as failure:
                problem.restore_history()
                u_prev.copy(u_vec)
                compat.scatter_forward(problem.u)
                # What the contact forms see (u_m = P u, D_cell) follows the restored state.
                if problem.pairing is not None:
                    problem.pairing.transfer(u_vec)
                problem.sync_coefficients()
                cuts_in_a_row += 1
                total_cuts += 1
                if cuts_in_a_row > s.max_step_cuts:
                    result.converged = False
                    result.reason = (f"load step to factor {target:.6g} failed after "
                                     f"{s.max_step_cuts} cuts: {failure}"
                                     f"{_snap_back_hint(result.history)}")
                    break
                dlam /= 2
                log(f"  cut: {failure}; retrying with load increment {dlam:.4g}")
                continue
            problem.commit_history()
            step += 1
            u_vec.copy(increment)
            increment.axpy(-1.0, u_prev)
            u_vec.copy(u_prev)
            lam_increment = target - lam
            lam = target
            cuts_in_a_row = 0
            if iterations <= s.growth_iterations:
                dlam = min(nominal, 2 * dlam)
            disp, force = problem.load_point()
            d_max = problem.comm.allreduce(float(np.max(problem.committed.D, initial=0.0)),
                                           op=MPI.MAX)
            record = StepRecord(step, lam, disp, force, iterations, snes_its, d_max,
                                time.perf_counter() - start)
            result.history.append(record)
            log(f"step {step:4d}  load {lam:8.5f}  stag {iterations:3d}  snes {snes_its:3d}  "
                f"D_max {d_max:.4f}  F {force:.5e} N  t {record.wall_time_s:7.2f} s")
            on_step(record)
    finally:
        result.cuts = total_cuts
        fixed_point.destroy()
        solver.destroy()
        u_prev.destroy()
        increment.destroy()
    return result
