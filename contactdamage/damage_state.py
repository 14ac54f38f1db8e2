"""The Mazars state at the quadrature points of every body: strains in, damage and tangents
out, trial against committed.

:class:`DamageState` is the one place the point history lives (the ``QuadratureMap`` pattern
of dolfinx_materials): the finite-element problem evaluates the strains at the points and
hands them in, and reads back the damage and, under a Newton scheme, its tangents. A load
step works on the trial state; :meth:`DamageState.commit` accepts it once the step has
converged, :meth:`DamageState.restore` drops it when the step is retried. Free of DOLFINx:
its arrays are indexed by point, cell-major (cell ``c``, point ``q`` at ``c * nq + q``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

from contactdamage import mazars

# What the Newton schemes need of the point law: nothing (staggered), dD/dε (the local
# model), or dD/dε and dD/dε̄ with dε̃/dε (the gradient model's monolithic Newton).
TANGENTS = ("none", "local", "driven")


class Body(Protocol):
    """A body's points: its name, material and indices into the point arrays."""

    name: str
    params: mazars.MazarsParameters
    points: np.ndarray


class DamageState:
    """Trial and committed Mazars history at the points of every body.

    Args:
        bodies: Each body's material and point indices (together they cover the points).
        num_points: Number of points (owned and ghost cells of this rank).
        hypothesis: The strain state of the model (:data:`mazars.STRAIN_STATES`).
        tangents: What :meth:`update` computes besides D, one of :data:`TANGENTS`.
        kink_tolerance: ``solver.kink_tolerance`` of the points held at a kink of the law
            (:class:`mazars.CyclingPoints`; Newton schemes only).

    Attributes:
        committed: The history of the last converged step.
        trial: The state of the step being solved.
        eps_eq: The local equivalent strain at the last :meth:`measure`.
        cap: The largest damage at each point (its body's ``D_max``).
        cycling: The points held at a kink of the damage law (Newton schemes), else None.
        G: dD/dε at fixed driving strain, (N, d, d), at the last :meth:`update` (Newton
            schemes), else None.
        H: dD/dε̄ at fixed ε, (N,) (the monolithic Newton), else None.
        N: dε̃/dε, (N, d, d) (the monolithic Newton), else None.
    """

    def __init__(self, bodies: Sequence[Body], num_points: int, hypothesis: str,
                 tangents: str = "none", kink_tolerance: float = 0.0):
        if tangents not in TANGENTS:
            raise ValueError(f"tangents must be one of {TANGENTS}, got {tangents!r}")
        self.bodies = list(bodies)
        self.hypothesis = hypothesis
        self.tangents = tangents
        self.committed = mazars.MazarsState.initial(num_points, self.bodies[0].params)
        self.cap = np.empty(num_points)
        for b in self.bodies:  # each body starts at its own threshold, not the first body's
            self.committed.kappa[b.points] = b.params.kappa0
            self.cap[b.points] = b.params.D_max
        self.trial = self.committed.copy()
        self.previous_D = self.committed.D.copy()  # the step before, for IMPL-EX
        self.eps_eq = np.zeros(num_points)
        self.cycling = (mazars.CyclingPoints(num_points, kink_tolerance, self.cap)
                        if tangents != "none" else None)
        self.G = self.H = self.N = None
        self._eps: np.ndarray | None = None
        self._strains3: dict[str, np.ndarray] = {}

    def measure(self, eps: np.ndarray) -> np.ndarray:
        """Take the strains at the points, (N, d, d); returns the local equivalent strain
        (N,), which a nonlocal model averages into the driving strain of :meth:`update`."""
        self._eps = eps
        for b in self.bodies:
            self._strains3[b.name] = mazars.full_strain(eps[b.points], b.params.nu,
                                                        self.hypothesis)
            self.eps_eq[b.points] = mazars.equivalent_strain(self._strains3[b.name])
        return self.eps_eq

    def update(self, driving: np.ndarray | None = None) -> float:
        """The trial state from the committed history and the strains of :meth:`measure`,
        and the tangents the scheme needs (zero at the points held at a kink).

        Args:
            driving: The strain that drives κ at each point: ``eps_eq`` (the local model,
                the default) or its nonlocal average.

        Returns:
            The largest change of the trial D at any point of this rank.
        """
        eps = self._eps
        driving = self.eps_eq if driving is None else driving
        previous = self.trial.D.copy()
        if self.tangents != "none":
            self.G = np.zeros_like(eps)
        if self.tangents == "driven":
            self.H, self.N = np.zeros(len(eps)), np.zeros_like(eps)
        for b in self.bodies:
            if b.params.never_damages:
                continue  # D = 0 and no tangent: the trial is the committed state
            committed, e = self.committed.take(b.points), eps[b.points]
            self.trial.put(b.points, mazars.update(self._strains3[b.name], committed, b.params,
                                                   eps_driving=driving[b.points]))
            if self.tangents == "driven":
                self.G[b.points], self.H[b.points] = mazars.driven_damage_tangents(
                    e, committed, b.params, self.hypothesis, driving[b.points])
                self.N[b.points] = mazars.equivalent_strain_tangent(e, b.params.nu,
                                                                    self.hypothesis)
            elif self.tangents == "local":
                self.G[b.points] = mazars.damage_tangent(e, committed, b.params,
                                                         self.hypothesis)
        if self.cycling is not None:
            held = self.cycling.hold(self.trial, self.committed)
            self.G[held] = 0.0
            if self.H is not None:
                self.H[held] = 0.0
        return float(np.max(np.abs(self.trial.D - previous), initial=0.0))

    def commit(self) -> None:
        """Accept the trial state as the history of the converged step."""
        self.previous_D = self.committed.D
        self.committed = self.trial.copy()

    def extrapolated(self, ratio: float) -> np.ndarray:
        """The damage the IMPL-EX scheme solves a step with: the committed D carried on at
        ``ratio`` times its last step's growth, within ``[D_n, cap]``.

        Args:
            ratio: The step's load increment over the last step's.
        """
        D = self.committed.D
        return np.clip(D + ratio * (D - self.previous_D), D, self.cap)

    def restore(self) -> None:
        """Drop the trial state (the step is retried from the committed history)."""
        self.trial = self.committed.copy()

    def begin_step(self) -> None:
        """A new step: no point is held at a kink of the damage law yet."""
        if self.cycling is not None:
            self.cycling.reset()

    def settle(self) -> None:
        """After a converged solve: move the held points' damage towards their law."""
        self.cycling.settle(self.committed)

    def exchange_state(self, store) -> None:
        """Hand the committed history to a checkpoint writer, or take it up from a reader
        (then the trial state is the committed one)."""
        for name in ("kappa", "D", "D_t", "D_c"):
            store.points(name, getattr(self.committed, name))
        store.points("D_previous", self.previous_D)
        store.points("eps_eq", self.eps_eq)
        if self.cycling is not None:
            for name, values in self.cycling.history().items():
                store.points(f"cycling_{name}", values)
        if store.reading:
            self.restore()
