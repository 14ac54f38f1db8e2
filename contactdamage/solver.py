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

import math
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


# Repeated cuts may not shrink a step below this fraction of its nominal size: past it the
# run stops (a step that changes nothing would otherwise "converge" without iterating and
# the stepping go round in circles at a snap-back).
MIN_INCREMENT = 1e-9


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
    control: float = math.nan  # the control quantity (a history column with [control] only)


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


class ControlledSolver:
    """Displacement solve (damage frozen) in which the load factor meets a control target.

    Indirect displacement control: the load factor ``lam`` is the unknown that makes the
    control quantity ``c(u(lam))`` equal ``target``. With damage frozen the problem is
    linear in ``lam`` without contact and monotone with it, so a secant iteration on
    ``lam`` around the SNES solve converges in one or two extra solves; once a sign change
    brackets the root it switches to the Illinois variant of regula falsi, which cannot
    stall on one side. It has the interface of :class:`DisplacementSolver` that
    :class:`DamageFixedPoint` and :func:`staggered_step` use, so the staggered loop runs
    unchanged with ``lam`` settling together with the damage.

    Args:
        problem: The damage problem (its scene has a ``[control]`` section).
        displacement: The displacement solver it wraps.
    """

    def __init__(self, problem: DamageProblem, displacement: DisplacementSolver):
        self.problem = problem
        self.displacement = displacement
        ctl = problem.scene.control
        self.tol = ctl.tolerance * abs(ctl.value)
        self.max_it = 30
        self.lam = 0.0
        self.target = 0.0
        self.slope: float | None = None  # d(control)/d(lam) of the last solves
        self.probe = 1.0 / problem.scene.loading.steps  # first step, slope unknown
        self.reference: np.ndarray | None = None  # strain_increment: the step's start
        # The largest strain increment is convex in lam (a max of norms of affine strains
        # without contact): it has a second root on the unloading side, in compression.
        # Only the rising root is the loading path.
        self.rising = ctl.kind == "strain_increment"

    def measure(self) -> float:
        """The controlled quantity of the current state (for ``strain_increment``: the
        largest growth of the driving strain since :meth:`start_step`)."""
        p = self.problem
        if self.reference is not None:
            return p.largest(p.control_strain() - self.reference)
        return p.control_value()

    def start_step(self) -> None:
        """Remember the converged state a ``strain_increment`` step is measured from."""
        if self.problem.scene.control.kind == "strain_increment":
            self.reference = self.problem.control_strain()

    def _evaluate(self, lam: float) -> tuple[float, int]:
        p = self.problem
        p.set_load(lam)
        # Put the new Dirichlet values into u first: their residual rows are in metres, the
        # SNES tolerance in newtons, so a small change of lam could otherwise pass unsolved.
        u_vec = compat.petsc_vec(p.u)
        fem_petsc.set_bc(u_vec, p.bcs)
        compat.scatter_forward(p.u)
        its = self.displacement.solve()
        return self.measure() - self.target, its

    def solve(self) -> int:
        """Find ``lam`` (starting from ``self.lam``) and ``u`` with the control at target.

        Returns:
            The total number of Newton iterations of the displacement solves.

        Raises:
            StepFailure: A displacement solve failed, or the control quantity does not
                respond to the load factor, or the iteration did not converge.
        """
        x0 = self.lam
        f0, total = self._evaluate(x0)
        if abs(f0) <= self.tol:
            return total
        x1 = x0 - f0 / self.slope if self.slope else x0 + self.probe
        bracket = None  # [(x, f), (x, f)] with opposite signs, and the side kept last
        kept = None
        for _ in range(self.max_it):
            f1, its = self._evaluate(x1)
            total += its
            if f1 != f0 and x1 != x0:
                self.slope = (f1 - f0) / (x1 - x0)
            self.lam = x1
            if abs(f1) <= self.tol:
                return total
            if bracket is None and f0 * f1 < 0 and (
                    not self.rising or (f1 - f0) * (x1 - x0) > 0):
                bracket = [(x0, f0), (x1, f1)]
            elif bracket is not None:
                # Replace the end of the same sign; halve the other if it was kept twice.
                side = 0 if f1 * bracket[0][1] > 0 else 1
                bracket[side] = (x1, f1)
                if kept == 1 - side:
                    other = bracket[1 - side]
                    bracket[1 - side] = (other[0], 0.5 * other[1])
                kept = 1 - side
            if bracket is not None:
                (xa, fa), (xb, fb) = bracket
                x_new = (xa * fb - xb * fa) / (fb - fa)
            elif self.rising and (f1 - f0) * (x1 - x0) <= 0:
                # Left of the minimum of a convex measure: the root sought is to the right.
                x_new = max(x0, x1) + 2 * abs(x1 - x0)
            else:
                if f1 == f0:
                    raise StepFailure("the control quantity does not respond to the load factor")
                x_new = x1 - f1 * (x1 - x0) / (f1 - f0)
            x0, f0, x1 = x1, f1, x_new
        raise StepFailure(f"load factor for the control target not found in {self.max_it} "
                          f"solves (control off by {abs(f1):.3e})")

    def residual_norm(self) -> float:
        """Norm of the free-dof residual at the current ``u``, damage and load factor."""
        return self.displacement.residual_norm()

    def internal_force_norm(self) -> float:
        """Norm of the internal force vector (see :class:`DisplacementSolver`)."""
        return self.displacement.internal_force_norm()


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

    def __init__(self, problem: DamageProblem,
                 displacement: DisplacementSolver | ControlledSolver,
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


def staggered_step(problem: DamageProblem, solver: DisplacementSolver | ControlledSolver,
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
            "(indirect control, a [control] section, can; docs/solver.md)")


def _give_up(size: float, cuts_in_a_row: int, total_cuts: int, max_cuts: int) -> str:
    """Why a failed step is not cut again ("" to cut it): too many cuts in a row, or the
    halved step (``size`` is its current fraction of the nominal step) would fall below
    :data:`MIN_INCREMENT`."""
    if size / 2 < MIN_INCREMENT:
        return (f"with the increment cut below {MIN_INCREMENT:.0e} of its nominal size "
                f"({total_cuts} cuts in all)")
    if cuts_in_a_row > max_cuts:
        return f"after {max_cuts} cuts"
    return ""


def _record(problem: DamageProblem, step: int, lam: float, iterations: int, snes_its: int,
            start: float, control: float = math.nan) -> StepRecord:
    """The history row of a converged, committed step (collective)."""
    disp, force = problem.load_point()
    d_max = problem.comm.allreduce(float(np.max(problem.committed.D, initial=0.0)), op=MPI.MAX)
    return StepRecord(step, lam, disp, force, iterations, snes_its, d_max,
                      time.perf_counter() - start, control)


def _restore(problem: DamageProblem, u_prev: PETSc.Vec) -> None:
    """Back to the last converged step after a failed one: history, u, and what the contact
    forms see (u_m = P u, D_cell)."""
    problem.restore_history()
    u_vec = compat.petsc_vec(problem.u)
    u_prev.copy(u_vec)
    compat.scatter_forward(problem.u)
    if problem.pairing is not None:
        problem.pairing.transfer(u_vec)
    problem.sync_coefficients()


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
    if problem.scene.control is not None:
        return run_controlled_steps(problem, on_step, log)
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
                _restore(problem, u_prev)
                cuts_in_a_row += 1
                total_cuts += 1
                how = _give_up(dlam / nominal, cuts_in_a_row, total_cuts, s.max_step_cuts)
                if how:
                    result.converged = False
                    result.reason = (f"load step to factor {target:.6g} failed {how}: {failure}"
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
            record = _record(problem, step, lam, iterations, snes_its, start)
            result.history.append(record)
            log(f"step {step:4d}  load {lam:8.5f}  stag {iterations:3d}  snes {snes_its:3d}  "
                f"D_max {record.D_max:.4f}  F {record.force:.5e} N  "
                f"t {record.wall_time_s:7.2f} s")
            on_step(record)
    finally:
        result.cuts = total_cuts
        fixed_point.destroy()
        solver.destroy()
        u_prev.destroy()
        increment.destroy()
    return result


def run_controlled_steps(problem: DamageProblem, on_step: Callable[[StepRecord], None],
                         log: Callable[[str], None] = print) -> RunResult:
    """Drive the control quantity from 0 to ``control.value`` with adaptive steps.

    The counterpart of :func:`run_load_steps` under indirect displacement control: each
    step raises the control target, and the load factor is solved for (it may fall past
    the peak: a snap-back). The predictor scales the previous increment of ``u`` and of
    the load factor to the new control increment; a failed step is cut as usual.

    Returns:
        How the run ended: the control reached its value, or the load factor fell below
        ``control.min_load_fraction`` of its peak (converged, the specimen is broken), or
        a step failed after the allowed cuts (not converged).
    """
    s = problem.scene.solver
    ctl = problem.scene.control
    solver = DisplacementSolver(problem)
    controlled = ControlledSolver(problem, solver)
    fixed_point = DamageFixedPoint(problem, controlled)
    u_vec = compat.petsc_vec(problem.u)
    u_prev = u_vec.copy()
    increment = u_vec.copy()
    increment.zeroEntries()
    incremental = ctl.kind == "strain_increment"  # the target is each step's increment
    controlled.start_step()
    sign = 1.0 if ctl.value > 0 else -1.0
    final = abs(ctl.value)
    nominal = final / ctl.steps
    dc, c, c_increment = nominal, 0.0, 0.0   # control in the direction of its value
    lam, lam_increment, lam_peak, force_peak = 0.0, 0.0, 0.0, 0.0
    cuts_in_a_row, total_cuts, step = 0, 0, 0
    result = RunResult(converged=True, reason=f"reached the control value {ctl.value:.6g}")
    start = time.perf_counter()
    try:
        while c < final * (1 - 1e-12):
            target = min(final, c + dc)
            controlled.target = target - c if incremental else sign * target
            u_prev.copy(u_vec)
            ratio = (target - c) / c_increment if c_increment > 0 else 0.0
            if ratio:  # predictor: u and lam follow the previous increment
                u_vec.axpy(ratio, increment)
                compat.scatter_forward(problem.u)
            controlled.lam = lam + ratio * lam_increment
            problem.set_load(controlled.lam)
            if problem.contact is not None:
                problem.contact.friction.predict(lam, controlled.lam)
            try:
                iterations, snes_its = staggered_step(problem, controlled, fixed_point)
            except StepFailure as failure:
                _restore(problem, u_prev)
                problem.set_load(lam)
                cuts_in_a_row += 1
                total_cuts += 1
                how = _give_up(dc / nominal, cuts_in_a_row, total_cuts, s.max_step_cuts)
                if how:
                    result.converged = False
                    result.reason = f"control step to {sign * target:.6g} failed {how}: {failure}"
                    break
                dc /= 2
                log(f"  cut: {failure}; retrying with control increment {dc:.4g}")
                continue
            problem.commit_history()
            controlled.start_step()
            step += 1
            u_vec.copy(increment)
            increment.axpy(-1.0, u_prev)
            u_vec.copy(u_prev)
            c_increment, c = target - c, target
            lam_increment, lam = controlled.lam - lam, controlled.lam
            lam_peak = max(lam_peak, lam)
            cuts_in_a_row = 0
            if iterations <= s.growth_iterations:
                dc = min(nominal, 2 * dc)
            record = _record(problem, step, lam, iterations, snes_its, start,
                             sign * c if incremental else controlled.measure())
            force = record.force
            result.history.append(record)
            log(f"step {step:4d}  control {record.control:.5e}  load {lam:8.5f}  "
                f"stag {iterations:3d}  snes {snes_its:3d}  D_max {record.D_max:.4f}  "
                f"F {force:.5e} N  t {record.wall_time_s:7.2f} s")
            on_step(record)
            force_peak = max(force_peak, abs(force))
            # Broken: under displacement loading the force falls while the load factor may
            # grow again with the residual stiffness; under pressure the two are the same.
            for name, value, peak in (("load factor", lam, lam_peak),
                                      ("force", abs(force), force_peak)):
                if value < ctl.min_load_fraction * peak:  # a negative lam counts too
                    result.reason = (f"the {name} fell below {100 * ctl.min_load_fraction:g} "
                                     f"% of its peak ({value:.4g} of {peak:.4g}) at control "
                                     f"{record.control:.6g}")
                    break
            else:
                continue
            break
    finally:
        result.cuts = total_cuts
        fixed_point.destroy()
        solver.destroy()
        u_prev.destroy()
        increment.destroy()
    return result
