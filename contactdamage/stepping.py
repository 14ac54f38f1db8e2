"""The stepper: one loop that drives a run along its path, step by step.

A path says where the next step goes and what to do when it fails: :class:`LoadPath` drives
the load factor from 0 to 1 (with stretches under dissipation control past a peak, with a
Newton scheme), :class:`ControlPath` a control quantity to ``control.value`` (indirect
displacement control; the load factor is solved for). :class:`Stepper` does what both
share: the predictor from the previous increment, the restore of a failed step, the
commit of a converged one, its history row, the budgets (steps, wall time, creep), and the
state a checkpoint holds (:meth:`Stepper.state`, :mod:`contactdamage.checkpoint`).
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from contactdamage import compat, linear
from contactdamage.energy import EnergyBalance
from contactdamage.problem import DamageProblem
from contactdamage.solver import (
    CoarseStep,
    ControlledSolver,
    DamageFixedPoint,
    DisplacementSolver,
    DissipationControl,
    MonolithicSolver,
    NothingToDissipate,
    Overshoot,
    StepFailure,
    hold_sweeps,
    staggered_step,
)

# Repeated cuts may not shrink a step below this fraction of its nominal size: past it the
# run stops (a step that changes nothing would otherwise "converge" without iterating and
# the stepping go round in circles at a snap-back).
MIN_INCREMENT = 1e-9
# A load-controlled run is at a limit point of its load once its displacement per load factor
# has grown this many times over its initial (elastic) value, or once the parabola through
# its last three steps puts the peak of the load within LIMIT_GAP of the load factor reached:
# a load step that then fails is not cut again. At mu = 0.02 the eccentric blocks spent 90 of
# their 170 s cutting steps below 1.5e-3 of their limit load (docs/stability.md, section 10).
LIMIT_SOFTENING = 20.0
LIMIT_GAP = 5e-3

# A load step that dissipates more than this fraction of the energy stored at its start
# has jumped across a snap-back (LoadPath hands over to dissipation control, at
# ARC_FRACTION of the stored energy a step). The homogeneous block's first damaging step
# dissipates 0.12 of it; the weak-band bar's jump twelve times it.
JUMP_FRACTION = 0.5
# A step that damages and leaves the energy balance missing more than this fraction of the
# external work has jumped (a far branch reached by a load step): the run says so. On a path
# the balance holds to 1.5e-2 at worst (the Brazilian test's steepest drop,
# docs/stability.md); elastic Hertz's first contact step misses 5 % (the trapezoidal work of
# its stiffening force), which is why only a step that dissipates is judged.
JUMP_WARNING = 0.05
ARC_FRACTION = 0.02

# A run creeps, and stops, when its last CREEP_WINDOW converged steps together made less
# than CREEP_FRACTION of one nominal step (Progress): 429 steps at 4e-6 of the load had
# taken 6.5 minutes to go nowhere (docs/stability.md). It stops too when each of them stayed
# at the size that solver.max_step_cuts halvings leave one step, below which that step would
# have given up: cuts that failures spread over many steps (the gradient punch on a base of
# friction 0.1 took 180 steps at 1/512 of its nominal dissipation, one failed try between
# every two, and 120 s, to move 0.17 of a load step, docs/stability.md, 17).
CREEP_WINDOW = 50
CREEP_FRACTION = 0.05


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
    # Energies (J, J/m in 2D; contactdamage.energy): the work of the loads, supports and
    # moving obstacles, the bulk's and the contact springs' stored energy, the dissipation.
    external_work: float = math.nan
    stored_energy: float = math.nan
    contact_energy: float = math.nan
    damage_dissipation: float = math.nan
    friction_dissipation: float = math.nan
    energy_error: float = math.nan  # |W - Psi - Psi_c - Phi_d - Phi_f| / |W|
    held_points: int = 0  # points held at a kink of the damage law (mazars.CyclingPoints)
    held_gap: float = 0.0  # the largest gap between a held damage and its law


@dataclass
class RunResult:
    """How a run ended."""

    converged: bool
    reason: str
    history: list[StepRecord] = field(default_factory=list)
    cuts: int = 0
    linear: linear.SolveCounts = field(default_factory=linear.SolveCounts)
    warnings: list[str] = field(default_factory=list)
    lag_energy: float = 0.0  # IMPL-EX: the lags of the steps that snapped through, summed


# --- words for a stop ---------------------------------------------------------------------

def _jump_warning(record: StepRecord, before: StepRecord | None, solver) -> str:
    """Words for a converged step (after the step ``before``) whose energy balance says the
    path jumped ("" if it did not): it dissipated by damage, and more than
    :data:`JUMP_WARNING` of the external work is unaccounted for."""
    dissipated = record.damage_dissipation - (before.damage_dissipation if before else 0.0)
    if not (record.energy_error > JUMP_WARNING and dissipated > 0):  # NaN: no balance
        return ""
    if solver.scheme in ("staggered", "implex"):
        hint = ('solver.scheme = "newton" follows it with dissipation control (local and '
                "gradient models), or [control] with the staggered scheme")
    else:
        hint = 'solver.path = "auto" lets dissipation control follow it'
    return (f"the energy balance misses {100 * record.energy_error:.0f} % of the external work "
            f"from step {record.step} (load factor {record.load_factor:.6g}) on: that step "
            f"jumped across a snap-back, so the curve after it is not a path; {hint}")


def _limit_point(history: list[StepRecord]) -> str:
    """Why the last converged steps of a load-controlled run sit at a limit point of the load
    ("" if they do not): beyond the peak of a prescribed load there is no equilibrium.

    Two signs: the displacement per load factor has grown :data:`LIMIT_SOFTENING` times over
    its initial value, or the parabola λ(u) through the last three steps has its maximum
    ahead of them, within :data:`LIMIT_GAP` of the load factor reached (near a smooth limit
    point λ* - λ falls with the square of u* - u).
    """
    if len(history) < 3:
        return ""
    first, before, last = history[0], history[-2], history[-1]
    dlam = last.load_factor - before.load_factor
    if first.load_factor <= 0 or dlam <= 0:
        return ""
    initial = abs(first.displacement / first.load_factor)
    now = abs((last.displacement - before.displacement) / dlam)
    if initial > 0 and now >= LIMIT_SOFTENING * initial:
        return (f"the displacement per load factor had grown to {now / initial:.0f} times its "
                f"initial value")
    lam = np.array([r.load_factor for r in history[-3:]])
    u = np.array([r.displacement for r in history[-3:]])
    span = u[-1] - u[0]
    if not (np.all(np.diff(lam) > 0) and span != 0 and np.all(np.diff(u) * span > 0)):
        return ""
    a, b, c = np.polyfit((u - u[0]) / span, lam, 2)  # in s = (u - u0) / span, s = 1 last
    if a >= 0 or -b / (2 * a) <= 1.0:
        return ""  # no maximum, or it is behind the last step
    peak = c - b * b / (4 * a)
    if peak - lam[-1] > LIMIT_GAP * lam[-1]:
        return ""
    return (f"the parabola through the last three steps peaks at load factor {peak:.5g}, "
            f"{(peak - lam[-1]) / lam[-1]:.1e} above the last one")


def _limit_point_hint(history: list[StepRecord], why: str | None = None) -> str:
    """A hint for a load-controlled run that stops at a limit point of its load (``why``:
    :func:`_limit_point` of ``history``, if the caller has it already)."""
    why = _limit_point(history) if why is None else why
    if not why:
        return ""
    return (f"; {why}: the load is at its limit point near load factor "
            f"{history[-1].load_factor:.5g}, past which a prescribed load has no equilibrium "
            "(solver.scheme = \"newton\" follows the path past it under dissipation control; "
            "docs/solver.md)")


def _snap_back_hint(history: list[StepRecord]) -> str:
    """A hint for a failure past the peak load, where a snap-back is the likely cause."""
    forces = [abs(r.force) for r in history]
    # Past the peak: the force fell over the last two steps, by more than rounding.
    if len(forces) < 3 or not forces[-1] < forces[-2] < forces[-3] \
            or forces[-1] >= 0.995 * max(forces):
        return ""
    return (f"; the force had fallen to {100 * forces[-1] / max(forces):.0f} % of its peak, "
            "so this is likely a snap-back, which displacement control cannot follow "
            "(indirect control, a [control] section, can; docs/solver.md)")


def _stop_hint(history: list[StepRecord]) -> str:
    """What a load-controlled run's stop looks like: a snap-back past the peak, or a limit
    point at it ("" when neither)."""
    return _snap_back_hint(history) or _limit_point_hint(history)


def _frozen_damage_hint(history: list[StepRecord]) -> str:
    """A hint for an IMPL-EX step whose displacement solve fails: with the damage frozen
    that solve is the contact and friction problem of an elastic body."""
    d_max = history[-1].D_max if history else 0.0
    return (f"; IMPL-EX solves each step with its damage frozen (D_max {d_max:.3g}), so it is "
            "the contact and friction solve alone that failed: where nearly every contact "
            "node slips and only a point support or a few sticking nodes resist a body's "
            "sliding, Newton can slide it to and fro (docs/stability.md, 16)")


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


def _budget_spent(s, steps: int, elapsed: float) -> str:
    """Why the run must stop now ("" to go on): the step budget or the wall-time limit."""
    if steps >= s.max_steps:
        return f"the step budget (solver.max_steps = {s.max_steps}) is spent"
    if s.max_wall_time > 0 and elapsed > s.max_wall_time:
        return f"the wall-time limit (solver.max_wall_time = {s.max_wall_time:g} s) is reached"
    return ""


class Progress:
    """How far the last steps took a run, each relative to its nominal step: tells a run
    that creeps (converged steps that stay cut to a sliver of their size) from one that
    moves.

    A load step's size is its load increment over ``1 / loading.steps``; a
    dissipation-controlled step's, its dissipation over the one it was given when
    dissipation control began; a control step's, its control increment over the nominal one.
    """

    def __init__(self, window: int = CREEP_WINDOW, max_cuts: int | None = 6):
        self.sizes: collections.deque[float] = collections.deque(maxlen=window)
        self.max_cuts = max_cuts

    def add(self, size: float) -> None:
        self.sizes.append(abs(size))

    def creeping(self) -> str:
        """Why the run must stop ("" to go on): its last steps together made less than
        :data:`CREEP_FRACTION` of one nominal step, or each of them stayed at or below the
        size ``max_cuts`` halvings leave one step (``solver.max_step_cuts``; None: steps
        sized by something else than cuts, IMPL-EX's lag, are not judged so)."""
        window = self.sizes.maxlen
        if len(self.sizes) < window:
            return ""
        total, largest = sum(self.sizes), max(self.sizes)
        if total < CREEP_FRACTION:
            return (f"no progress: the last {window} steps together made {total:.2g} of one "
                    f"nominal step (each cut to {largest:.1e} of it or less)")
        # 1 % over the floor: a dissipation-controlled step meets its share to 1 %.
        if self.max_cuts is not None and largest <= 1.01 * 0.5 ** self.max_cuts:
            return (f"no progress: each of the last {window} steps stayed cut to {largest:.1e} "
                    f"of a nominal step or less, where {self.max_cuts} cuts "
                    f"(solver.max_step_cuts) would have stopped a single step; together they "
                    f"made {total:.2g} of one")
        return ""


# --- the paths ----------------------------------------------------------------------------

class LoadPath:
    """The load factor from 0 to 1 with adaptive steps.

    With a Newton scheme and ``solver.path = "auto"``, a load step that fails once damage
    has begun hands over to dissipation control (:class:`~contactdamage.solver.
    DissipationControl`): each step then dissipates a prescribed energy and the load factor
    follows, falling where the path snaps back, until it reaches 1 again; load control
    takes over again for a step whenever the load factor has risen twice in a row.

    Its attributes named in :attr:`STATE` are where it is at the last converged step (a
    checkpoint holds them); :attr:`target` is the load factor of the step being solved.
    """

    STATE = ("step", "lam", "lam_increment", "dlam", "total_cuts", "dissipated", "dtau",
             "dtau_increment", "dtau_nominal", "rising", "followed", "elastic_at",
             "elastic_cuts", "lag_share")

    def __init__(self, problem: DamageProblem, log: Callable[[str], None]):
        self.problem = problem
        self.log = log
        self.solver = (MonolithicSolver(problem) if problem.monolithic
                       else DisplacementSolver(problem))
        # No damage to settle (Newton solves it with u; an elastic body has none).
        self.fixed_point = (None if problem.newton or problem.implex or problem.elastic
                            else DamageFixedPoint(problem, self.solver, log=log))
        self.arc = (DissipationControl(problem, self.solver) if problem.dissipation_control
                    else None)
        self.end_reason = "reached load factor 1"
        self.nominal = 1.0 / problem.scene.loading.steps
        # Only a prescribed force has a limit point (a prescribed displacement has none).
        loading = problem.scene.loading
        self.force_load = loading.kind == "pressure" and loading.ramp_to >= 1.0
        self.stages = problem.load_stages()
        self.step, self.lam, self.lam_increment, self.dlam = 0, 0.0, 0.0, self.nominal
        self.cuts_in_a_row = self.total_cuts = 0
        # Dissipation control: the dissipation of the steps so far, this step's, the last
        # step's, and the one a step was given when dissipation control began.
        self.dissipated = self.dtau = self.dtau_increment = self.dtau_nominal = 0.0
        self.rising = 0  # load factor rises in a row under dissipation control
        self.followed = False  # the last step was dissipation-controlled
        self.elastic_at = -1.0  # where dissipation control last found nothing to dissipate
        self.elastic_cuts = 0  # the load-step cuts in a row when it did
        self.target = 0.0
        self.controlled = False  # the step being solved is dissipation-controlled
        self.lag_share = 0.0  # IMPL-EX: the last step's lag over its tolerance
        self._step_dissipation = 0.0

    def finished(self) -> bool:
        return not self.lam < 1.0 - 1e-12

    def stop_reason(self, spent: str, creeping: bool, history: list[StepRecord]) -> str:
        reason = f"stopped at load factor {self.lam:.6g}: {spent}"
        if creeping and self.problem.implex:
            reason += ("; IMPL-EX's steps stayed short to keep the lag of the extrapolated "
                       "damage within solver.implex_tolerance (a larger one takes longer "
                       "steps, less accurately; docs/solver.md)")
        elif creeping and not (self.controlled or self.dtau > 0):
            # Not under dissipation control (dtau: also where a restart stops at once),
            # which follows a snap-back already: there the failure of the last cut try,
            # which Stepper.run adds, says more.
            reason += (_snap_back_hint(history) if self.problem.newton else
                       "; the staggered loop cannot settle this stretch of the path "
                       "(solver.scheme = \"newton\" solves u and damage together; a "
                       "[control] section follows a snap-back with the staggered scheme)")
        return reason

    def begin(self) -> float:
        """Set the step's load factor; returns the predictor's multiple of the last
        increment (0: none)."""
        self.controlled = self.dtau > 0
        if self.controlled:
            # Extrapolate a dissipation-controlled step only; the first one starts from
            # the converged state and lets the constraint find the load factor.
            ratio = min(self.dtau / self.dtau_increment, 2.0) if self.followed else 0.0
            self.target = self.lam + ratio * self.lam_increment
        else:
            self.target = min([1.0, self.lam + self.dlam]
                              + [x for x in self.stages if x > self.lam + 1e-12])
            ratio = (self.target - self.lam) / self.lam_increment if self.lam_increment else 0.0
        self.problem.set_load(self.target)
        # No predictor where a new stage of the load program starts.
        new_stage = any(abs(self.lam - x) <= 1e-12 for x in self.stages)
        return ratio if ratio > 0 and not new_stage else 0.0

    def solve(self) -> tuple[int, int]:
        """Solve the step; returns (staggered iterations, SNES iterations)."""
        p = self.problem
        if p.implex and not p.elastic:
            growth = self.target - self.lam
            p.extrapolate_damage(growth / self.lam_increment if self.lam_increment > 0 else 0.0)
            snes_its = self.solver.solve()
            p.implicit_damage()
            return 1, snes_its
        if not self.controlled:
            iterations, snes_its = staggered_step(p, self.solver, self.fixed_point)
            for _ in hold_sweeps(p):
                more, its = staggered_step(p, self.solver, self.fixed_point)
                iterations += more
                snes_its += its
            return iterations, snes_its
        # An elastic stretch is called once at a load factor: back there (a load step
        # failed or jumped since) the constraint has the last word.
        self.arc.max_load_change = math.inf if self.elastic_at == self.lam else self.nominal
        self.target, snes_its = self.arc.solve(self.target, self.dtau)
        for _ in hold_sweeps(p):
            self.target, its = self.arc.solve(self.target, self.dtau)
            snes_its += its
        if self.target > 1.0:  # past the end: finish the last stretch under load control
            raise Overshoot("the dissipation-controlled step overshot load factor 1")
        return 1, snes_its

    def failed(self, failure: StepFailure, history: list[StepRecord]) -> str:
        """Decide how to go on after a failed step (restored): "" to try again, else why
        the run stops."""
        p, s = self.problem, self.problem.scene.solver
        if isinstance(failure, Overshoot):
            self.dtau, self.dlam = 0.0, 1.0 - self.lam
            self.log("  dissipation control overshot the end: load control for the last step")
            return ""
        if isinstance(failure, NothingToDissipate):
            if self.elastic_at != self.lam:
                self.dlam = self.nominal
            self.dtau, self.elastic_at, self.elastic_cuts = 0.0, self.lam, self.cuts_in_a_row
            self.log(f"  {failure}: load control from here")
            return ""
        if (not self.controlled and self.arc is not None and not isinstance(failure, CoarseStep)
                and (self.elastic_at != self.lam or self.cuts_in_a_row > self.elastic_cuts)
                and p.largest(p.state.committed.D) > 1e-9):
            # The peak, or a snap-back: let the dissipation drive the step instead.
            self.dtau = self.dtau_nominal = max(0.5 * self.dtau_increment,
                                                1e-3 * self.dissipated, 1e-12)
            self.log(f"  {failure}; dissipation control from here, {self.dtau:.4g} J/m a step")
            return ""
        limit = _limit_point(history) if not self.controlled and self.force_load else ""
        if limit:
            # Cutting would only creep up to a load the scene cannot pass.
            return (f"load step from load factor {self.lam:.6g} failed: {failure}"
                    f"{_limit_point_hint(history, limit)}")
        self.cuts_in_a_row += 1
        size = (self.dtau / max(self.dtau_increment, self.dtau) if self.controlled
                else self.dlam / self.nominal)
        how = _give_up(size, self.cuts_in_a_row, self.total_cuts, s.max_step_cuts)
        if how:
            return (f"{'dissipation-controlled' if self.controlled else 'load'} step from load "
                    f"factor {self.lam:.6g} failed {how}: {failure}"
                    f"{self._hint(failure, history)}")
        self.total_cuts += 1  # the cuts made, not the failure that ends the run
        if self.controlled:
            self.dtau /= 2
            self.log(f"  cut: {failure}; retrying with dissipation {self.dtau:.4g} J/m")
        else:
            self.dlam /= 2
            self.log(f"  cut: {failure}; retrying with load increment {self.dlam:.4g}")
        return ""

    def _hint(self, failure: StepFailure, history: list[StepRecord]) -> str:
        """What the stop of a load step that failed looks like ("" under dissipation
        control)."""
        if self.controlled:
            return ""
        if self.problem.implex and not isinstance(failure, CoarseStep):
            return _frozen_damage_hint(history)
        return _stop_hint(history)

    def jumped(self, stored: float) -> bool:
        """Whether the converged step jumped across a snap-back (it released half the
        energy ``stored`` at its start or more through damage: a far branch, not a step
        along the path); dissipation control then takes the step again.

        Raises:
            StepFailure: It jumped where dissipation control has just found nothing to
                dissipate: the load step is cut instead.
        """
        self._step_dissipation = self.problem.step_dissipation() if self.arc is not None else 0.0
        if (self.controlled or self.arc is None or stored <= 0
                or self._step_dissipation <= JUMP_FRACTION * stored):
            return False
        if self.elastic_at == self.lam and self.cuts_in_a_row <= self.elastic_cuts:
            # Dissipation control found nothing to dissipate from here: handing the step
            # back to it would go round in circles; cut the load step instead (failed()).
            raise StepFailure(f"the step to load factor {self.target:.6g} jumped across a "
                              f"snap-back ({self._step_dissipation:.4g} J/m dissipated of "
                              f"the {stored:.4g} stored), and dissipation control found "
                              "nothing to dissipate from its start")
        self.dtau = self.dtau_nominal = ARC_FRACTION * stored
        self.log(f"  the step to load factor {self.target:.6g} dissipated "
                 f"{self._step_dissipation:.4g} J/m of the {stored:.4g} stored: dissipation "
                 f"control from here, {self.dtau:.4g} J/m a step")
        return True

    def accept(self, iterations: int, snes_its: int, stored: float) -> float:
        """Move on past the converged, committed step; returns its size for :class:`Progress`.

        Args:
            iterations, snes_its: The step's staggered and SNES iterations.
            stored: The energy stored at the step's start (the cap of a dissipation step).
        """
        s = self.problem.scene.solver
        self.step += 1
        self.lam_increment = self.target - self.lam
        self.lam = self.target
        self.cuts_in_a_row = 0
        self.followed = self.controlled
        self.dissipated += self._step_dissipation
        self.dtau_increment = self._step_dissipation
        if self.controlled:
            size = self._step_dissipation / self.dtau_nominal
            # Loading again, with little damage: the load factor takes over again.
            self.rising = self.rising + 1 if self.lam_increment >= 0.5 * self.nominal else 0
            if snes_its <= s.growth_iterations:
                if self.dtau >= self.dtau_nominal:
                    # A full step that converged easily: the nominal step grows, up to
                    # ARC_FRACTION of the stored energy (where a jump hands over). One set
                    # small where a load step failed would otherwise stay small along the
                    # whole softening branch: 900 steps of 0.1 % on a crushing cylinder.
                    self.dtau_nominal = max(self.dtau_nominal,
                                            min(2 * self.dtau_nominal, ARC_FRACTION * stored))
                self.dtau = min(2 * self.dtau, self.dtau_nominal)  # back after cuts
            if self.rising >= 2:
                self.dtau, self.dlam = 0.0, min(self.nominal, self.lam_increment)
        else:
            size = self.lam_increment / self.nominal
            if self.problem.implex:
                # The lag of a step along a smooth path grows as its square: the next step
                # is sized to lag 0.8 of the tolerance, within half to twice this one.
                grow = 0.9 / math.sqrt(self.lag_share) if self.lag_share > 0 else 2.0
                self.dlam = min(self.nominal, self.lam_increment * min(max(grow, 0.5), 2.0))
            elif iterations <= s.growth_iterations:
                self.dlam = min(self.nominal, 2 * self.dlam)
        return size

    def control(self) -> float:
        """The control column of the step just accepted (none: NaN)."""
        return math.nan

    def line(self, record: StepRecord) -> str:
        return (f"step {record.step:4d}  load {record.load_factor:8.5f}  "
                f"stag {record.staggered_iterations:3d}  snes {record.snes_iterations:3d}  "
                f"D_max {record.D_max:.4f}  F {record.force:.5e} N  "
                f"t {record.wall_time_s:7.2f} s"
                f"{'  (dissipation control)' if self.controlled else ''}")

    def ended(self, record: StepRecord) -> str:
        """Why the run ends after this step although the path goes on ("" : it goes on)."""
        return ""

    def exchange_state(self, store) -> None:
        """What the path's solvers carry from step to step (nothing here)."""

    def linear_contexts(self) -> tuple:
        return (*self.solver.linear_contexts(), *((self.arc.kept,) if self.arc else ()))

    def destroy(self) -> None:
        for obj in (self.fixed_point, self.arc, self.solver):
            if obj is not None:
                obj.destroy()


class ControlPath:
    """A control quantity from 0 to ``control.value`` with adaptive steps.

    Under indirect displacement control each step raises the control target, and the load
    factor is solved for (it may fall past the peak: a snap-back). The predictor scales the
    previous increment of ``u`` and of the load factor to the new control increment. The
    run ends once the control reaches its value, or once the load factor or the force fell
    below ``control.min_load_fraction`` of its peak (the specimen is broken).
    """

    STATE = ("step", "c", "dc", "c_increment", "lam", "lam_increment", "lam_peak",
             "force_peak", "total_cuts")

    def __init__(self, problem: DamageProblem, log: Callable[[str], None]):
        self.problem = problem
        self.log = log
        ctl = problem.scene.control
        self.solver = DisplacementSolver(problem)
        self.controlled = ControlledSolver(problem, self.solver)
        self.fixed_point = (None if problem.elastic  # its step is the displacement solve
                            else DamageFixedPoint(problem, self.controlled, log=log))
        self.incremental = ctl.kind == "strain_increment"  # the target is each step's increment
        self.controlled.start_step()
        self.end_reason = f"reached the control value {ctl.value:.6g}"
        self.sign = 1.0 if ctl.value > 0 else -1.0
        self.final = abs(ctl.value)
        self.nominal = self.final / ctl.steps
        self.dc, self.c, self.c_increment = self.nominal, 0.0, 0.0  # along the control's sign
        self.lam = self.lam_increment = self.lam_peak = self.force_peak = 0.0
        self.step = self.cuts_in_a_row = self.total_cuts = 0
        self.c_target = self.target = 0.0

    def finished(self) -> bool:
        return not self.c < self.final * (1 - 1e-12)

    def stop_reason(self, spent: str, creeping: bool, history: list[StepRecord]) -> str:
        return f"stopped at control {self.sign * self.c:.6g}: {spent}"

    def begin(self) -> float:
        self.c_target = min(self.final, self.c + self.dc)
        self.controlled.target = (self.c_target - self.c if self.incremental
                                  else self.sign * self.c_target)
        ratio = (self.c_target - self.c) / self.c_increment if self.c_increment > 0 else 0.0
        # The predictor: u and the load factor follow the previous increment.
        self.controlled.lam = self.target = self.lam + ratio * self.lam_increment
        self.problem.set_load(self.target)
        return ratio

    def solve(self) -> tuple[int, int]:
        return staggered_step(self.problem, self.controlled, self.fixed_point)

    def failed(self, failure: StepFailure, history: list[StepRecord]) -> str:
        self.cuts_in_a_row += 1
        how = _give_up(self.dc / self.nominal, self.cuts_in_a_row, self.total_cuts,
                       self.problem.scene.solver.max_step_cuts)
        if how:
            return f"control step to {self.sign * self.c_target:.6g} failed {how}: {failure}"
        self.total_cuts += 1  # the cuts made, not the failure that ends the run
        self.dc /= 2
        self.log(f"  cut: {failure}; retrying with control increment {self.dc:.4g}")
        return ""

    def jumped(self, stored: float) -> bool:
        return False

    def accept(self, iterations: int, snes_its: int, stored: float) -> float:
        self.controlled.start_step()
        self.step += 1
        self.c_increment, self.c = self.c_target - self.c, self.c_target
        self.lam_increment, self.lam = self.controlled.lam - self.lam, self.controlled.lam
        self.lam_peak = max(self.lam_peak, self.lam)
        self.cuts_in_a_row = 0
        if iterations <= self.problem.scene.solver.growth_iterations:
            self.dc = min(self.nominal, 2 * self.dc)
        return self.c_increment / self.nominal

    def control(self) -> float:
        return self.sign * self.c if self.incremental else self.controlled.measure()

    def line(self, record: StepRecord) -> str:
        return (f"step {record.step:4d}  control {record.control:.5e}  "
                f"load {record.load_factor:8.5f}  stag {record.staggered_iterations:3d}  "
                f"snes {record.snes_iterations:3d}  D_max {record.D_max:.4f}  "
                f"F {record.force:.5e} N  t {record.wall_time_s:7.2f} s")

    def ended(self, record: StepRecord) -> str:
        # Broken: under displacement loading the force falls while the load factor may
        # grow again with the residual stiffness; under pressure the two are the same.
        self.force_peak = max(self.force_peak, abs(record.force))
        fraction = self.problem.scene.control.min_load_fraction
        for name, value, peak in (("load factor", self.lam, self.lam_peak),
                                  ("force", abs(record.force), self.force_peak)):
            if value < fraction * peak:  # a negative lam counts too
                return (f"the {name} fell below {100 * fraction:g} % of its peak "
                        f"({value:.4g} of {peak:.4g}) at control {record.control:.6g}")
        return ""

    def exchange_state(self, store) -> None:
        """The load-factor iteration's memory (its secant slope)."""
        slope = self.controlled.slope
        slope = store.number("control_slope", math.nan if slope is None else slope)
        if store.reading:
            self.controlled.slope = None if math.isnan(slope) else slope
            self.controlled.start_step()  # the reference of a strain_increment step

    def linear_contexts(self) -> tuple:
        return self.solver.linear_contexts()

    def destroy(self) -> None:
        if self.fixed_point is not None:
            self.fixed_point.destroy()
        self.solver.destroy()


# IMPL-EX: a halved step's lag, over its tolerance, must be at most this share of the full
# step's for it to be cut again (a lag that does not fall with the step is the start's).
LAG_FALL = 0.7


# --- the stepper --------------------------------------------------------------------------

class Stepper:
    """Drives a problem along its path (:class:`LoadPath`, or :class:`ControlPath` for a
    scene with ``[control]``) with adaptive steps.

    A step that fails is restored to the last converged state and cut in half (or handed
    to dissipation control, as the path decides); after ``solver.max_step_cuts`` cuts in a
    row, or when the run creeps or spends its step or wall-time budget, it stops and says
    why.

    Args:
        problem: The problem to solve.
        log: Where progress lines go (rank 0 only).
    """

    def __init__(self, problem: DamageProblem, log: Callable[[str], None] = print):
        self.problem = problem
        self.log = log
        self.path = (ControlPath(problem, log) if problem.scene.control is not None
                     else LoadPath(problem, log))
        self.balance = EnergyBalance(problem)
        self.u = compat.petsc_vec(problem.u)
        self.u_prev = self.u.copy()        # converged displacement of the last step
        self.increment = self.u.copy()     # its increment, the predictor of the next step
        self.increment.zeroEntries()
        # IMPL-EX sizes its steps by the lag of its extrapolation, not by cuts after
        # failures: 50 steps below 1/64 are its way along a peak (the local punch).
        lag_sized = problem.implex and not problem.elastic
        self.progress = Progress(max_cuts=None if lag_sized else
                                 problem.scene.solver.max_step_cuts)
        self.history: list[StepRecord] = []
        self.elapsed = 0.0  # wall time of the run before this process took it up
        self.lag = 0.0  # IMPL-EX: the lag energy of the steps taken above the tolerance
        self._last_share = math.inf  # the lag over its tolerance of the last try
        self._lag_warning = ""
        self._start = time.perf_counter() - self.elapsed

    def run(self, on_step: Callable[[StepRecord], None],
            attempt: Callable[[], None] | None = None) -> RunResult:
        """Step until the path ends or the run must stop.

        Args:
            on_step: Called after each converged step (output is written there).
            attempt: Called (collectively) before every attempt at a step, converged or
                cut; it may raise to end the run there (a signal: a failing step can take
                minutes of cuts, longer than a batch system waits after its SIGTERM).

        Returns:
            How the run ended; every converged step has been passed to ``on_step``.
        """
        p, path = self.problem, self.path
        s = p.scene.solver
        result = RunResult(converged=True, reason=path.end_reason, history=self.history)
        last_cut = ""  # the failure of the last try that was cut, for a creeping run's stop
        began = time.perf_counter()  # the wall-time limit is this process's
        start = self._start = began - self.elapsed  # the history's clock: the whole run's
        try:
            while not path.finished():
                if attempt is not None:
                    attempt()
                creeping = self.progress.creeping()
                spent = _budget_spent(s, path.step, time.perf_counter() - began) or creeping
                if spent:
                    result.converged = False
                    result.reason = path.stop_reason(spent, bool(creeping), self.history)
                    if creeping and last_cut:
                        result.reason += f"; the last try cut: {last_cut}"
                    break
                self.u_prev.copy(self.u)
                ratio = path.begin()
                if ratio:
                    self.u.axpy(ratio, self.increment)
                compat.scatter_forward(p.u)
                p.begin_step(path.lam, path.target)
                try:
                    iterations, snes_its = path.solve()
                    self._check_step_size()
                    jumped = path.jumped(self.balance.stored)
                except StepFailure as failure:
                    self._restore()
                    stop = path.failed(failure, self.history)
                    last_cut = str(failure)
                    if stop:
                        result.converged = False
                        result.reason = stop
                        break
                    continue
                if jumped:
                    self._restore()
                    continue
                p.commit_history()
                self.u.copy(self.increment)
                self.increment.axpy(-1.0, self.u_prev)
                self.u.copy(self.u_prev)
                self.progress.add(path.accept(iterations, snes_its, self.balance.stored))
                record = self._record(iterations, snes_its, time.perf_counter() - start)
                self.history.append(record)
                self.log(path.line(record))
                if not result.warnings:
                    jump = _jump_warning(record, self.history[-2] if len(self.history) > 1
                                         else None, p.scene.solver)
                    if jump:
                        result.warnings.append(jump)
                        self.log("  warning: " + jump)
                on_step(record)
                ended = path.ended(record)
                if ended:
                    result.reason = ended
                    break
        except Exception as err:
            if hasattr(err, "step_cuts"):  # a signal's exception: cuts for its summary
                err.step_cuts = path.total_cuts
            raise
        finally:
            result.cuts = path.total_cuts
            result.lag_energy = self.lag
            if self._lag_warning:
                result.warnings.append(self._lag_warning)
            result.linear = linear.total(*path.linear_contexts())
        return result

    def _check_step_size(self) -> None:
        """Raise :class:`CoarseStep` if the step just solved is too coarse for
        ``solver.energy_tolerance`` (nothing to check when it is 0). Collective."""
        tolerance = self.problem.scene.solver.energy_tolerance
        if tolerance > 0:
            coarse = self.balance.step_too_coarse(tolerance)
            if coarse:
                raise CoarseStep(coarse)
        if self.problem.implex and not self.problem.elastic:
            self._check_lag()  # last: it counts the lag of a step it takes

    def _check_lag(self) -> None:
        """IMPL-EX: raise :class:`CoarseStep` if the step lags its point law by more than
        ``solver.implex_tolerance`` of the dissipation and a shorter step lags less.

        Where halving the step did not cut the lag's share of the tolerance to
        :data:`LAG_FALL` of itself, or the step has been cut ``solver.max_step_cuts`` times,
        the lag is the start's: the point law at the last step's displacement is already
        that far from its damage, which no step however short is rid of (the path snaps
        through; under load control the body jumps). The step is taken, its lag counted
        (:attr:`lag`) and warned of once: a lag never stops the run."""
        s = self.problem.scene.solver
        lag, measure = self.balance.lag(s.implex_tolerance)
        share = lag / (s.implex_tolerance * measure) if lag > 0 else 0.0
        if share <= 1:
            self._last_share = math.inf
            self.path.lag_share = share
            return
        if share < LAG_FALL * self._last_share and self.path.cuts_in_a_row < s.max_step_cuts:
            self._last_share = share
            raise CoarseStep(f"the extrapolated damage lags the point law by {lag:.3g} J, "
                             f"above solver.implex_tolerance = {s.implex_tolerance:g} of the "
                             f"{measure:.3g} J dissipated")
        self._last_share = math.inf
        # A snap-through: the next step at twice this one's size, as cutting does not help
        # and the extrapolated growth of each step scales with its size.
        self.path.lag_share = 0.0
        self.lag += lag
        if not self._lag_warning:
            self._lag_warning = (
                f"at load factor {self.path.target:.6g} the extrapolated damage lags the point "
                f"law by {lag:.3g} J ({lag / measure:.2g} of the dissipation), and a shorter "
                "step lags as much: the path snaps through here and IMPL-EX spreads the jump "
                "over the next steps (lag_energy in summary.json sums such steps' lags)")
            self.log("  warning: " + self._lag_warning)

    def _restore(self) -> None:
        """Back to the last converged step after a failed one, its load included."""
        self.problem.restore_step(self.u_prev)
        self.problem.set_load(self.path.lam)

    def _record(self, iterations: int, snes_its: int, wall_time: float) -> StepRecord:
        """The history row of a converged, committed step (collective)."""
        p = self.problem
        disp, force = p.load_point()
        d_max = p.largest(p.state.committed.D)
        e = self.balance.record()
        held, gap, _ = p.held_points()
        return StepRecord(self.path.step, self.path.lam, disp, force, iterations, snes_its,
                          d_max, wall_time, self.path.control(), e.external_work,
                          e.stored_energy, e.contact_energy, e.damage_dissipation,
                          e.friction_dissipation, e.error, held, gap)

    def exchange_state(self, store, history: list[StepRecord] | None = None) -> None:
        """Hand what continues the run from its last converged step to a
        :class:`~contactdamage.checkpoint.StateWriter`, or take it up from a
        :class:`~contactdamage.checkpoint.StateReader` with the ``history`` rows before it
        (not in the checkpoint: ``history.csv`` holds them). Any ranks, the same scene."""
        p, path = self.problem, self.path
        store.function("u", p.u)
        store.vector("increment", self.increment, p.V)
        p.exchange_state(store)
        self.balance.exchange_state(store)
        for k, v in store.number("path", {k: getattr(path, k) for k in path.STATE}).items():
            setattr(path, k, v)
        path.exchange_state(store)
        sizes = store.number("progress", list(self.progress.sizes))
        elapsed = store.number("elapsed", time.perf_counter() - self._start)
        self.lag = store.number("lag_energy", self.lag)
        if store.reading:
            self.u.copy(self.u_prev)
            self.progress.sizes.extend(sizes)
            self.history[:] = history
            self.elapsed = elapsed
            p.set_load(path.lam)

    def destroy(self) -> None:
        self.path.destroy()
        self.balance.destroy()
        self.u_prev.destroy()
        self.increment.destroy()


def run_steps(problem: DamageProblem, on_step: Callable[[StepRecord], None],
              log: Callable[[str], None] = print,
              attempt: Callable[[], None] | None = None) -> RunResult:
    """Run a problem along its path (a :class:`Stepper` made and destroyed for the run).

    Args:
        problem: The problem to solve.
        on_step: Called after each converged step (output is written there).
        log: Where progress lines go (rank 0 only).
        attempt: Called before every attempt at a step (see :meth:`Stepper.run`).

    Returns:
        How the run ended; every converged step has been passed to ``on_step``.
    """
    stepper = Stepper(problem, log)
    try:
        return stepper.run(on_step, attempt)
    finally:
        stepper.destroy()


