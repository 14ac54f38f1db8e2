"""Mazars scalar damage law for concrete, evaluated at a batch of N material points.

Variant implemented
-------------------
The original Mazars (1984 thesis, 1986 paper) isotropic damage model, as written in the
thesis eqs. III-59 to III-66 and as implemented in Akantu (``MaterialMazars``) and OOFEM
(``MazarsMaterial``):

* equivalent strain ``eps_eq = sqrt(sum_i <eps_i>_+^2)`` over the principal strains;
* history variable ``kappa = max(kappa0, max over time of eps_eq)``;
* tension and compression damage curves
  ``D_i(kappa) = 1 - kappa0 (1 - A_i) / kappa - A_i exp(-B_i (kappa - kappa0))``, ``i = t, c``;
* weights ``alpha_t``, ``alpha_c`` from the split of the effective stress ``C:eps`` into its
  positive and negative principal parts, with ``alpha_t + alpha_c = 1``;
* ``D = alpha_t**beta D_t + alpha_c**beta D_c`` (``beta = 1`` in the thesis, ``1.06`` in
  Mazars 1989 to improve the response in shear), and ``sigma = (1 - D) C:eps``.

code_aster (``MAZARS`` in DEFI_MATERIAU) and MFront's Mazars behaviour implement the later
"unified" variant instead, where the tension/compression mix is driven by a triaxiality /
shear factor (parameters ``K`` and ``gamma``), so their results differ from this module
outside uniaxial loading. Do not calibrate one against the other.

Everything is pure numpy and vectorised over points; strains are small-strain tensors
(N, 3, 3), stresses in Pa. The finite-element code keeps a committed ``MazarsState`` per
quadrature point and calls :func:`update` with the current strain at every iteration.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, fields
from typing import ClassVar

import numpy as np

STRAIN_STATES = ("3d", "plane_strain", "plane_stress")

# CyclingPoints: the flips between "damage grows" and "damage held" within one step after
# which a point's damage is held.
CYCLING_FLIPS = 4
# CyclingPoints: a held point whose bracket (held values whose gaps to the law had opposite
# signs) is narrower than this sits at a jump of its law, which no held value meets better.
JUMP_WIDTH = 1e-6


class MazarsRangeWarning(UserWarning):
    """A Mazars parameter lies outside the range quoted for concrete in the thesis."""


# Ranges quoted in the thesis for ordinary concrete; outside them the law still evaluates,
# but the identification is probably wrong, hence a warning rather than an error.
_THESIS_RANGES = {
    "A_t": (0.7, 1.0),
    "B_t": (1e4, 1e5),
    "A_c": (1.0, 1.5),
    "B_c": (1e3, 2e3),
    "kappa0": (0.5e-4, 1.5e-4),
}


@dataclass(frozen=True)
class MazarsParameters:
    """Material constants of the Mazars law.

    Attributes:
        E: Young's modulus in Pa, > 0.
        nu: Poisson ratio, -1 < nu < 0.5.
        kappa0: Damage threshold on the equivalent strain, > 0.
        A_t: Tension curve parameter (shape of the softening tail), >= 0.
        B_t: Tension curve parameter (softening rate), > 0.
        A_c: Compression curve parameter, >= 0.
        B_c: Compression curve parameter, > 0.
        beta: Exponent on the weights, > 0 (1.0 thesis, 1.06 Mazars 1989).
        D_max: Upper clip of the damage, in (0, 1); keeps the secant stiffness positive.

    Raises:
        ValueError: If a value is not finite or out of its admissible range; the message
            starts with the field name.
        TypeError: If a value is not a real number.

    Warns:
        MazarsRangeWarning: If A_t, B_t, A_c, B_c or kappa0 lies outside the thesis ranges.
    """

    E: float
    nu: float
    kappa0: float
    A_t: float
    B_t: float
    A_c: float
    B_c: float
    beta: float = 1.0
    D_max: float = 0.9999
    # A material that never damages (scene.ElasticParameters): its points keep D = 0 and
    # get no update (not even from the absurd strains of a diverging Newton iterate).
    never_damages: ClassVar[bool] = False

    def __post_init__(self) -> None:
        for f in fields(self):
            raw = getattr(self, f.name)
            if isinstance(raw, bool):
                raise TypeError(f"{f.name}: must be a real number, got {raw!r}")
            try:
                value = float(raw)
            except (TypeError, ValueError):
                raise TypeError(f"{f.name}: must be a real number, got {raw!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"{f.name}: must be finite, got {value}")
            # Frozen dataclass: store the normalised float without going through __setattr__.
            object.__setattr__(self, f.name, value)

        checks = (
            ("E", self.E > 0, "must be > 0"),
            ("nu", -1.0 < self.nu < 0.5, "must satisfy -1 < nu < 0.5"),
            ("kappa0", self.kappa0 > 0, "must be > 0"),
            ("A_t", self.A_t >= 0, "must be >= 0"),
            ("B_t", self.B_t > 0, "must be > 0"),
            ("A_c", self.A_c >= 0, "must be >= 0"),
            ("B_c", self.B_c > 0, "must be > 0"),
            ("beta", self.beta > 0, "must be > 0"),
            ("D_max", 0.0 < self.D_max < 1.0, "must satisfy 0 < D_max < 1"),
        )
        for name, ok, reason in checks:
            if not ok:
                raise ValueError(f"{name}: {reason}, got {getattr(self, name)}")

        for name, (lo, hi) in _THESIS_RANGES.items():
            value = getattr(self, name)
            if not lo <= value <= hi:
                warnings.warn(
                    f"{name}: {value} is outside the thesis range [{lo}, {hi}] for concrete",
                    MazarsRangeWarning,
                    stacklevel=3,  # point at the MazarsParameters(...) call
                )

    @property
    def lame_lambda(self) -> float:
        """First Lamé constant of the 3D isotropic elasticity, Pa."""
        return self.E * self.nu / ((1.0 + self.nu) * (1.0 - 2.0 * self.nu))

    @property
    def lame_mu(self) -> float:
        """Shear modulus of the 3D isotropic elasticity, Pa."""
        return self.E / (2.0 * (1.0 + self.nu))


# Thesis parameter sets identified on compression and on tension tests (same concrete).
COMPRESSION = MazarsParameters(
    E=31e9, nu=0.2, kappa0=1e-4, A_t=0.8, B_t=17000.0, A_c=1.4, B_c=1900.0
)
TENSION = MazarsParameters(E=31e9, nu=0.2, kappa0=1e-4, A_t=1.0, B_t=10000.0, A_c=1.2, B_c=1500.0)


def _as_batch(eps: np.ndarray, dim: int, name: str = "eps") -> np.ndarray:
    """Check that ``eps`` is a batch of dim x dim tensors and return it as float array."""
    arr = np.asarray(eps, dtype=float)
    if arr.ndim != 3 or arr.shape[1:] != (dim, dim):
        raise ValueError(f"{name}: expected shape (N, {dim}, {dim}), got {arr.shape}")
    return arr


def full_strain(eps: np.ndarray, nu: float, state: str) -> np.ndarray:
    """Complete an in-plane strain to the 3D strain tensor.

    Args:
        eps: In-plane strains (N, 2, 2) for ``"plane_strain"``/``"plane_stress"``, or 3D
            strains (N, 3, 3) for ``"3d"``.
        nu: Poisson ratio, used only by plane stress.
        state: One of :data:`STRAIN_STATES`.

    Returns:
        The (N, 3, 3) strain tensor. Plane strain: ``eps_zz = 0``; plane stress:
        ``eps_zz = -nu / (1 - nu) (eps_xx + eps_yy)`` so that ``sigma_zz = 0``.

    Raises:
        ValueError: For an unknown state or a wrong shape.
    """
    if state not in STRAIN_STATES:
        raise ValueError(f"state: must be one of {STRAIN_STATES}, got {state!r}")
    if state == "3d":
        return _as_batch(eps, 3).copy()
    e2 = _as_batch(eps, 2)
    eps3 = np.zeros((e2.shape[0], 3, 3))
    eps3[:, :2, :2] = e2
    if state == "plane_stress":
        eps3[:, 2, 2] = -nu / (1.0 - nu) * (e2[:, 0, 0] + e2[:, 1, 1])
    return eps3


def _sym(eps3: np.ndarray) -> np.ndarray:
    # eigh reads one triangle only; symmetrising first makes a slightly asymmetric input
    # (e.g. a strain assembled from a displacement gradient in single steps) harmless.
    return 0.5 * (eps3 + np.swapaxes(eps3, 1, 2))


def principal_strains(eps3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal strains and directions.

    Args:
        eps3: Strains (N, 3, 3).

    Returns:
        ``(values, vectors)``: eigenvalues (N, 3) in ascending order and the matching
        orthonormal eigenvectors as columns (N, 3, 3), from batched ``numpy.linalg.eigh``.
    """
    values, vectors = np.linalg.eigh(_sym(_as_batch(eps3, 3, "eps3")))
    return values, vectors


def _plane(eps3: np.ndarray) -> bool:
    """Whether every strain (N, 3, 3) is a plane one (no xz, yz shear: what
    :func:`full_strain` builds), whose principal values have a closed form."""
    return not (np.any(eps3[:, :2, 2]) or np.any(eps3[:, 2, :2]))


def _principal_values(eps3: np.ndarray) -> np.ndarray:
    """Principal strains (N, 3), ascending: all the scalar law needs.

    A strain of a plane model (no xz, yz shear: what :func:`full_strain` builds) has the
    closed form ``(a + b)/2 +- hypot((a - b)/2, c)`` and ``eps_zz``, 25 times cheaper than
    the batched ``eigvalsh`` that any other strain gets (measured at 1e5 points).
    """
    eps3 = _as_batch(eps3, 3, "eps3")
    if not _plane(eps3):
        return np.linalg.eigvalsh(_sym(eps3))
    a, b, zz = eps3[:, 0, 0], eps3[:, 1, 1], eps3[:, 2, 2]
    mean = 0.5 * (a + b)
    radius = np.hypot(0.5 * (a - b), 0.5 * (eps3[:, 0, 1] + eps3[:, 1, 0]))
    values = np.empty((len(eps3), 3))
    np.minimum(mean - radius, zz, out=values[:, 0])
    np.clip(zz, mean - radius, mean + radius, out=values[:, 1])  # the middle one of three
    np.maximum(mean + radius, zz, out=values[:, 2])
    return values


def equivalent_strain(eps3: np.ndarray) -> np.ndarray:
    """Mazars equivalent strain ``sqrt(sum_i <eps_i>_+^2)``.

    Args:
        eps3: Strains (N, 3, 3).

    Returns:
        (N,) non-negative equivalent strains; zero for purely contracting states.
    """
    pos = np.maximum(_principal_values(eps3), 0.0)
    return np.sqrt(np.sum(pos * pos, axis=1))


def damage_function(kappa: np.ndarray, kappa0: float, A: float, B: float) -> np.ndarray:
    """Raw Mazars damage curve ``1 - kappa0 (1 - A) / kappa - A exp(-B (kappa - kappa0))``.

    Not clipped: with ``A > 1`` the curve dips below zero just above ``kappa0`` and, for
    large ``kappa``, exceeds 1. Clipping is done by :func:`damage`.

    Args:
        kappa: History variable (any shape).
        kappa0: Damage threshold, > 0.
        A: Curve parameter A_t or A_c.
        B: Curve parameter B_t or B_c.

    Returns:
        Array shaped like ``kappa``; exactly zero where ``kappa <= kappa0``.
    """
    k = np.asarray(kappa, dtype=float)
    active = k > kappa0
    # Evaluate on a safe argument so that kappa = 0 (inactive anyway) never divides by zero.
    k_safe = np.where(active, k, kappa0)
    raw = 1.0 - kappa0 * (1.0 - A) / k_safe - A * np.exp(-B * (k_safe - kappa0))
    return np.where(active, raw, 0.0)


def weights(eps3: np.ndarray, params: MazarsParameters) -> tuple[np.ndarray, np.ndarray]:
    """Tension and compression weights ``alpha_t``, ``alpha_c``.

    The effective stress ``C:eps`` shares the principal directions of ``eps``; its principal
    values ``s_i = lambda tr(eps) + 2 mu eps_i`` are split into ``s+ = max(s, 0)`` and
    ``s- = min(s, 0)``, giving ``eps_t,i = ((1 + nu) s+_i - nu sum_j s+_j) / E`` and
    ``eps_c,i`` likewise (so ``eps_t,i + eps_c,i = eps_i``). With ``H_i = [eps_i > 0]``,
    ``alpha_t = sum_i H_i eps_t,i eps_i / eps_eq^2`` and ``alpha_c`` likewise.

    Since ``eps_eq^2 = sum_i H_i (eps_t,i + eps_c,i) eps_i``, the code divides by that sum
    of the two numerators: identical in exact arithmetic, and it keeps
    ``alpha_t + alpha_c = 1`` to rounding where cancellation in ``eps_t,i + eps_c,i`` would
    otherwise show. Both weights lie in [0, 1] in exact arithmetic for ``nu >= 0``; they
    are clipped there, which only removes rounding noise (the sum stays 1) and keeps
    fractional powers ``alpha**beta`` defined.

    Args:
        eps3: Strains (N, 3, 3).
        params: Material constants (E, nu).

    Returns:
        ``(alpha_t, alpha_c)``, each (N,), with ``alpha_t + alpha_c = 1``. Without
        extension (``eps_eq == 0``) the weights take their limit ``alpha_t = 0``,
        ``alpha_c = 1``: a principal strain that just turns positive next to compressive
        ones leaves every effective principal stress negative. Any other value there makes
        ``D`` jump where a nonlocal driving strain has grown at a point in compression
        (under a punch, below a Brazilian platen), which Newton cannot converge across.
    """
    E, nu = params.E, params.nu
    lam, mu = params.lame_lambda, params.lame_mu
    e = _principal_values(eps3)
    s = lam * np.sum(e, axis=1, keepdims=True) + 2.0 * mu * e
    s_pos = np.maximum(s, 0.0)
    s_neg = np.minimum(s, 0.0)
    eps_t = ((1.0 + nu) * s_pos - nu * np.sum(s_pos, axis=1, keepdims=True)) / E
    eps_c = ((1.0 + nu) * s_neg - nu * np.sum(s_neg, axis=1, keepdims=True)) / E

    h_e = np.where(e > 0.0, e, 0.0)  # H_i eps_i
    num_t = np.sum(eps_t * h_e, axis=1)
    num_c = np.sum(eps_c * h_e, axis=1)
    total = num_t + num_c
    has_ext = np.sum(h_e * h_e, axis=1) > 0.0  # eps_eq > 0
    ok = has_ext & (total > 0.0)
    safe = np.where(ok, total, 1.0)
    # total <= 0 with eps_eq > 0 only happens when the positive principal strains are at
    # rounding level next to large negative ones; without extension at all the state is
    # compressive too: alpha_c = 1 in both, the limit from the side of extension.
    alpha_t = np.where(ok, np.clip(num_t / safe, 0.0, 1.0), 0.0)
    alpha_c = np.where(ok, np.clip(num_c / safe, 0.0, 1.0), 1.0)
    return alpha_t, alpha_c


def damage(
    kappa: np.ndarray,
    alpha_t: np.ndarray,
    alpha_c: np.ndarray,
    params: MazarsParameters,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Combined damage from the history variable and the weights (no history max).

    Args:
        kappa: History variable (N,).
        alpha_t: Tension weights (N,), in [0, 1].
        alpha_c: Compression weights (N,), in [0, 1].
        params: Material constants.

    Returns:
        ``(D, D_t, D_c)``, each (N,): ``D_t``, ``D_c`` are the raw curves clipped to
        [0, D_max] and ``D = alpha_t**beta D_t + alpha_c**beta D_c`` clipped to [0, D_max].
        Clipping the components first stops the negative dip of ``D_c`` (A_c > 1) from
        cancelling tensile damage.
    """
    p = params
    D_t = np.clip(damage_function(kappa, p.kappa0, p.A_t, p.B_t), 0.0, p.D_max)
    D_c = np.clip(damage_function(kappa, p.kappa0, p.A_c, p.B_c), 0.0, p.D_max)
    a_t = np.clip(np.asarray(alpha_t, dtype=float), 0.0, 1.0)
    a_c = np.clip(np.asarray(alpha_c, dtype=float), 0.0, 1.0)
    D = np.clip(a_t**p.beta * D_t + a_c**p.beta * D_c, 0.0, p.D_max)
    return D, D_t, D_c


@dataclass
class MazarsState:
    """History of the Mazars law at N points.

    Attributes:
        kappa: Largest equivalent (or driving) strain reached, floored at kappa0, (N,).
        D: Combined damage (N,).
        D_t: Tension damage (N,).
        D_c: Compression damage (N,).
    """

    kappa: np.ndarray
    D: np.ndarray
    D_t: np.ndarray
    D_c: np.ndarray

    @classmethod
    def initial(cls, n: int, params: MazarsParameters) -> MazarsState:
        """Virgin material: ``kappa = kappa0`` and no damage at ``n`` points."""
        return cls(
            kappa=np.full(n, params.kappa0),
            D=np.zeros(n),
            D_t=np.zeros(n),
            D_c=np.zeros(n),
        )

    def copy(self) -> MazarsState:
        """Deep copy (the arrays are copied, not shared)."""
        return MazarsState(
            kappa=self.kappa.copy(), D=self.D.copy(), D_t=self.D_t.copy(), D_c=self.D_c.copy()
        )

    def take(self, points: np.ndarray) -> MazarsState:
        """The history at ``points`` (a copy)."""
        return MazarsState(kappa=self.kappa[points], D=self.D[points], D_t=self.D_t[points],
                           D_c=self.D_c[points])

    def put(self, points: np.ndarray, values: MazarsState) -> None:
        """Write ``values`` into the history at ``points``."""
        self.kappa[points] = values.kappa
        self.D[points] = values.D
        self.D_t[points] = values.D_t
        self.D_c[points] = values.D_c


def update(
    eps3: np.ndarray,
    committed: MazarsState,
    params: MazarsParameters,
    eps_driving: np.ndarray | None = None,
) -> MazarsState:
    """Trial state for the current strain, from the last committed (converged) history.

    Always starting from the committed state, never from a previous Newton iterate, keeps
    the update path independent: a rejected iterate cannot leave spurious damage behind.

    Args:
        eps3: Current local strains (N, 3, 3); they give the weights.
        committed: History at the end of the last converged step (not modified).
        params: Material constants.
        eps_driving: Strain measure driving ``kappa``, (N,); defaults to
            ``equivalent_strain(eps3)``. A nonlocal model passes its averaged strain.

    Returns:
        New state with ``kappa = max(committed.kappa, eps_driving)`` and ``D``, ``D_t``,
        ``D_c`` each the maximum of the committed value and the value from :func:`damage`,
        so damage never decreases even when the weights change with the strain state.

    Raises:
        ValueError: If the shapes of strain, driving strain and history disagree.
    """
    eps3 = _as_batch(eps3, 3, "eps3")
    n = eps3.shape[0]
    if eps_driving is None:
        eps_driving = equivalent_strain(eps3)
    else:
        eps_driving = np.asarray(eps_driving, dtype=float)
        if eps_driving.shape != (n,):
            raise ValueError(f"eps_driving: expected shape ({n},), got {eps_driving.shape}")
    if committed.kappa.shape != (n,):
        raise ValueError(f"committed: expected {n} points, got {committed.kappa.shape}")

    kappa = np.maximum(committed.kappa, eps_driving)
    alpha_t, alpha_c = weights(eps3, params)
    D, D_t, D_c = damage(kappa, alpha_t, alpha_c, params)
    return MazarsState(
        kappa=kappa,
        D=np.maximum(committed.D, D),
        D_t=np.maximum(committed.D_t, D_t),
        D_c=np.maximum(committed.D_c, D_c),
    )


class CyclingPoints:
    """Holds the damage of the points a Newton solve keeps flipping across a kink.

    ``D = max(D_n, f(ε))`` has a kink where ``f`` meets ``D_n``; when the solution puts a
    point there (neutral loading), full Newton updates carry it across and back, so that
    the residual cycles between a few values forever (the punch, the block on a
    frictional base: docs/stability.md). A point that has changed between "damage grows"
    and "damage held" :data:`CYCLING_FLIPS` times within one step is held: its D is
    fixed at the value it had then (with a zero tangent), which makes the residual smooth
    in it, and Newton converges. The held values are then moved towards what the point law
    gives at the converged state (:meth:`settle`, a bisection once bracketed) and Newton
    runs again, until they agree: a scalar root search per held point around Newton on
    the rest. A held point whose law
    moves more than ``tolerance`` away from its held value during Newton is released.

    Args:
        n: Number of points.
        tolerance: The largest gap between a held value and the point law before the point
            is released (``solver.kink_tolerance``; 0 holds nothing).
        cap: The largest damage at each point (``D_max``); 1 by default.
    """

    def __init__(self, n: int, tolerance: float, cap: np.ndarray | None = None):
        self.tolerance = tolerance
        self.cap = np.ones(n) if cap is None else np.asarray(cap, dtype=float)
        self.flips = np.zeros(n, dtype=np.int64)
        self.held = np.zeros(n, dtype=bool)
        self.value = np.zeros(n)  # the damage a held point is held at
        self.free = np.zeros(n)  # what the point law gave at the last hold()
        # Per held point: the previous held value and its gap to the law (for the secant),
        # and held values whose gap was positive and negative (a bracket of the root).
        self.previous = np.full((2, n), np.nan)
        self.bracket = np.full((2, n), np.nan)
        self._grows: np.ndarray | None = None

    def reset(self) -> None:
        """A new step: no flips counted, no point held."""
        self.flips[:] = 0
        self.held[:] = False
        self._grows = None

    def history(self) -> dict[str, np.ndarray]:
        """What outlives a step (a checkpoint's share, filled in place on reading): the
        held values, the law's, and the secant's memory."""
        return {"value": self.value, "free": self.free, "previous": self.previous,
                "bracket": self.bracket}

    def gap(self) -> float:
        """The largest gap between a held value and the point law, at the last hold()."""
        return self._largest_gap(self.held)

    def _largest_gap(self, points: np.ndarray) -> float:
        return float(np.max(np.abs(self.free[points] - self.value[points]), initial=0.0))

    def at_jump(self) -> np.ndarray:
        """The held points whose law jumps across their held value: their bracket has shrunk
        below :data:`JUMP_WIDTH` with the gap still on both sides of it (mask).

        The law answers a held value through the whole solve, in which other points, contact
        nodes and frictional ones switch; where one switches as the held value moves by a
        rounding error, the gap changes sign without passing zero. The held value then lies
        between the law's values on either side of it (the fixed point v = f(v) of a map
        with a jump, in the sense of its convex hull), and no further search moves it.
        """
        pos, neg = self.bracket
        return self.held & (np.abs(pos - neg) <= JUMP_WIDTH)  # False where either is NaN

    def open_gap(self) -> float:
        """:meth:`gap` over the held points not :meth:`at_jump`: what the search of
        :meth:`settle` can still close."""
        return self._largest_gap(self.held & ~self.at_jump())

    def hold(self, trial: MazarsState, committed: MazarsState) -> np.ndarray:
        """Count the flips of ``trial``, hold the cycling points and write their held
        damage into ``trial.D`` (in place). Returns the held mask."""
        self.free[:] = trial.D
        grows = trial.D > committed.D  # update() never lowers D
        if self._grows is not None:
            self.flips += grows != self._grows
        self._grows = grows
        released = self.held & (np.abs(trial.D - self.value) > self.tolerance)
        self.flips[released] = 0
        self.held &= ~released
        if self.tolerance > 0:
            new = ~self.held & (self.flips >= CYCLING_FLIPS)
            self.value[new] = trial.D[new]
            self.previous[:, new] = np.nan
            self.bracket[:, new] = np.nan
            self.held |= new
        held = self.held
        trial.D[held] = self.value[held]
        return held

    def settle(self, committed: MazarsState) -> None:
        """After a solve, move each held value towards a root of its gap to the law (never
        below the committed damage: D does not decrease).

        Per held point the gap g(v) = law - v is a scalar function of its held value v
        (through the solve). The first move is the fixed point v + g, then secant steps on
        g, kept inside the bracket that values of opposite gaps give (bisection when a
        secant step leaves it): the fixed point alone oscillates or runs away at a
        softening point, just as Newton did.
        """
        held = np.flatnonzero(self.held)
        v, g = self.value[held], self.free[held] - self.value[held]
        v0, g0 = self.previous[:, held]
        self.previous[:, held] = v, g
        pos, neg = self.bracket[:, held]
        pos, neg = np.where(g > 0, v, pos), np.where(g < 0, v, neg)
        self.bracket[:, held] = pos, neg
        slope = np.divide(g - g0, v - v0, out=np.zeros_like(g), where=(v != v0) & ~np.isnan(v0))
        step = np.divide(-g, slope, out=g.copy(), where=slope != 0)
        new = v + step
        bracketed = ~np.isnan(pos) & ~np.isnan(neg)
        low, high = np.fmin(pos, neg), np.fmax(pos, neg)
        outside = bracketed & ((new <= low) | (new >= high))
        new[outside] = 0.5 * (low[outside] + high[outside])
        self.value[held] = np.clip(new, committed.D[held], self.cap[held])


def elastic_stress(eps3: np.ndarray, params: MazarsParameters) -> np.ndarray:
    """Effective (undamaged) stress ``C:eps = lambda tr(eps) I + 2 mu eps``, (N, 3, 3) Pa."""
    eps3 = _as_batch(eps3, 3, "eps3")
    tr = np.trace(eps3, axis1=1, axis2=2)
    return params.lame_lambda * tr[:, None, None] * np.eye(3) + 2.0 * params.lame_mu * eps3


def stress(eps3: np.ndarray, D: np.ndarray, params: MazarsParameters) -> np.ndarray:
    """Nominal stress ``(1 - D) C:eps``, (N, 3, 3) Pa; ``D`` is (N,) or a scalar."""
    d = np.asarray(D, dtype=float)
    if d.ndim == 1:
        d = d[:, None, None]
    return (1.0 - d) * elastic_stress(eps3, params)


def damage_tangent(eps: np.ndarray, committed: MazarsState, params: MazarsParameters,
                   state: str) -> np.ndarray:
    """dD/dε of :func:`update` for the local model (the consistent tangent), (N, d, d): the
    closed form of :func:`damage_tangents`."""
    return damage_tangents(eps, committed, params, state)[0]


def driven_damage_tangents(eps: np.ndarray, committed: MazarsState, params: MazarsParameters,
                           state: str, eps_driving: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two partial derivatives of :func:`update` when a nonlocal strain ε̄ drives κ:
    ``(dD/dε at fixed ε̄, (N, d, d); dD/dε̄ at fixed ε, (N,))``, which the coupled
    (monolithic) Newton of the gradient model needs.

    Central differences (:func:`damage_tangents_by_differences`), not the closed form of
    :func:`damage_tangents` that the local model's Newton uses: with the closed form the
    punch 1.5 mm deep stopped at 0.48 of its travel (a dissipation-controlled Newton whose
    residual stalled at 49 N), where the differences take it to the end
    (docs/stability.md, section 12).
    """
    return damage_tangents_by_differences(eps, committed, params, state, eps_driving)


def damage_tangents_by_differences(eps: np.ndarray, committed: MazarsState,
                                   params: MazarsParameters, state: str,
                                   eps_driving: np.ndarray | None = None,
                                   step: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`damage_tangents` by central differences of the whole update (the check of the
    closed form, and what Newton used before it).

    The strain dependence of the weights α, the clips and the history are all in it. At
    the damage front (ε̄ within 2 h of κ_n) the loading branch is taken
    (:func:`loading_branch`). Costs 2 d(d+1)/2 point-law evaluations (2 more for dD/dε̄),
    vectorised over the points.

    Args:
        eps: Strains as given to :func:`full_strain`, (N, d, d).
        committed: History of the last converged step.
        params: Material constants.
        state: One of :data:`STRAIN_STATES`.
        eps_driving: The driving (nonlocal) strain, (N,); ``None``: the local one.
        step: Strain perturbation; defaults to 1e-6 κ0 (D varies on the scale of κ0).

    Returns:
        ``(dD/dε, (N, d, d); dD/dε̄, (N,))``; the second is zero for the local model.
    """
    h = 1e-6 * params.kappa0 if step is None else step
    eps3 = full_strain(eps, params.nu, state)
    if eps_driving is not None:
        eps_driving = np.asarray(eps_driving, dtype=float)
    # update() takes the local equivalent strain where eps_driving is None.
    history = loading_branch(committed, equivalent_strain(eps3) if eps_driving is None
                             else eps_driving, h)
    tangent = _strain_derivative(
        lambda e: update(full_strain(e, params.nu, state), history, params, eps_driving).D,
        eps, h)
    if eps_driving is None:
        return tangent, np.zeros(len(eps))
    plus = update(eps3, history, params, eps_driving + h).D
    minus = update(eps3, history, params, eps_driving - h).D
    return tangent, (plus - minus) / (2 * h)


def _strain_derivative(function, eps: np.ndarray, h: float) -> np.ndarray:
    """dF/dε of a point function ``F(eps) -> (N,)`` by central differences, (N, d, d)."""
    d = eps.shape[1]
    tangent = np.zeros_like(eps)
    for i in range(d):
        for j in range(i, d):
            de = np.zeros((d, d))
            # An off-diagonal pair moved by h/2 each changes F by G_ij h (G is symmetric).
            de[i, j] = de[j, i] = 0.5 * h if i != j else h
            slope = (function(eps + de) - function(eps - de)) / (2 * h)
            tangent[:, i, j] = tangent[:, j, i] = slope
    return tangent


def equivalent_strain_tangent(eps: np.ndarray, nu: float, state: str) -> np.ndarray:
    """d(equivalent strain)/dε with respect to the strain as given to :func:`full_strain`.

    ``ε̃ = sqrt(Σ <ε_i>₊²)`` is an isotropic function of the principal strains, so its
    gradient is ``Σ_i <ε_i>₊ n_i ⊗ n_i / ε̃`` (zero where ``ε̃ = 0``); in plane stress the
    out-of-plane strain ``-ν/(1-ν) tr ε`` adds its share to the in-plane diagonal.

    Args:
        eps: Strains (N, d, d), ``d`` = 2 in plane strain and plane stress, 3 in 3D.
        nu: Poisson ratio (plane stress only).
        state: One of :data:`STRAIN_STATES`.

    Returns:
        (N, d, d) symmetric tensors.
    """
    values, vectors = principal_strains(full_strain(eps, nu, state))
    pos = np.maximum(values, 0.0)
    norm = np.sqrt(np.sum(pos * pos, axis=1))
    scale = np.divide(pos, norm[:, None], out=np.zeros_like(pos), where=norm[:, None] > 0)
    return _in_plane(np.einsum("nk,nik,njk->nij", scale, vectors, vectors), nu, state)


def _in_plane(grad3: np.ndarray, nu: float, state: str) -> np.ndarray:
    """A gradient with respect to the full strain (N, 3, 3), as a gradient with respect to
    the strain given to :func:`full_strain`: its in-plane block, to which plane stress
    adds the share of ``eps_zz = -nu / (1 - nu) tr eps``."""
    if state == "3d":
        return grad3
    grad = grad3[:, :2, :2].copy()
    if state == "plane_stress":
        grad += (-nu / (1.0 - nu) * grad3[:, 2, 2])[:, None, None] * np.eye(2)
    return grad


def loading_branch(committed: MazarsState, eps_driving: np.ndarray, h: float) -> MazarsState:
    """The history to differentiate :func:`update` with: the loading branch at the front.

    A point whose driving strain is within ``2 h`` of its history ``κ_n`` sits on the kink
    of ``κ = max(κ_n, ε̄)``; central differences there return half the loading slope, and
    at the start of every step the whole damage front sits there. Newton then converges
    linearly or cycles between loading and unloading (docs/stability.md). At those points
    the history is moved below the driving strain (``κ_n - 4 h``, no damage to clip
    against), so the differences take the loading branch on both sides, as the
    consistent tangent of a loading step does. Elsewhere the history is unchanged.
    """
    front = np.abs(eps_driving - committed.kappa) <= 2 * h
    if not front.any():
        return committed
    moved = committed.copy()
    moved.kappa[front] = np.minimum(committed.kappa[front], eps_driving[front]) - 4 * h
    for values in (moved.D, moved.D_t, moved.D_c):
        values[front] = 0.0
    return moved


# --- the consistent tangent in closed form -------------------------------------------------

def _principal_frame(eps3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal strains (N, 3) and directions (N, 3, 3, as columns), in no set order.

    A plane strain (no xz, yz shear) has them in closed form: the in-plane pair at the
    angle ``atan2(2 eps_xy, eps_xx - eps_yy) / 2`` and ``eps_zz`` along z; any other
    strain gets the batched ``eigh``.
    """
    eps3 = _as_batch(eps3, 3, "eps3")
    if not _plane(eps3):
        return principal_strains(eps3)
    a, b = eps3[:, 0, 0], eps3[:, 1, 1]
    c = 0.5 * (eps3[:, 0, 1] + eps3[:, 1, 0])
    mean, radius = 0.5 * (a + b), np.hypot(0.5 * (a - b), c)
    theta = 0.5 * np.arctan2(2.0 * c, a - b)
    cos, sin = np.cos(theta), np.sin(theta)
    values = np.stack([mean + radius, mean - radius, eps3[:, 2, 2]], axis=1)
    vectors = np.zeros((len(eps3), 3, 3))
    vectors[:, 0, 0], vectors[:, 1, 0] = cos, sin
    vectors[:, 0, 1], vectors[:, 1, 1] = -sin, cos
    vectors[:, 2, 2] = 1.0
    return values, vectors


def _weight_gradient(e: np.ndarray, params: MazarsParameters) -> np.ndarray:
    """The gradient of ``alpha_t`` (:func:`weights`) with respect to the principal strains
    ``e`` (N, 3), (N, 3); ``alpha_c = 1 - alpha_t`` has the opposite one. Zero where the
    weights are clipped or there is no extension (they take their limit there)."""
    E, nu = params.E, params.nu
    lam, mu = params.lame_lambda, params.lame_mu
    s = lam * np.sum(e, axis=1, keepdims=True) + 2.0 * mu * e
    h_e = np.where(e > 0.0, e, 0.0)  # H_i e_i
    extended = e > 0.0
    sum_h = np.sum(h_e, axis=1, keepdims=True)

    def numerator(part: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # num = sum_j eps_j H_j e_j with eps_j = ((1 + nu) s'_j - nu sum_k s'_k) / E and
        # s'_j = P_j s_j (P_j = [s_j > 0] for tension). With ds_j/de_i = lam + 2 mu d_ij:
        # d(num)/de_i = ((1 + nu)(lam a + 2 mu P_i h_i) - nu A (lam c + 2 mu P_i)) / E
        #               + eps_i H_i,  a = sum_j P_j h_j, A = sum_j h_j, c = sum_j P_j.
        s_part = part * s
        eps_part = ((1.0 + nu) * s_part - nu * np.sum(s_part, axis=1, keepdims=True)) / E
        a = np.sum(part * h_e, axis=1, keepdims=True)
        c = np.sum(part, axis=1, keepdims=True)
        grad = ((1.0 + nu) * (lam * a + 2.0 * mu * part * h_e)
                - nu * sum_h * (lam * c + 2.0 * mu * part)) / E + eps_part * extended
        return np.sum(eps_part * h_e, axis=1), grad

    num_t, d_num_t = numerator((s > 0.0).astype(float))
    num_c, d_num_c = numerator((s < 0.0).astype(float))
    total = num_t + num_c
    ok = (np.sum(h_e * h_e, axis=1) > 0.0) & (total > 0.0)
    safe = np.where(ok, total, 1.0)
    raw = num_t / safe
    free = ok & (raw > 0.0) & (raw < 1.0)
    grad = (d_num_t * safe[:, None] - num_t[:, None] * (d_num_t + d_num_c)) / safe[:, None] ** 2
    return np.where(free[:, None], grad, 0.0)


def _curve_slope(kappa: np.ndarray, kappa0: float, A: float, B: float,
                 cap: float) -> tuple[np.ndarray, np.ndarray]:
    """A damage curve clipped to [0, cap] as :func:`damage` clips it, and its slope in κ:
    the slope as κ grows (at κ0 itself that of the curve leaving zero, where it rises;
    zero below κ0 and where the clip holds it)."""
    raw = damage_function(kappa, kappa0, A, B)
    k = np.maximum(kappa, kappa0)
    slope = kappa0 * (1.0 - A) / k**2 + A * B * np.exp(-B * (k - kappa0))
    rising = (raw > 0.0) | ((kappa >= kappa0) & (raw == 0.0) & (slope > 0.0))
    inside = (kappa >= kappa0) & rising & (raw < cap)
    return np.clip(raw, 0.0, cap), np.where(inside, slope, 0.0)


def damage_tangents(eps: np.ndarray, committed: MazarsState, params: MazarsParameters,
                    state: str, eps_driving: np.ndarray | None = None
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The consistent tangent of :func:`update` in closed form.

    ``D = max(D_n, clip(alpha_t^beta D_t(κ) + alpha_c^beta D_c(κ)))`` with
    ``κ = max(κ_n, ε̄)`` is an isotropic function of the strain, so its gradient is
    ``sum_i dD/de_i n_i ⊗ n_i`` over the principal strains ``e_i`` and directions ``n_i``;
    ``dD/de_i`` comes from the weights' gradient (:func:`_weight_gradient`, with
    dα/dε, which an approximate tangent that drops it gets 10-50 % wrong in mixed states)
    and, where κ grows with the local strain, from ``dε̃/de_i = <e_i>+ / ε̃``. At the
    damage front (ε̄ within 2e-6 κ0 of κ_n) the loading branch is taken, as
    :func:`loading_branch` does for the differences. Zero where the history or a clip
    holds D. One principal frame per point: no extra evaluations of the law.

    Args:
        eps: Strains as given to :func:`full_strain`, (N, d, d).
        committed: History of the last converged step.
        params: Material constants.
        state: One of :data:`STRAIN_STATES`.
        eps_driving: The driving (nonlocal) strain, (N,); ``None``: the local equivalent
            strain, which then depends on ε too.

    Returns:
        ``(dD/dε at fixed ε̄, (N, d, d); dD/dε̄ at fixed ε, (N,))``; for the local model
        (``eps_driving=None``) the first is the whole tangent and the second is dD/dκ on
        the loading branch.
    """
    p = params
    eps3 = full_strain(eps, p.nu, state)
    e, n = _principal_frame(eps3)
    pos = np.maximum(e, 0.0)
    eps_eq = np.sqrt(np.sum(pos * pos, axis=1))
    local = eps_driving is None
    driving = eps_eq if local else np.asarray(eps_driving, dtype=float)
    h = 1e-6 * p.kappa0
    history = loading_branch(committed, driving, h)
    loading = driving > history.kappa
    kappa = np.maximum(history.kappa, driving)
    # The front includes the points within 2h below the threshold (where round-off leaves
    # a band that is uniform in exact arithmetic): they load from κ0, as their neighbours
    # just above it do; a tangent that told them apart would localise the band.
    front = np.abs(driving - committed.kappa) <= 2 * h
    kappa = np.where(front, np.maximum(kappa, p.kappa0), kappa)
    d_alpha_t = _weight_gradient(e, p)
    # The weights as update() computes them, so that "D grows here" below is decided on the
    # very value update() compares with D_n.
    alpha_t, alpha_c = weights(eps3, p)
    D_t, slope_t = _curve_slope(kappa, p.kappa0, p.A_t, p.B_t, p.D_max)
    D_c, slope_c = _curve_slope(kappa, p.kappa0, p.A_c, p.B_c, p.D_max)
    w_t, w_c = alpha_t**p.beta, alpha_c**p.beta
    raw = w_t * D_t + w_c * D_c
    # d(alpha^beta)/d(alpha), finite at alpha = 0 for beta >= 1 (alpha_c = 1 - alpha_t).
    dw_t = p.beta * np.where(alpha_t > 0.0, alpha_t, 1.0) ** (p.beta - 1.0)
    dw_c = p.beta * np.where(alpha_c > 0.0, alpha_c, 1.0) ** (p.beta - 1.0)
    d_kappa = np.where(loading, w_t * slope_t + w_c * slope_c, 0.0)  # dD/dκ along κ = ε̄
    grad_e = (dw_t * D_t - dw_c * D_c)[:, None] * d_alpha_t
    if local:
        scale = np.divide(pos, eps_eq[:, None], out=np.zeros_like(pos),
                          where=eps_eq[:, None] > 0)
        grad_e += d_kappa[:, None] * scale
    # D itself is max(D_n, clip(raw)): only where raw is the one that counts, on the side
    # of growing κ at a loading point (the damage front, the threshold: where raw = D_n).
    # A tie at a point that does not load (it unloads along its strain and keeps its
    # weights, so raw = D_n to rounding) is unloading: D held, no tangent.
    tie = 1e-12 * p.D_max
    moves = (raw >= 0.0) & (raw < p.D_max) & (
        (raw > history.D + tie) | (loading & (raw >= history.D - tie)))
    grad_e = np.where(moves[:, None], grad_e, 0.0)
    grad3 = (n * grad_e[:, None, :]) @ np.swapaxes(n, 1, 2)  # sum_k g_k n_k n_k^T
    return _in_plane(grad3, p.nu, state), np.where(moves, d_kappa, 0.0)
