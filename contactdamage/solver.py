"""Solving one step: SNES for the displacement, the staggered damage loop, the monolithic
Newton, dissipation and indirect control.

Per load step the displacement is solved by PETSc SNES with the damage frozen, then the
Mazars law updates the damage from the committed history and the new strains; the two
alternate until the damage change and the equilibrium residual are below tolerance
(:func:`staggered_step`). With ``solver.scheme = "newton"`` the damage instead follows u
inside the residual and the Jacobian carries the consistent damage tangent, so each step
is one SNES solve. A step that fails raises :class:`StepFailure`; the stepper
(:mod:`contactdamage.stepping`) cuts it, hands it to another control, or stops the run.
"""
from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from mpi4py import MPI

from petsc4py import PETSc

import dolfinx.fem.petsc as fem_petsc
from dolfinx import fem

from contactdamage import compat, energy, linear, mazars, rigid_modes
from contactdamage.problem import DamageProblem


def _set_from_options(snes: PETSc.SNES | PETSc.KSP, prefix: str, defaults: dict) -> None:
    """Configure ``snes`` (or a KSP) from ``defaults``, letting PETSc options given by the
    user win.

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


# A Newton update below this fraction of the solution is round-off: the iterate cannot get
# closer, whatever its residual says (see NewtonTest).
ROUND_OFF_STEP = 1e-12


# The sweeps over which the staggered loop's rate of contraction is measured (stalled()).
STALL_WINDOW = 40

# How closely a dissipation-controlled step meets its dissipation: the constraint only
# parametrises the path, and near the kinks of D = max(D_n, ...) Newton meets it slowly.
DISSIPATION_TOLERANCE = 1e-2

# The bordered Newton of a dissipation-controlled step halves an update at most this many
# times while the update raises the residual: across a kink of the damage law (a point
# between loading and unloading) full updates jump from one side to the other and back.
BACKTRACKS = 4


# The points Newton holds at a kink of the damage law (mazars.CyclingPoints) have their
# held damage brought to their law and the step solved again, up to this many times,
# until the two agree to HOLD_TOLERANCE.
HOLD_SWEEPS = 20
HOLD_TOLERANCE = 1e-3


def stalled(changes: list[float], tolerance: float, budget: int,
            window: int = STALL_WINDOW) -> bool:
    """Whether a fixed-point loop with these changes, one a sweep, cannot settle: at the rate
    its best change fell over the last ``window`` sweeps it would not reach ``tolerance``
    within ``budget`` sweeps in all (or it did not fall at all). A loop that contracts
    slowly but surely goes on; one that wanders, its change up and down around a level,
    stops after ``2 window`` sweeps instead of running out its budget."""
    if len(changes) < 2 * window:
        return False
    before, recent = min(changes[:-window]), min(changes[-window:])
    if recent <= tolerance:
        return False
    if not recent < before:
        return True
    rate = math.log(recent / before) / window  # per sweep, < 0
    return len(changes) + math.log(tolerance / recent) / rate > budget


class StepFailure(RuntimeError):
    """A load step did not converge (the message says why)."""


class CoarseStep(StepFailure):
    """A converged step too coarse for ``solver.energy_tolerance``: it is cut."""


class NothingToDissipate(StepFailure):
    """A dissipation-controlled step found nothing left to damage: load control must go on."""


class Overshoot(StepFailure):
    """A dissipation-controlled step went past load factor 1: load control finishes."""


_REASONS = {-1: "the residual could not be evaluated", -2: "too many residual evaluations",
            -3: "the linear solve failed", -4: "the residual became NaN",
            -5: "the iteration limit was reached", -6: "the line search failed",
            -7: "the inner solve failed", -8: "the local minimum is not a root",
            -9: "the residual grew past the divergence tolerance",
            -11: "the trust region shrank to nothing"}


class NewtonTest:
    """The convergence test of a Newton SNES, and a record of its residuals to explain a
    failure in words.

    PETSc's default test (absolute and relative residual, iteration count, divergence),
    plus convergence at round-off: a penalty stiffness of 100 E/h meeting a cell damaged to
    0.98 makes the Jacobian so ill-conditioned that the residual floor of a backward-stable
    solve (about 1e3 eps |J| |u|) can sit above an absolute tolerance of 1e-10 |f_int|.
    Newton then alternates between two residuals with updates of 1e-14 |u| until it runs
    out of iterations (the punch scene, docs/stability.md). An update that small is the
    end of Newton; the iterate is accepted if its residual is below the step's own
    equilibrium tolerance (``solver.residual_tolerance`` |f_int|). ``|f_int|`` is that of
    the step's start; a step from rest has none yet, and there the first residual, the
    load it must balance, takes its place (a block pressed on another and against a plate
    settled at 2e-5 N, 1e-9 of its forces, and failed its first step at every cut).

    Args:
        dtol: Divergence tolerance (``|F| > dtol |F_0|`` diverges; <= 0: never).
    """

    def __init__(self, dtol: float):
        self.dtol = dtol
        self.atol = 0.0
        self.rtol = 0.0
        self.loose = np.inf
        self.residual_tolerance = 0.0
        self.at_rest = False  # the solve starts with no internal forces
        self.residuals: list[float] = []

    def set_scale(self, solver, scale: float) -> None:
        """Tolerances of the next solve for internal forces of norm ``scale`` (N)."""
        self.atol = max(solver.snes_atol, solver.snes_rtol * scale)
        self.loose = max(self.atol, solver.residual_tolerance * scale)
        self.residual_tolerance = solver.residual_tolerance
        self.at_rest = scale == 0
        self.residuals = []

    def __call__(self, snes, it, norms) -> int:
        xnorm, ynorm, fnorm = norms
        rtol, atol, _, max_it = snes.getTolerances()
        if it == 0:
            self.residuals = []
            self.rtol = rtol
            if self.at_rest and math.isfinite(fnorm):  # the load it balances (class notes)
                self.loose = max(self.loose, self.residual_tolerance * fnorm)
        self.residuals.append(fnorm)
        f0 = self.residuals[0]
        if not math.isfinite(fnorm):
            return PETSc.SNES.ConvergedReason.DIVERGED_FNORM_NAN
        if fnorm <= atol:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        if it > 0 and fnorm <= rtol * f0:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_RELATIVE
        if self.settled(it, fnorm, ynorm, xnorm):
            return PETSc.SNES.ConvergedReason.CONVERGED_SNORM_RELATIVE
        if it >= max_it:
            return PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        if self.dtol > 0 and it > 0 and fnorm > self.dtol * f0:
            return PETSc.SNES.ConvergedReason.DIVERGED_DTOL
        return PETSc.SNES.ConvergedReason.ITERATING

    def settled(self, it: int, fnorm: float, ynorm: float, xnorm: float) -> bool:
        """Newton can get no closer, and the residual meets the step's equilibrium
        tolerance: the update is at round-off, or the residual has stopped falling (it is
        above half the best one before it), as it does at a kink of the damage law that
        Newton steps across and back (``D = max(D_n, alpha_t D_t + alpha_c D_c)`` where the
        weights change at fixed kappa; docs/stability.md). Needs ``self.residuals`` to end
        with ``fnorm``."""
        if it == 0 or fnorm > self.loose:
            return False
        if ynorm <= ROUND_OFF_STEP * xnorm:
            return True
        return it >= 2 and fnorm > 0.5 * min(self.residuals[:-1])

    def describe(self, reason: int, iterations: int) -> str:
        """Why a solve ended, in words, with its residual history."""
        what = _REASONS.get(reason, f"PETSc reason {reason}")
        r = self.residuals
        if not r:
            return f"Newton stopped before its first residual ({what})"
        tail = r[-4:]
        # What would have passed: the absolute tolerance or the relative one, whichever is
        # larger (at the first step the internal forces, and so atol's scale, are zero).
        tolerance = max(self.atol, self.rtol * r[0])
        if len(r) >= 5 and max(tail) <= 1.5 * min(tail):
            how = (f"the residual stagnated at {tail[-1]:.2e} N (tolerance {tolerance:.2e} N; "
                   "a Jacobian that does not match the residual, or a cycling active set)")
        elif len(r) >= 2 and r[-1] > r[0]:
            how = f"the residual grew from {r[0]:.2e} to {r[-1]:.2e} N"
        else:
            how = (f"the residual fell from {r[0]:.2e} to {r[-1]:.2e} N, short of "
                   f"{tolerance:.2e} N")
        return f"Newton failed after {iterations} iterations: {what}; {how}"


def _newton_snes(comm, prefix: str, function: tuple, jacobian: tuple, solver,
                 max_it: int) -> PETSc.SNES:
    """A SNES with its callbacks (``(callback, vector)``, ``(callback, matrix)``), options
    prefix and the scene's tolerances; its type and options are set by the caller."""
    snes = PETSc.SNES().create(comm)
    snes.setOptionsPrefix(prefix)
    snes.setFunction(*function)
    snes.setJacobian(*jacobian)
    # stol = 0: a short Newton step is no proof of convergence when the tangent is inexact.
    snes.setTolerances(rtol=solver.snes_rtol, atol=solver.snes_atol, stol=0.0, max_it=max_it)
    return snes


def _run_newton(snes: PETSc.SNES, test: NewtonTest, kept: linear.KeptFactorisation | None,
                solver, x: PETSc.Vec, scale: float) -> tuple[int, int]:
    """Solve ``snes`` from ``x`` (in place) with its absolute tolerance, and that of its kept
    factorisation ``kept`` (or None), set for internal forces of norm ``scale``: a good
    predictor can start SNES at a residual that a fixed relative tolerance could never
    reduce further. Returns SNES's converged reason and iteration count."""
    test.set_scale(solver, scale)
    snes.setTolerances(atol=test.atol)
    if kept is not None:
        kept.set_atol(test.atol)
    compat.snes_solve(snes, x)
    return snes.getConvergedReason(), snes.getIterationNumber()


def _run_newton_and_tries(name: str, snes: PETSc.SNES, test: NewtonTest,
                          kept: linear.KeptFactorisation | None, tries: list[SecondTry],
                          solver, x: PETSc.Vec, scale: float) -> tuple[int, int, str]:
    """:func:`_run_newton`, then each of ``tries`` (:class:`SecondTry`) from the same guess
    until one converges. Returns the last converged reason, the iterations of them all and
    their outcomes in words (``name`` the first's)."""
    guess = x.copy() if tries else None
    reason, iterations = _run_newton(snes, test, kept, solver, x, scale)
    message = f"{name} " + test.describe(reason, iterations)
    for further in tries:
        if reason > 0:
            break
        guess.copy(x)  # start again from the same guess
        reason, its, words = further.solve(x, scale)
        iterations += its
        message += "; then the " + words
    if guess is not None:
        guess.destroy()
    return reason, iterations, message


# A sliding mode is singular when the Jacobian's stiffness along it, relative to its
# diagonal there, is below this: one sticking contact node gives about k w / (N E t) >= 1e-4
# for N <= 1e6 nodes (k = gamma E / h, gamma >= 1), and a mode that only slipping nodes
# resist leaves the rounding of the bulk's K m = 0, about 1e-16 N.
SINGULAR_MODE = 1e-9
# The search is for Newton updates of small strain only: one that moves a point by more than
# this fraction of the scene's size has lost its way (the step is cut as before).
MODE_UPDATE_LIMIT = 1e-2
# Gauss-Seidel sweeps over several singular modes; bracket doublings and residual
# evaluations per root.
MODE_SWEEPS = 4
MODE_DOUBLINGS = 12
MODE_EVALUATIONS = 40


class SlidingModeSearch:
    """A line-search pre-check for the rigid motions that friction alone holds.

    Where every contact node holding such a motion (a block standing on friction) slips,
    a slipping node's traction mu p does not change with its slip, so the Jacobian is
    singular along the motion: the linear solve returns an arbitrary amount of it (10^6 m on
    the eccentric blocks at mu = 0.02, docs/stability.md). The exact solution has one node
    sticking, where the slip changes sign, inside a stick window of mu p / k (nanometres),
    which Newton finds only by chance. This pre-check removes the singular modes from the
    Newton update and finds their amplitudes by a root search instead: the residual along
    such a mode is the sum of the friction forces on the bodies it moves, minus the load
    along it, and it does not decrease with the amplitude (the friction resists), so a
    bracket and the Illinois method find its root, the sticking node with it. The remaining
    update is Newton's. Several singular modes are taken in Gauss-Seidel sweeps.

    Args:
        evaluate: The residual, ``evaluate(x, F)``.
        matrix: The Jacobian, as assembled at the iterate the pre-check is called at.
        modes: The sliding modes in the layout of the state vector, unit norm
            (:func:`contactdamage.rigid_modes.sliding_modes`).
        size: The scene's size (m), for :data:`MODE_UPDATE_LIMIT`.
        test: The Newton test whose absolute tolerance the roots are found to.
    """

    def __init__(self, evaluate: Callable[[PETSc.Vec, PETSc.Vec], None], matrix: PETSc.Mat,
                 modes: list[PETSc.Vec], size: float, test: NewtonTest):
        self.evaluate = evaluate
        self.matrix = matrix
        self.modes = modes
        self.size = size
        self.test = test
        self.F, self.w, self.trial, self.work = (modes[0].duplicate() for _ in range(4))

    @staticmethod
    def displacement_modes(problem: DamageProblem) -> tuple[list[PETSc.Vec], float]:
        """The sliding modes as unit vectors of the displacement's dofs, and the scene's
        size (none when nothing slides)."""
        values, size = rigid_modes.sliding_modes(problem)
        modes = []
        for mode_values in values:
            mode = fem.Function(problem.V)
            mode.x.array[:] = mode_values
            vec = compat.petsc_vec(mode).copy()
            vec.scale(1.0 / vec.norm())
            modes.append(vec)
        return modes, size

    def singular(self, J: PETSc.Mat) -> list[PETSc.Vec]:
        """The combinations of the sliding modes along which ``J`` has no stiffness,
        orthonormal."""
        k = len(self.modes)
        diagonal = J.getDiagonal()
        diagonal.abs()
        G, D = np.zeros((k, k)), np.zeros(k)
        for j, m in enumerate(self.modes):
            J.mult(m, self.work)
            G[:, j] = [mi.dot(self.work) for mi in self.modes]
            self.work.pointwiseMult(diagonal, m)
            D[j] = max(m.dot(self.work), 1e-300)
        diagonal.destroy()
        scale = 1.0 / np.sqrt(D)
        values, vectors = np.linalg.eigh(0.5 * (G + G.T) * np.outer(scale, scale))
        singular = np.abs(values) <= SINGULAR_MODE
        if singular.all():  # the modes as they are: Gauss-Seidel on single bodies' motions
            vectors, scale = np.eye(k), np.ones(k)
        null = []
        for j in np.flatnonzero(singular):
            n = self.w.duplicate()
            n.set(0.0)
            for c, m in zip(scale * vectors[:, j], self.modes, strict=True):
                n.axpy(c, m)
            for other in null:  # orthonormal, for the projection of the update
                n.axpy(-other.dot(n), other)
            n.scale(1.0 / n.norm())
            null.append(n)
        return null

    def along(self, n: PETSc.Vec, amplitude: float) -> float:
        """The residual along ``n`` at ``w + amplitude n``."""
        self.trial.waxpy(amplitude, n, self.w)
        self.evaluate(self.trial, self.F)
        return n.dot(self.F)

    def root(self, n: PETSc.Vec, h: float, tol: float) -> float:
        """The amplitude along ``n`` from ``w`` where the residual along it vanishes (0 if no
        bracket is found)."""
        a, fa = 0.0, self.along(n, 0.0)
        if abs(fa) <= tol:
            return 0.0
        b = -math.copysign(h, fa)  # the residual rises with the amplitude
        fb = self.along(n, b)
        evaluations = 2
        for _ in range(MODE_DOUBLINGS):
            if fa * fb <= 0:
                break
            a, fa, b = b, fb, 2.0 * b
            fb = self.along(n, b)
            evaluations += 1
        if fa * fb > 0:
            return 0.0
        while abs(fb) > tol and evaluations < MODE_EVALUATIONS:
            c = b - fb * (b - a) / (fb - fa)
            fc = self.along(n, c)
            evaluations += 1
            if fc * fb < 0:
                a, fa = b, fb
            else:
                fa *= 0.5  # Illinois: the end that stays is halved
            b, fb = c, fc
            if abs(b - a) <= 1e-15 * max(abs(a), abs(b)):
                break
        return b

    def __call__(self, x: PETSc.Vec, y: PETSc.Vec) -> bool:
        """The pre-check (``W = X - Y``): changes ``y`` where ``J`` is singular along a mode."""
        null = self.singular(self.matrix)
        if not null:
            return False
        for n in null:
            y.axpy(-n.dot(y), n)
        self.w.waxpy(-1.0, y, x)
        h = y.norm(PETSc.NormType.NORM_INFINITY)
        if h <= MODE_UPDATE_LIMIT * self.size:
            h = max(h, 1e-12 * self.size)
            tol = 0.1 * self.test.atol
            for _ in range(MODE_SWEEPS):
                moved = False
                for n in null:
                    amplitude = self.root(n, h, tol)
                    if amplitude != 0.0:
                        self.w.axpy(amplitude, n)
                        moved = True
                if not moved:
                    break
        y.waxpy(-1.0, self.w, x)
        for n in null:
            n.destroy()
        return True

    def destroy(self) -> None:
        for vec in [*self.modes, self.F, self.w, self.trial, self.work]:
            vec.destroy()


class SecondTry:
    """A further try of a contact Newton solve that failed, on the same residual and
    Jacobian, from the same guess, with four times the iterations.

    With a potential (:func:`contactdamage.energy.displacement_potential`), Newton with a
    backtracking line search on it: where slip leaves a motion to a few elements (a block
    held at one corner on a low-friction base), full Newton updates slide it to and fro
    across the nodes' stick windows, and the energy is what tells a shorter update that
    lands between them (docs/stability.md, 16). Without one, a trust-region Newton
    (the eccentric blocks, section 10).

    Args:
        problem: The problem (its communicator and scene's solver settings).
        prefix: PETSc options prefix of this SNES (``cd_fallback_`` ...).
        function: ``(callback, vector)`` of the residual.
        jacobian: ``(callback, matrix)`` of the Jacobian.
        defaults: The first try's options.
        potential: A compiled form of the potential, or None.
    """

    def __init__(self, problem: DamageProblem, prefix: str, function: tuple, jacobian: tuple,
                 defaults: dict, potential=None):
        s = problem.scene.solver
        self.problem = problem
        self.scene_solver = s
        self.potential = potential
        self.snes = _newton_snes(problem.comm, prefix, function, jacobian, s, 4 * s.snes_max_it)
        if potential is None:
            self.name = "trust-region"
            options = {**defaults, "snes_type": "newtontr"}
        else:
            self.name = "energy line-search"
            options = {**defaults, "snes_type": "newtonls", "snes_linesearch_type": "bt"}
            self.snes.setObjective(self._objective)
        _set_from_options(self.snes, prefix, options)
        self.test = DisplacementSolver.convergence_test(prefix, defaults)
        self.snes.setConvergenceTest(self.test)
        # Its short steps change the Jacobian least of all.
        self.kept = linear.configure(self.snes.getKSP(), prefix, problem)

    def _objective(self, snes, x: PETSc.Vec) -> float:
        """The potential at ``x`` (which becomes the problem's ``u``)."""
        p = self.problem
        x.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        x.copy(compat.petsc_vec(p.u))
        compat.scatter_forward(p.u)
        p._follow_state()
        return p.comm.allreduce(fem.assemble_scalar(self.potential), op=MPI.SUM)

    def solve(self, x: PETSc.Vec, scale: float) -> tuple[int, int, str]:
        """Solve from ``x`` (in place) with the absolute tolerance of the force ``scale``.

        Returns:
            SNES's converged reason, its iteration count and the outcome in words.
        """
        if self.potential is not None:
            # The potential measures admissible states: the updates then keep the supports.
            compat.set_bc(x, self.problem.bcs)
        reason, its = _run_newton(self.snes, self.test, self.kept, self.scene_solver, x, scale)
        return reason, its, f"{self.name} " + self.test.describe(reason, its)

    def destroy(self) -> None:
        self.snes.destroy()


class DisplacementSolver:
    """PETSc SNES on the displacement residual of a problem (damage frozen, or following u
    under a Newton scheme).

    Args:
        problem: The problem whose coupled operator (``assemble_residual``,
            ``assemble_jacobian``: bulk, rigid and two-body contact, friction) is solved.
        prefix: PETSc options prefix, so that ``-cd_snes_monitor`` etc. work from the
            command line.
    """

    def __init__(self, problem: DamageProblem, prefix: str = "cd_"):
        self.problem = problem
        s = problem.scene.solver
        self.b = problem.create_residual()
        self.A = problem.create_jacobian()
        self.x = compat.petsc_vec(problem.u).copy()
        self.snes = _newton_snes(problem.comm, prefix, (self._residual, self.b),
                                 (self._jacobian, self.A), s, s.snes_max_it)
        defaults = {"snes_type": "newtonls", "snes_linesearch_type": "basic",
                    **linear.direct_options(problem.linear_solver)}
        if problem.has_contact:
            # Contact makes this a semismooth Newton on the active set: an iterate that
            # changes the set can raise |F| far past PETSc's divergence test (1e4 x |F0|)
            # and still converge in a few steps; backtracking on |F| stalls at the kinks.
            defaults["snes_divergence_tolerance"] = -1
        _set_from_options(self.snes, prefix, defaults)
        self.kept = linear.configure(self.snes.getKSP(), prefix, problem)
        self.test = self.convergence_test(prefix, defaults)
        self.snes.setConvergenceTest(self.test)
        modes, size = SlidingModeSearch.displacement_modes(problem)
        self.sliding = None
        if modes:
            self.sliding = SlidingModeSearch(lambda x, F: self._residual(None, x, F), self.A,
                                             modes, size, self.test)
            self.snes.setLineSearchPreCheck(self.sliding)
        self.fallbacks = []
        callbacks = ((self._residual, self.b), (self._jacobian, self.A))
        if problem.has_contact:
            # Semismooth Newton without a line search is fast on contact, but it can
            # oscillate: where slip leaves a body held by a few sticking nodes (a near-free
            # rigid motion; the eccentric blocks at mu = 0.1) a trust-region Newton gets
            # through (prefix cd_fallback_), where it leaves one held at a single corner
            # (the punch on a base of low friction) an energy line search (cd_energy_).
            # They are the further tries of a step before it is cut.
            potential = energy.displacement_potential(problem)
            if potential is not None:
                self.fallbacks.append(SecondTry(problem, prefix + "energy_", *callbacks,
                                                defaults, potential))
            self.fallbacks.append(SecondTry(problem, prefix + "fallback_", *callbacks,
                                            defaults))

    @staticmethod
    def convergence_test(prefix: str, defaults: dict) -> NewtonTest:
        """A :class:`NewtonTest` with the divergence tolerance the options give."""
        # petsc4py 3.18 cannot read the divergence tolerance back: take it as it was set.
        dtol = PETSc.Options().getReal(prefix + "snes_divergence_tolerance",
                                       defaults.get("snes_divergence_tolerance", 1e4))
        return NewtonTest(dtol)

    def _residual(self, snes, x, b) -> None:
        self.problem.assemble_residual(x, b)

    def _jacobian(self, snes, x, A, P) -> None:
        self.problem.assemble_jacobian(A)

    def solve(self) -> int:
        """Solve from the current ``u``; returns the number of Newton iterations.

        Raises:
            StepFailure: SNES diverged.
        """
        u_vec = compat.petsc_vec(self.problem.u)
        u_vec.copy(self.x)
        reason, iterations, message = _run_newton_and_tries(
            "displacement", self.snes, self.test, self.kept, self.fallbacks,
            self.problem.scene.solver, self.x, self.internal_force_norm())
        if reason <= 0:
            raise StepFailure(message)
        self.x.copy(u_vec)
        compat.scatter_forward(self.problem.u)
        return iterations

    def linear_contexts(self) -> tuple:
        """The kept-factorisation contexts of its SNES and of its further tries."""
        return (self.kept, *(f.kept for f in self.fallbacks))

    # --- the state as one vector, for the bordered Newton of DissipationControl ---------

    def state_vector(self) -> PETSc.Vec:
        """A copy of the current state (here: u)."""
        return compat.petsc_vec(self.problem.u).copy()

    def evaluate(self, x: PETSc.Vec, F: PETSc.Vec) -> None:
        """The residual at state ``x`` (which becomes the problem's state)."""
        self._residual(None, x, F)

    def jacobian(self) -> PETSc.Mat:
        """The Jacobian at the state last evaluated."""
        self._jacobian(None, None, self.A, self.A)
        return self.A

    def dissipation_gradient(self, c: PETSc.Vec) -> None:
        """d(step dissipation)/d(state) at the state last evaluated, into ``c``."""
        _assemble_into(c, self.problem.dissipation_gradient_forms[0])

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
        for fallback in self.fallbacks:
            fallback.destroy()
        if self.sliding is not None:
            self.sliding.destroy()
        self.A.destroy()
        self.b.destroy()
        self.x.destroy()


class MonolithicSolver:
    """Newton on the displacement and the gradient model's nonlocal strain together.

    The unknown is ``x = (u, eps_bar)``; ``D`` follows both inside the residual and the
    Jacobian holds the consistent damage tangent (``problem.G``, ``H``, ``N``) besides the
    contact terms, so a load step is one semismooth Newton solve instead of the staggered
    loop's fixed point on ``D``. The displacement block (bulk, rigid contact, two-body
    pairing, friction and Dirichlet rows) is :class:`DisplacementSolver`'s own; the blocks
    are held in a PETSc MatNest and converted to one AIJ matrix for the direct solver. On
    each rank ``x`` holds the owned u dofs, then the owned eps_bar dofs: the layout of the
    nest's default index sets.

    It has the interface the stepper uses (``solve``, ``residual_norm``,
    ``internal_force_norm``, ``destroy``).

    Args:
        problem: A problem with ``problem.monolithic`` set.
        prefix: PETSc options prefix (``-cd_mono_snes_monitor`` ...).
    """

    def __init__(self, problem: DamageProblem, prefix: str = "cd_mono_"):
        self.problem = problem
        self.displacement = DisplacementSolver(problem)
        s = problem.scene.solver
        self.e = problem.regularisation.field
        j_ue, j_eu, j_ee = problem.coupling_forms
        self.A_ue = fem_petsc.create_matrix(j_ue)
        self.A_eu = fem_petsc.create_matrix(j_eu)
        self.A_ee = fem_petsc.assemble_matrix(j_ee)
        self.A_ee.assemble()
        self._assemble_coupling()
        self.b_e = fem_petsc.create_vector(problem.nonlocal_residual_form)
        self._x_u = compat.petsc_vec(problem.u).duplicate()
        d = self.displacement
        d._jacobian(None, None, d.A, d.A)  # the nest needs assembled blocks
        self.nest = PETSc.Mat().createNest([[d.A, self.A_ue], [self.A_eu, self.A_ee]],
                                           comm=problem.comm)
        self.J = self.nest.convert("aij", PETSc.Mat())  # a new matrix (no out: in place)
        self.n_u = d.b.getLocalSize()
        n_e = self.b_e.getLocalSize()
        self.x = PETSc.Vec().createMPI((self.n_u + n_e, PETSc.DECIDE), comm=problem.comm)
        self.F = self.x.duplicate()
        self.snes = _newton_snes(problem.comm, prefix, (self._residual, self.F),
                                 (self._jacobian, self.J), s, s.snes_max_it)
        defaults = {"snes_type": "newtonls", "snes_linesearch_type": "basic",
                    "snes_divergence_tolerance": -1,
                    **linear.direct_options(problem.linear_solver)}
        _set_from_options(self.snes, prefix, defaults)
        self.kept = linear.configure(self.snes.getKSP(), prefix, problem)
        self.test = d.convergence_test(prefix, defaults)
        self.snes.setConvergenceTest(self.test)
        self.sliding = None
        if d.sliding is not None:  # the same rigid motions, with eps_bar unchanged
            modes = []
            for mode_u in d.sliding.modes:
                mode = self.x.duplicate()
                mode.set(0.0)
                mode.array[: self.n_u] = mode_u.array_r
                modes.append(mode)
            self.sliding = SlidingModeSearch(lambda x, F: self._residual(None, x, F), self.J,
                                             modes, d.sliding.size, self.test)
            self.snes.setLineSearchPreCheck(self.sliding)
        self.fallbacks = []
        if problem.has_contact:  # as the displacement Newton's (prefix cd_mono_fallback_)
            self.fallbacks.append(SecondTry(problem, prefix + "fallback_",
                                            (self._residual, self.F), (self._jacobian, self.J),
                                            defaults))

    def _assemble_coupling(self) -> None:
        j_ue, j_eu, _ = self.problem.coupling_forms
        bcs = self.problem.bcs
        for A, form in ((self.A_ue, j_ue), (self.A_eu, j_eu)):
            A.zeroEntries()
            fem_petsc.assemble_matrix(A, form, bcs=bcs)  # zero rows / columns of fixed dofs
            A.assemble()

    def _split(self, x: PETSc.Vec) -> None:
        """Write ``x`` into u (through the work vector) and eps_bar, ghosts included."""
        self._x_u.array[:] = x.array_r[: self.n_u]
        self._x_u.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        e_vec = compat.petsc_vec(self.e)
        e_vec.array[:] = x.array_r[self.n_u:]
        compat.scatter_forward(self.e)

    def _residual(self, snes, x, F) -> None:
        self._split(x)
        d = self.displacement
        d._residual(snes, self._x_u, d.b)  # u and D from this iterate (problem.newton)
        b_e = self.b_e
        with b_e.localForm() as local:
            local.set(0.0)
        fem_petsc.assemble_vector(b_e, self.problem.nonlocal_residual_form)
        b_e.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        F.array[: self.n_u] = d.b.array_r
        F.array[self.n_u:] = b_e.array_r

    def _jacobian(self, snes, x, J, P) -> None:
        d = self.displacement
        d._jacobian(snes, self._x_u, d.A, d.A)
        self._assemble_coupling()
        self.nest.assemble()
        self.nest.convert("aij", J)

    def _pack(self) -> None:
        self.x.array[: self.n_u] = compat.petsc_vec(self.problem.u).array_r
        self.x.array[self.n_u:] = compat.petsc_vec(self.e).array_r

    def solve(self) -> int:
        """Newton from the current u and eps_bar; returns its iteration count.

        Raises:
            StepFailure: Newton failed.
        """
        self._pack()
        reason, iterations, message = _run_newton_and_tries(
            "coupled", self.snes, self.test, self.kept, self.fallbacks,
            self.problem.scene.solver, self.x, self.displacement.internal_force_norm())
        if reason <= 0:  # the stepper restores u and eps_bar (problem.restore_history)
            raise StepFailure(message)
        self._split(self.x)
        self._x_u.copy(compat.petsc_vec(self.problem.u))
        compat.scatter_forward(self.problem.u)
        return iterations

    def linear_contexts(self) -> tuple:
        """The kept-factorisation contexts of its SNES and of its second try."""
        return (self.kept, *(f.kept for f in self.fallbacks))

    def state_vector(self) -> PETSc.Vec:
        """A copy of the current state (u, eps_bar)."""
        self._pack()
        return self.x.copy()

    def evaluate(self, x: PETSc.Vec, F: PETSc.Vec) -> None:
        """The residual at state ``x`` (which becomes the problem's state)."""
        self._residual(None, x, F)
        self._x_u.copy(compat.petsc_vec(self.problem.u))

    def jacobian(self) -> PETSc.Mat:
        """The Jacobian at the state last evaluated."""
        self._jacobian(None, None, self.J, self.J)
        return self.J

    def dissipation_gradient(self, c: PETSc.Vec) -> None:
        """d(step dissipation)/d(u, eps_bar) at the state last evaluated, into ``c``."""
        grad_u, grad_e = self.problem.dissipation_gradient_forms
        d = self.displacement
        _assemble_into(d.b, grad_u)
        _assemble_into(self.b_e, grad_e)
        c.array[: self.n_u] = d.b.array_r
        c.array[self.n_u:] = self.b_e.array_r

    def residual_norm(self) -> float:
        """Norm of the displacement residual at the current state."""
        return self.displacement.residual_norm()

    def internal_force_norm(self) -> float:
        """Norm of the internal force vector (see :class:`DisplacementSolver`)."""
        return self.displacement.internal_force_norm()

    def destroy(self) -> None:
        for obj in (self.snes, self.nest, self.J, self.A_ue, self.A_eu, self.A_ee, self.b_e,
                    self._x_u, self.x, self.F):
            obj.destroy()
        if self.sliding is not None:
            self.sliding.destroy()
        for fallback in self.fallbacks:
            fallback.destroy()
        self.displacement.destroy()


def _assemble_into(b: PETSc.Vec, form) -> None:
    """Assemble a linear form into ``b`` (zeroed first), ghost contributions added."""
    with b.localForm() as local:
        local.set(0.0)
    fem_petsc.assemble_vector(b, form)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)


class DissipationControl:
    """A load step that dissipates a prescribed energy: the load factor is an unknown.

    The dissipation-based arc length of Gutiérrez (2004) and Verhoosel, Remmers & Gutiérrez
    (2009), in its general form: the step's constraint is ``phi(x) = dtau`` with
    ``phi = int Y (D - D_n) t dx`` the damage dissipation (``problem.step_dissipation``).
    Newton on ``(x, lam)`` solves the bordered system

        J dx + F_lam dlam = -F,   c . dx = dtau - phi,   c = dphi/dx,

    by two solves with one factorisation: ``a = J^-1 F``, ``b = J^-1 F_lam``,
    ``dlam = (phi - dtau - c.a) / (c.b)``, ``dx = -a - dlam b``. ``F_lam`` is a forward
    difference of the residual in ``lam``, so any load enters alike: a pressure, an imposed
    displacement, an obstacle's motion. Contact and friction are in ``F`` and ``J`` (the
    active set is updated at every iterate, semismooth), not in the constraint. Past a
    peak ``lam`` falls where the structure snaps back, which load or displacement control
    cannot follow.

    An update that raises the residual is halved (up to :data:`BACKTRACKS` times, keeping
    the best trial): where the solution puts a point at a kink of the damage law, between
    loading and unloading, full updates jump across it and back in a cycle that never
    ends (docs/stability.md); damped ones close in on it.

    Args:
        problem: A problem with a Newton scheme (``problem.newton``).
        solver: Its :class:`DisplacementSolver` or :class:`MonolithicSolver`.
    """

    def __init__(self, problem: DamageProblem, solver, prefix: str = "cd_arc_"):
        self.problem = problem
        self.solver = solver
        s = problem.scene.solver
        self.max_it = s.snes_max_it
        x = solver.state_vector()
        self.F, self.F_lam, self.a, self.b, self.c = (x.duplicate() for _ in range(5))
        x.destroy()
        self.ksp = PETSc.KSP().create(problem.comm)
        self.ksp.setOptionsPrefix(prefix)
        _set_from_options(self.ksp, prefix, linear.direct_options(problem.linear_solver))
        self.kept = linear.configure(self.ksp, prefix, problem)
        self.test = NewtonTest(-1.0)
        self.residuals: list[tuple[float, float]] = []
        # An iterate that dissipates next to nothing may not change the load factor by more
        # (the run sets it; a nominal load step by default).
        self.max_load_change = 1.0 / problem.scene.loading.steps

    def solve(self, lam: float, dtau: float) -> tuple[float, int]:
        """Newton from the current state and the load factor guess ``lam``.

        Returns:
            The load factor at which the step dissipates ``dtau``, and the iterations.

        Raises:
            StepFailure: Newton did not converge (the message gives its residuals).
        """
        p, solver = self.problem, self.solver
        s = p.scene.solver
        self.test.set_scale(s, solver.internal_force_norm())
        if self.kept is not None:
            self.kept.set_atol(self.test.atol)
        x = solver.state_vector()
        dx = x.duplicate()
        h = 1e-6 / p.scene.loading.steps
        step_norm = np.inf
        self.residuals = []
        self.test.residuals = []

        def merit(fnorm: float, gap: float) -> float:
            # Both residuals in units of their tolerances.
            return math.hypot(fnorm / self.test.loose, gap / (DISSIPATION_TOLERANCE * dtau))

        def evaluate(load: float) -> tuple[float, float]:
            p.set_load(load)
            solver.evaluate(x, self.F)
            return self.F.norm(), p.step_dissipation() - dtau

        try:
            fnorm, gap = evaluate(lam)
            for it in range(self.max_it + 1):
                self.residuals.append((fnorm, gap))
                if not math.isfinite(fnorm) or not math.isfinite(gap):
                    break
                self.test.residuals.append(fnorm)
                equilibrium = fnorm <= self.test.atol or self.test.settled(
                    it, fnorm, step_norm, x.norm())
                if equilibrium and abs(gap) <= DISSIPATION_TOLERANCE * dtau:
                    return lam, it
                if it == self.max_it:
                    break
                J = solver.jacobian()
                solver.dissipation_gradient(self.c)
                p.set_load(lam + h)
                solver.evaluate(x, self.F_lam)
                self.F_lam.axpy(-1.0, self.F)
                self.F_lam.scale(1.0 / h)
                self.ksp.setOperators(J)
                self.ksp.solve(self.F, self.a)
                self.ksp.solve(self.F_lam, self.b)
                slope = self.c.dot(self.b)
                if slope == 0 and it == 0:
                    raise NothingToDissipate("no point can damage further along this step "
                                             "(the dissipation does not respond to the load)")
                if slope == 0 or not math.isfinite(slope):
                    break
                dlam = (gap - self.c.dot(self.a)) / slope
                if it > 0 and abs(dlam) > self.max_load_change and gap < -0.9 * dtau:
                    # After a Newton update next to nothing dissipates yet, and the
                    # linearised constraint asks for more than a load step's change of the
                    # load factor: the points that would dissipate are below their threshold
                    # (an elastic stretch of the path), which the linearisation cannot see;
                    # its update would jump far past it.
                    raise NothingToDissipate(
                        f"the step would have to change the load factor by {dlam:.3g}, more "
                        f"than a load step would, to dissipate {dtau:.3g} J/m (an elastic "
                        f"stretch)")
                dx.set(0.0)
                dx.axpy(-1.0, self.a)
                dx.axpy(-dlam, self.b)
                if solver.sliding is not None:
                    # The translations of the bodies do not change the strains, so they do
                    # not enter dlam; where J is singular along one, its amplitude is found
                    # at the new load factor (SlidingModeSearch takes W = X - Y).
                    p.set_load(lam + dlam)
                    dx.scale(-1.0)
                    solver.sliding(x, dx)
                    dx.scale(-1.0)
                before = merit(fnorm, gap)
                t, best = 1.0, (np.inf, 1.0)
                for trial in range(BACKTRACKS + 1):
                    x.axpy(t, dx)
                    fnorm, gap = evaluate(lam + t * dlam)
                    m = merit(fnorm, gap) if math.isfinite(fnorm + gap) else np.inf
                    if m < before or trial == BACKTRACKS:
                        break
                    best = min(best, (m, t))
                    x.axpy(-t, dx)
                    t /= 2
                if m >= before and best[0] < m:  # none lowered it: the best trial
                    x.axpy(best[1] - t, dx)
                    t = best[1]
                    fnorm, gap = evaluate(lam + t * dlam)
                lam += t * dlam
                step_norm = t * math.hypot(dx.norm(), dlam * self.b.norm())
        finally:
            p.set_load(lam)
            x.destroy()
            dx.destroy()
        fnorm, gap = self.residuals[-1]
        raise StepFailure(f"dissipation-controlled Newton failed after {len(self.residuals) - 1} "
                          f"iterations: residual {fnorm:.2e} N (tolerance {self.test.loose:.2e} "
                          f"N once settled), dissipation off by {abs(gap):.2e} of {dtau:.2e} J/m")

    def destroy(self) -> None:
        for obj in (self.ksp, self.F, self.F_lam, self.a, self.b, self.c):
            obj.destroy()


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

    Where the accelerated loop stops contracting or runs out of sweeps, the step's damage
    loop starts again from the step's start as the plain loop (prefix ``cd_damage_plain_``,
    its own ``solver.max_staggered_iterations``). Where a local model's damage can grow in
    two bands, Anderson's extrapolation carries it from one to the other and back without
    end; the plain loop, each sweep the Mazars update of the last, settles on one (the local
    punch, docs/stability.md).

    Args:
        problem: The damage problem.
        displacement: Its displacement solver.
        log: Where a fallback to the plain loop is reported.
    """

    def __init__(self, problem: DamageProblem,
                 displacement: DisplacementSolver | ControlledSolver,
                 prefix: str = "cd_damage_", log: Callable[[str], None] | None = None):
        self.problem = problem
        self.displacement = displacement
        self.log = log
        s = problem.scene.solver
        self.owned = problem.Q.dofmap.index_map.size_local
        self.x = compat.petsc_vec(problem.D).copy()
        self.f = self.x.duplicate()
        kind = "anderson" if s.damage_acceleration == "anderson" else "nrichardson"
        self.snes = self._loop(prefix, {"snes_type": kind, "snes_anderson_m": 5,
                                        "snes_linesearch_type": "basic"})
        # The plain loop to fall back on, unless it is the loop already.
        self.plain = (None if self.snes.getType() == "nrichardson" else
                      self._loop(prefix + "plain_", {"snes_type": "nrichardson",
                                                     "snes_linesearch_type": "basic"}))
        self.change = np.inf
        self.changes: list[float] = []
        self.evaluations = 0
        self.snes_iterations = 0
        self.failure: StepFailure | None = None

    def _loop(self, prefix: str, defaults: dict) -> PETSc.SNES:
        s = self.problem.scene.solver
        snes = PETSc.SNES().create(self.problem.comm)
        snes.setOptionsPrefix(prefix)
        snes.setFunction(self._gap, self.f)
        snes.setConvergenceTest(self._converged)
        snes.setTolerances(max_it=s.max_staggered_iterations)
        snes.setMaxFunctionEvaluations(10 * s.max_staggered_iterations + 10)
        _set_from_options(snes, prefix, defaults)
        return snes

    def _gap(self, snes, x, f) -> None:
        p = self.problem
        lower = p.state.committed.D[: self.owned]
        frozen = np.clip(x.array_r, lower, p.state.cap[: self.owned])
        p.D.x.array[: self.owned] = frozen
        compat.scatter_forward(p.D)
        try:
            self.snes_iterations += self.displacement.solve()
        except StepFailure as failure:
            # Not raised through SNES: an exception leaves its vectors locked (petsc4py
            # 3.20 on). The convergence test stops the loop and solve() raises it.
            self.failure = failure
            f.set(0.0)
            return
        self.evaluations += 1
        p.update_damage()  # Φ: writes the trial damage into p.D
        # The gap is taken from x itself, not from its projection: outside the bounds F then
        # still grows with x, and Anderson is pulled back instead of drifting where F is flat.
        f.array = x.array_r - p.state.trial.D[: self.owned]
        local = float(np.max(np.abs(f.array_r), initial=0.0))
        self.change = p.comm.allreduce(local, op=MPI.MAX)
        self.changes.append(self.change)

    def _converged(self, snes, it, norms) -> int:
        if self.failure is not None:
            return PETSc.SNES.ConvergedReason.DIVERGED_FUNCTION_DOMAIN
        if self.change < self.problem.scene.solver.damage_tolerance:
            return PETSc.SNES.ConvergedReason.CONVERGED_FNORM_ABS
        if self.evaluations >= self.problem.scene.solver.max_staggered_iterations:
            return PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT
        s = self.problem.scene.solver
        if stalled(self.changes, s.damage_tolerance, s.max_staggered_iterations):
            return PETSc.SNES.ConvergedReason.DIVERGED_LOCAL_MIN
        return PETSc.SNES.ConvergedReason.ITERATING

    def _run(self, snes: PETSc.SNES) -> int:
        """One loop from the trial damage in ``problem.D``; returns its SNES reason."""
        self.evaluations = 0
        self.change = np.inf
        self.changes = []
        self.failure = None
        self.x.array = self.problem.D.x.array[: self.owned]
        compat.snes_solve(snes, self.x)
        if self.failure is not None:
            raise self.failure
        return snes.getConvergedReason()

    def solve(self) -> tuple[int, int]:
        """Run the loop from the current trial damage (again as the plain loop from there
        if the accelerated one stalls).

        Returns:
            (displacement solves, total Newton iterations).

        Raises:
            StepFailure: The loop or a displacement solve failed.
        """
        p = self.problem
        self.snes_iterations = 0
        controlled = isinstance(self.displacement, ControlledSolver)
        # The step's start, kept only where there is a plain loop to start again from it
        # (under indirect control the load factor is part of it).
        start = None if self.plain is None else (
            p.D.x.array.copy(), p.u.x.array.copy(), self.displacement.lam if controlled else 0.0)
        reason = self._run(self.snes)
        sweeps = self.evaluations
        if start is not None and reason in (PETSc.SNES.ConvergedReason.DIVERGED_LOCAL_MIN,
                                            PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT):
            how = ("stopped contracting" if reason == PETSc.SNES.ConvergedReason.DIVERGED_LOCAL_MIN
                   else "ran out of sweeps")
            accelerated = (f"{self.snes.getType()} {how} after {self.evaluations} sweeps "
                           f"(damage change {self.change:.2e})")
            p.D.x.array[:], p.u.x.array[:], lam = start
            if controlled:
                self.displacement.lam = lam
            reason = self._run(self.plain)
            sweeps += self.evaluations
            if reason < 0:
                raise StepFailure(f"staggered damage loop: {accelerated}, and the plain loop "
                                  f"from the step's start {self._failure(reason)}")
            if self.log is not None:
                self.log(f"  staggered damage loop: {accelerated}; the plain loop from the "
                         f"step's start settled it in {self.evaluations} sweeps")
        if reason > 0:
            return sweeps, self.snes_iterations
        raise StepFailure(f"staggered damage loop {self._failure(reason)}")

    def _failure(self, reason: int) -> str:
        """How the last loop stopped, in words."""
        best = min(self.changes, default=np.inf)
        tol = self.problem.scene.solver.damage_tolerance
        if reason == PETSc.SNES.ConvergedReason.DIVERGED_LOCAL_MIN:
            return (f"stopped contracting: the damage change was {self.change:.2e} after "
                    f"{self.evaluations} sweeps, its best {best:.2e}, too slow a fall over the "
                    f"last {STALL_WINDOW} to reach the tolerance {tol:.0e} in "
                    f"{self.problem.scene.solver.max_staggered_iterations} sweeps; the "
                    "staggered scheme cannot settle this step (solver.scheme = \"newton\" "
                    "solves u and damage together; a [control] section follows a snap-back "
                    "with the staggered scheme)")
        if reason == PETSc.SNES.ConvergedReason.DIVERGED_MAX_IT:
            return (f"did not reach the damage tolerance {tol:.0e} in {self.evaluations} "
                    f"sweeps (last change {self.change:.2e}, best {best:.2e})")
        return f"failed after {self.evaluations} sweeps: {_REASONS.get(reason, reason)}"

    def destroy(self) -> None:
        for obj in (self.snes, self.plain, self.x, self.f):
            if obj is not None:
                obj.destroy()


def staggered_step(problem: DamageProblem,
                   solver: DisplacementSolver | ControlledSolver | MonolithicSolver,
                   fixed_point: DamageFixedPoint | None) -> tuple[int, int]:
    """Alternate displacement solves and damage updates until both have converged.

    Returns:
        (staggered iterations, total SNES iterations).

    Raises:
        StepFailure: SNES diverged or the loop hit its iteration limit.
    """
    s = problem.scene.solver
    if problem.elastic:  # no damage to settle: the displacement solve is the step
        return 1, solver.solve()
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


def hold_sweeps(problem: DamageProblem):
    """Yield while a step's solution holds points at a kink away from their damage law
    (more than :data:`HOLD_TOLERANCE`), after moving their held damage to it: the caller
    solves the step again at each yield.

    Raises:
        StepFailure: They still disagree after :data:`HOLD_SWEEPS` solves, or at once where
            every point that disagrees sits at a jump of its law, which no further solve
            closes (the step is cut or handed to dissipation control, as any failed step).
    """
    for _ in range(HOLD_SWEEPS):
        count, gap, open_gap = problem.held_points()
        if count == 0 or gap <= HOLD_TOLERANCE:
            return
        if open_gap <= HOLD_TOLERANCE:
            raise StepFailure(
                f"{count} points held at a kink of the damage law: those still up to "
                f"{gap:.1e} from their law sit where it jumps (the step's solution answers a "
                f"change of {mazars.JUMP_WIDTH:.0e} in their damage with another point's, "
                "a contact's or a friction node's switch), which no held damage settles")
        problem.settle_held_points()
        yield
    count, gap, _ = problem.held_points()
    if count and gap > HOLD_TOLERANCE:
        raise StepFailure(f"{count} points held at a kink of the damage law were still "
                          f"{gap:.1e} from their law after {HOLD_SWEEPS} solves")
