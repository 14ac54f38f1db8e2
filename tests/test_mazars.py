"""Verification of the Mazars point law against closed forms written out here.

The expected values below are computed from the formulas of Mazars (1984/1986) directly,
with plain numpy, never through the helpers of ``contactdamage.mazars``; only the objects
under test (``update``, ``stress``, ``weights``, ...) come from the module.
"""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest

from contactdamage import mazars
from contactdamage.mazars import (
    COMPRESSION,
    CYCLING_FLIPS,
    STRAIN_STATES,
    TENSION,
    CyclingPoints,
    MazarsParameters,
    MazarsRangeWarning,
    MazarsState,
    damage,
    damage_function,
    damage_tangent,
    elastic_stress,
    equivalent_strain,
    full_strain,
    principal_strains,
    stress,
    update,
    weights,
)

SQRT2 = math.sqrt(2.0)

# Both sides of the closed-form comparisons evaluate the same formula in double precision;
# they differ by rounding only (a few ulps, amplified at most ~1e2 by 1 - D near D_max),
# so 1e-10 relative is loose enough never to flake and tight enough to catch any slip.
RTOL = 1e-10


def raw_curve(kappa, kappa0, A, B):
    """Mazars damage curve, unclipped, zero at and below the threshold (closed form)."""
    kappa = np.asarray(kappa, dtype=float)
    k = np.where(kappa > kappa0, kappa, kappa0)
    value = 1.0 - kappa0 * (1.0 - A) / k - A * np.exp(-B * (k - kappa0))
    return np.where(kappa > kappa0, value, 0.0)


def uniaxial_tension(e, nu):
    """Strain of a uniaxial stress state in tension along x: diag(e, -nu e, -nu e)."""
    e = np.atleast_1d(np.asarray(e, dtype=float))
    eps = np.zeros((e.size, 3, 3))
    eps[:, 0, 0] = e
    eps[:, 1, 1] = -nu * e
    eps[:, 2, 2] = -nu * e
    return eps


def uniaxial_compression(e, nu):
    """Strain of a uniaxial stress state in compression along x: diag(-e, nu e, nu e)."""
    return -uniaxial_tension(e, nu)


def random_sym(rng, n, scale=1.0):
    a = rng.normal(size=(n, 3, 3))
    return scale * 0.5 * (a + np.swapaxes(a, 1, 2))


def sweep(eps_path, params):
    """Carry the history along a path of (N_steps, 3, 3) strains at one point, committing
    every step as a converged FE step would. Returns D and sigma_xx along the path."""
    state = MazarsState.initial(1, params)
    D, sxx = [], []
    for eps in eps_path:
        state = update(eps[None], state, params)
        D.append(state.D[0])
        sxx.append(stress(eps[None], state.D, params)[0, 0, 0])
    return np.array(D), np.array(sxx)


# ---------------------------------------------------------------------------- 1. tension


@pytest.mark.parametrize("params", [TENSION, COMPRESSION], ids=["TENSION", "COMPRESSION"])
@pytest.mark.parametrize("beta", [1.0, 1.06])
def test_uniaxial_tension_closed_form(params, beta):
    p = dataclasses.replace(params, beta=beta)
    k0 = p.kappa0
    e = np.linspace(0.0, 50.0 * k0, 401)
    eps = uniaxial_tension(e, p.nu)

    # eps_eq = e and alpha_t = 1 exactly in exact arithmetic; the lateral effective stresses
    # lambda (1 - 2 nu) e - 2 mu nu e cancel to rounding, hence 1e-12.
    np.testing.assert_allclose(equivalent_strain(eps), e, rtol=RTOL, atol=0.0)
    alpha_t, alpha_c = weights(eps[1:], p)
    np.testing.assert_allclose(alpha_t, 1.0, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(alpha_c, 0.0, rtol=0.0, atol=1e-12)

    D, sxx = sweep(eps, p)
    # A_t <= 1: the tension curve increases with kappa, so the path maximum is the
    # current value; the clip is the module's documented D_max bound.
    D_ref = np.clip(raw_curve(e, k0, p.A_t, p.B_t), 0.0, p.D_max)
    s_ref = (1.0 - D_ref) * p.E * e
    np.testing.assert_allclose(D, D_ref, rtol=RTOL, atol=1e-14)
    # Absolute floor 1e-10 E k0 (~0.3 Pa) only matters at e = 0 where sigma = 0.
    np.testing.assert_allclose(sxx, s_ref, rtol=RTOL, atol=RTOL * p.E * k0)
    assert D[e <= k0].max() == 0.0
    if p.A_t == 1.0:  # no residual stress: fully damaged (clipped) at 50 kappa0
        assert D[-1] == pytest.approx(p.D_max, abs=1e-15)
    else:  # A_t < 1 leaves the residual tail sigma -> (1 - A_t) E kappa0
        assert sxx[-1] == pytest.approx((1.0 - p.A_t) * p.E * k0, rel=1e-12)

    # Uniaxial stress state: the lateral stresses vanish up to rounding of C:eps.
    s = stress(eps, D, p)
    assert np.abs(s[:, 1, 1]).max() <= 1e-6 * p.E * e.max()


# ------------------------------------------------------------------------ 2. compression


@pytest.mark.parametrize("params", [TENSION, COMPRESSION], ids=["TENSION", "COMPRESSION"])
def test_uniaxial_compression_closed_form(params):
    p = params
    k0, nu = p.kappa0, p.nu
    e = np.linspace(0.0, 50.0 * k0, 401)
    eps = uniaxial_compression(e, nu)

    kappa_ref = SQRT2 * nu * e  # the two lateral extensions nu e
    np.testing.assert_allclose(equivalent_strain(eps), kappa_ref, rtol=RTOL, atol=0.0)
    alpha_t, alpha_c = weights(eps[1:], p)
    np.testing.assert_allclose(alpha_c, 1.0, rtol=0.0, atol=1e-12)
    np.testing.assert_allclose(alpha_t, 0.0, rtol=0.0, atol=1e-12)

    D, sxx = sweep(eps, p)
    # A_c > 1: the raw curve first dips below 0 and at large kappa overshoots 1, so the
    # path-exact closed form is the running maximum of the clipped curve.
    D_ref = np.maximum.accumulate(np.clip(raw_curve(kappa_ref, k0, p.A_c, p.B_c), 0.0, p.D_max))
    s_ref = -(1.0 - D_ref) * p.E * e
    np.testing.assert_allclose(D, D_ref, rtol=RTOL, atol=1e-14)
    np.testing.assert_allclose(sxx, s_ref, rtol=RTOL, atol=RTOL * p.E * k0)


def test_plane_stress_compression_threshold():
    p = COMPRESSION
    nu, k0 = p.nu, p.kappa0
    e_star = k0 / (SQRT2 * nu)  # |eps_xx| at which sqrt(2) nu |eps_xx| = kappa0
    # eps_eq carries a few ulps of rounding; a 1e-9 relative margin is far above that.
    e = np.array([e_star * (1.0 - 1e-9), e_star * (1.0 + 1e-9)])
    eps2 = np.zeros((2, 2, 2))
    eps2[:, 0, 0] = -e
    eps2[:, 1, 1] = nu * e
    eps3 = full_strain(eps2, nu, "plane_stress")
    np.testing.assert_allclose(eps3[:, 2, 2], nu * e, rtol=1e-14)  # -nu/(1-nu)(-e + nu e)
    np.testing.assert_allclose(elastic_stress(eps3, p)[:, 2, 2], 0.0, atol=1e-6)

    # A_c = 1 (thesis range) has no dip: damage starts exactly at the threshold.
    p1 = dataclasses.replace(p, A_c=1.0)
    s1 = update(eps3, MazarsState.initial(2, p1), p1)
    assert s1.D[0] == 0.0
    assert s1.D[1] > 0.0
    np.testing.assert_allclose(s1.D[1], 1.0 - math.exp(-p1.B_c * k0 * 1e-9), rtol=1e-5)

    # Thesis sets (A_c = 1.4, 1.2): kappa leaves kappa0 exactly there, but the raw D_c is
    # negative just above, so the clipped damage is still 0 (see test 6).
    for q in (COMPRESSION, TENSION):
        s = update(eps3, MazarsState.initial(2, q), q)
        assert s.kappa[0] == q.kappa0 and s.kappa[1] > q.kappa0
        assert damage_function(s.kappa[1:], q.kappa0, q.A_c, q.B_c)[0] < 0.0
        assert np.all(s.D_c == 0.0)
        # D_t > 0 there, but weighted by alpha_t = 0 up to rounding (~1e-16).
        assert s.D[0] == 0.0 and s.D[1] <= 1e-15


# ------------------------------------------------------------------- 3. compression peak


def test_compression_peak(capsys):
    p = COMPRESSION
    k0, nu, E = p.kappa0, p.nu, p.E
    sigma_threshold = E * k0 / (SQRT2 * nu)
    e = np.linspace(0.0, 5e-3, 50001)  # 1e-7 strain steps
    eps = uniaxial_compression(e, nu)
    # Monotonic proportional loading from the virgin state: one update per point equals
    # the carried history (checked step by step in test_uniaxial_compression_closed_form).
    state = update(eps, MazarsState.initial(e.size, p), p)
    sxx = stress(eps, state.D, p)[:, 0, 0]
    i = int(np.argmin(sxx))
    ratio, e_peak = -sxx[i] / sigma_threshold, -e[i]
    with capsys.disabled():
        print(
            f"\nMazars COMPRESSION set: peak/threshold = {ratio:.4f}, strain at peak = "
            f"{e_peak:.4e}, peak = {sxx[i] / 1e6:.2f} MPa"
        )

    # Independent maximisation of the closed form (1 - D_c(sqrt2 nu e)) E e.
    from scipy.optimize import minimize_scalar

    def neg(x):
        d = min(max(float(raw_curve(SQRT2 * nu * x, k0, p.A_c, p.B_c)), 0.0), p.D_max)
        return -(1.0 - d) * E * x

    opt = minimize_scalar(neg, bounds=(1e-3, 3e-3), method="bounded", options={"xatol": 1e-10})
    # The grid peak is within one 1e-7 step of the optimum; the stress is flat there, so
    # its error is second order (~(1e-7 / 1e-3)^2 relative).
    assert abs(e[i] - opt.x) <= 2e-7
    assert -sxx[i] == pytest.approx(-opt.fun, rel=1e-6)

    # Thesis: the uniaxial compressive strength is about 3 times the damage threshold
    # stress, reached near -2e-3. Measured 2.878 and -1.86e-3; the bands encode "about".
    assert 2.5 <= ratio <= 3.5
    assert -2.3e-3 <= e_peak <= -1.6e-3


# -------------------------------------------------------------- 4. unload/reload, bounds


def test_unload_reload_keeps_damage():
    p = TENSION
    k0 = p.kappa0
    e_max = 3.0 * k0
    path = np.concatenate(
        [
            np.linspace(0.0, e_max, 31),  # load into the softening branch
            np.linspace(e_max, 0.5 * e_max, 16),  # unload to half strain
            np.linspace(0.5 * e_max, e_max, 16),  # reload to the previous maximum
            np.linspace(e_max, 4.0 * k0, 11),  # load further
        ]
    )
    D, sxx = sweep(uniaxial_tension(path, p.nu), p)
    D_peak = D[30]
    assert D_peak > 0.5
    below = slice(30, 62)
    # The weights are recomputed at every strain: rounding of alpha (~1e-16) is all that
    # can move D, and the history max only lets it go up by that much.
    np.testing.assert_allclose(D[below], D_peak, rtol=0.0, atol=1e-15)
    # Secant unloading: sigma = (1 - D_peak) E e on the unload/reload branch.
    np.testing.assert_allclose(sxx[below], (1.0 - D_peak) * p.E * path[below], rtol=RTOL)
    assert np.all(np.diff(D) >= 0.0)
    assert D[-1] > D_peak


def test_damage_monotone_and_bounded_random():
    rng = np.random.default_rng(20240611)
    p = TENSION
    n, steps = 2000, 15
    state = MazarsState.initial(n, p)
    for _ in range(steps):
        # Log-uniform magnitudes from 1e-6 to 1: from elastic to absurdly large strains.
        scale = 10.0 ** rng.uniform(-6.0, 0.0, size=(n, 1, 1))
        eps = random_sym(rng, n) * scale
        before = state.copy()
        trial = update(eps, state, p)
        for name in ("kappa", "D", "D_t", "D_c"):
            np.testing.assert_array_equal(getattr(state, name), getattr(before, name))
            new, old = getattr(trial, name), getattr(before, name)
            assert np.all(new >= old), name
        for d in (trial.D, trial.D_t, trial.D_c):
            assert np.all((d >= 0.0) & (d <= p.D_max))
        state = trial

    # Huge extension: both curves are clipped at D_max and alpha_t + alpha_c = 1, so
    # D = D_max up to one rounding of the weighted sum (beta = 1).
    eps = random_sym(rng, n)
    eq = np.sqrt(np.sum(np.maximum(np.linalg.eigvalsh(eps), 0.0) ** 2, axis=1))
    huge = update(eps, MazarsState.initial(n, p), p)
    big = eq > 1e-2
    assert big.sum() > n // 2
    np.testing.assert_allclose(huge.D[big], p.D_max, rtol=0.0, atol=1e-15)
    assert huge.D.max() == p.D_max
    assert np.all(huge.D_t[big] == p.D_max) and np.all(huge.D_c[big] == p.D_max)


def test_nonlocal_driving_strain():
    p = COMPRESSION
    eps = uniaxial_tension([0.5 * p.kappa0, 0.5 * p.kappa0], p.nu)
    drive = np.array([0.0, 3.0 * p.kappa0])  # averaged strain from a nonlocal model
    s = update(eps, MazarsState.initial(2, p), p, eps_driving=drive)
    np.testing.assert_array_equal(s.kappa, [p.kappa0, 3.0 * p.kappa0])
    assert s.D[0] == 0.0
    # Local weights (pure tension, alpha_t = 1), nonlocal kappa.
    D_ref = np.clip(raw_curve(3.0 * p.kappa0, p.kappa0, p.A_t, p.B_t), 0.0, p.D_max)
    assert s.D[1] == pytest.approx(float(D_ref), rel=RTOL)
    with pytest.raises(ValueError, match="^eps_driving:"):
        update(eps, MazarsState.initial(2, p), p, eps_driving=np.zeros(3))


# ---------------------------------------------------------------------------- 5. weights


def reference_weights(eps, E, nu):
    """Tensorial route to alpha_t, alpha_c (Mazars 1986): split the effective stress
    tensor by its own eigen-decomposition, map back to strain tensors with the compliance,
    then project on the principal strain directions. Shares no code with the module."""
    lam = E * nu / ((1 + nu) * (1 - 2 * nu))
    mu = E / (2 * (1 + nu))
    eye = np.eye(3)
    sig = lam * np.trace(eps, axis1=1, axis2=2)[:, None, None] * eye + 2 * mu * eps
    w, v = np.linalg.eigh(sig)
    sig_p = np.einsum("nij,nj,nkj->nik", v, np.maximum(w, 0.0), v)
    sig_m = np.einsum("nij,nj,nkj->nik", v, np.minimum(w, 0.0), v)

    def compliance(s):
        return ((1 + nu) * s - nu * np.trace(s, axis1=1, axis2=2)[:, None, None] * eye) / E

    ev, evec = np.linalg.eigh(eps)
    et = np.einsum("nji,njk,nki->ni", evec, compliance(sig_p), evec)
    ec = np.einsum("nji,njk,nki->ni", evec, compliance(sig_m), evec)
    h = ev > 0
    eq2 = np.sum(np.where(h, ev, 0.0) ** 2, axis=1)
    a_t = np.sum(np.where(h, et * (et + ec), 0.0), axis=1) / eq2
    a_c = np.sum(np.where(h, ec * (et + ec), 0.0), axis=1) / eq2
    return a_t, a_c


@pytest.mark.parametrize("nu", [0.2, 0.45, 0.0])
def test_weights_sum_to_one_and_match_tensorial_route(nu):
    p = dataclasses.replace(COMPRESSION, nu=nu)
    rng = np.random.default_rng(7)
    eps = random_sym(rng, 5000, scale=1e-3)
    eq = np.sqrt(np.sum(np.maximum(np.linalg.eigvalsh(eps), 0.0) ** 2, axis=1))
    a_t, a_c = weights(eps, p)
    pos = eq > 0
    # Each weight is one quotient of the same denominator: sum is 1 to a couple of ulps.
    np.testing.assert_allclose((a_t + a_c)[pos], 1.0, rtol=0.0, atol=1e-14)
    assert np.all((a_t >= 0.0) & (a_t <= 1.0) & (a_c >= 0.0) & (a_c <= 1.0))

    # Same formula through a different sequence of operations: agreement to rounding,
    # amplified by the conditioning of eps_t,i + eps_c,i for random states; 1e-9 absolute.
    r_t, r_c = reference_weights(eps[pos], p.E, nu)
    np.testing.assert_allclose(a_t[pos], r_t, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(a_c[pos], r_c, rtol=0.0, atol=1e-9)


def test_weights_without_extension_are_their_limit():
    rng = np.random.default_rng(3)
    a = rng.normal(size=(50, 3, 3))
    eps = -1e-3 * a @ np.swapaxes(a, 1, 2)  # negative (semi)definite: no extension
    a_t, a_c = weights(eps, COMPRESSION)
    assert np.all(a_t == 0.0) and np.all(a_c == 1.0)
    np.testing.assert_array_equal(equivalent_strain(eps), 0.0)
    # The limit from the side of extension: lift the largest principal strain to +delta.
    w, v = np.linalg.eigh(eps)
    for delta in (1e-8, 1e-12):
        lifted = w.copy()
        lifted[:, -1] = delta
        eps_ext = v @ (lifted[:, :, None] * np.swapaxes(v, 1, 2))
        b_t, b_c = weights(eps_ext, COMPRESSION)
        np.testing.assert_allclose(b_t, 0.0, atol=1e-12)
        np.testing.assert_allclose(b_c, 1.0, atol=1e-12)
    # Locally nothing damages without extension; a nonlocal driving strain above kappa0
    # damages a compressed point as it damages one that extends by a hair: no jump in D.
    s = update(eps, MazarsState.initial(50, COMPRESSION), COMPRESSION)
    assert np.all(s.D == 0.0)
    drive = np.full(50, 3e-4)
    at_zero = update(eps, MazarsState.initial(50, COMPRESSION), COMPRESSION, drive)
    hair = update(eps_ext, MazarsState.initial(50, COMPRESSION), COMPRESSION, drive)
    assert np.all(at_zero.D > 0.0)
    np.testing.assert_allclose(at_zero.D, hair.D, rtol=1e-9)


def test_pure_shear():
    p = COMPRESSION
    nu, g = p.nu, 2e-4
    eps2 = np.array([[[0.0, g], [g, 0.0]]])
    eps = full_strain(eps2, nu, "plane_strain")
    # Principal strains (g, -g, 0), tr = 0, effective stress (2 mu g, -2 mu g, 0):
    # eps_t,1 = 2 mu g / E = g / (1 + nu), eps_c,1 = nu g / (1 + nu), only i = 1 extends.
    np.testing.assert_allclose(equivalent_strain(eps), g, rtol=RTOL)
    a_t, a_c = weights(eps, p)
    np.testing.assert_allclose(a_t, 1.0 / (1.0 + nu), rtol=RTOL)
    np.testing.assert_allclose(a_c, nu / (1.0 + nu), rtol=RTOL)
    values, vectors = principal_strains(eps)
    np.testing.assert_allclose(values[0], [-g, 0.0, g], atol=1e-18)
    np.testing.assert_allclose(
        np.einsum("nij,nj,nkj->nik", vectors, values, vectors), eps, atol=1e-18
    )

    s = update(eps, MazarsState.initial(1, p), p)
    D_t = np.clip(raw_curve(g, p.kappa0, p.A_t, p.B_t), 0.0, p.D_max)
    D_c = np.clip(raw_curve(g, p.kappa0, p.A_c, p.B_c), 0.0, p.D_max)
    np.testing.assert_allclose(s.D, a_t * D_t + a_c * D_c, rtol=RTOL)
    p2 = dataclasses.replace(p, beta=1.06)
    s2 = update(eps, MazarsState.initial(1, p2), p2)
    D2 = (1 / (1 + nu)) ** 1.06 * D_t + (nu / (1 + nu)) ** 1.06 * D_c
    np.testing.assert_allclose(s2.D, D2, rtol=RTOL)
    assert s2.D[0] < s.D[0]  # beta > 1 lowers the damage of mixed states


# ------------------------------------------------------------ 6. compression curve dip


def test_compression_curve_dip_is_clipped():
    p = COMPRESSION
    k0 = p.kappa0
    kappa = np.array([1.01 * k0, 1.41 * k0, 2.0 * k0])
    raw = damage_function(kappa, k0, p.A_c, p.B_c)
    ref = 1.0 - k0 * (1.0 - p.A_c) / kappa - p.A_c * np.exp(-p.B_c * (kappa - k0))
    np.testing.assert_allclose(raw, ref, rtol=1e-12)
    assert raw[0] < 0.0 and raw[1] < 0.0 and raw[2] > 0.0
    assert raw[1] == pytest.approx(-1.14e-2, abs=1e-4)  # the raw curve's dip at 1.41 k0
    np.testing.assert_array_equal(damage_function([0.0, k0], k0, p.A_c, p.B_c), 0.0)

    D, D_t, D_c = damage(kappa, np.zeros(3), np.ones(3), p)
    np.testing.assert_array_equal(D_c[:2], 0.0)
    np.testing.assert_array_equal(D[:2], 0.0)
    np.testing.assert_allclose(D[2], ref[2], rtol=1e-12)
    # A negative D_c must not cancel tensile damage in a mixed state.
    D_mix, D_t_mix, _ = damage(kappa[1:2], np.array([0.5]), np.array([0.5]), p)
    np.testing.assert_allclose(D_mix, 0.5 * D_t_mix, rtol=1e-12)


# ------------------------------------------------------------------------ 7. validation

GOOD = dict(E=31e9, nu=0.2, kappa0=1e-4, A_t=0.8, B_t=17000.0, A_c=1.4, B_c=1900.0)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("E", 0.0),
        ("E", -1.0),
        ("nu", 0.5),
        ("nu", -1.0),
        ("nu", 0.7),
        ("kappa0", 0.0),
        ("kappa0", -1e-4),
        ("A_t", -0.1),
        ("A_c", -0.1),
        ("B_t", 0.0),
        ("B_c", -1.0),
        ("beta", 0.0),
        ("D_max", 1.0),
        ("D_max", 0.0),
        ("E", float("nan")),
        ("nu", float("nan")),
        ("kappa0", float("inf")),
        ("B_t", float("nan")),
        ("D_max", float("nan")),
    ],
)
def test_invalid_parameters(field, value):
    with pytest.raises(ValueError, match=rf"^{field}:"):
        MazarsParameters(**{**GOOD, field: value})


def test_invalid_message_and_type():
    with pytest.raises(ValueError, match=r"^E: must be > 0, got -1\.0$"):
        MazarsParameters(**{**GOOD, "E": -1.0})
    with pytest.raises(ValueError, match=r"^nu: must satisfy -1 < nu < 0\.5, got 0\.5$"):
        MazarsParameters(**{**GOOD, "nu": 0.5})
    with pytest.raises(TypeError, match="^E:"):
        MazarsParameters(**{**GOOD, "E": "31 GPa"})


@pytest.mark.parametrize(
    ("field", "value"),
    [("A_t", 0.5), ("B_t", 2e5), ("A_c", 2.0), ("B_c", 500.0), ("kappa0", 3e-4)],
)
def test_out_of_thesis_range_warns(field, value):
    with pytest.warns(MazarsRangeWarning, match=rf"^{field}:"):
        MazarsParameters(**{**GOOD, field: value})


def test_thesis_sets_do_not_warn_and_lame():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for p in (COMPRESSION, TENSION):
            dataclasses.replace(p)
            dataclasses.replace(p, beta=1.06)
    p = COMPRESSION
    assert isinstance(p.E, float) and p.beta == 1.0 and p.D_max == 0.9999
    # 3D Lamé constants for E = 31 GPa, nu = 0.2.
    assert p.lame_lambda == pytest.approx(31e9 * 0.2 / (1.2 * 0.6), rel=1e-14)
    assert p.lame_mu == pytest.approx(31e9 / 2.4, rel=1e-14)
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.E = 1.0  # type: ignore[misc]


# ----------------------------------------------------------------- 8. plane kinematics


def test_plane_strain_and_stress_completion():
    p = COMPRESSION
    nu = p.nu
    rng = np.random.default_rng(11)
    a = rng.normal(size=(100, 2, 2)) * 1e-4
    eps2 = 0.5 * (a + np.swapaxes(a, 1, 2))

    e_ps = full_strain(eps2, nu, "plane_strain")
    np.testing.assert_array_equal(e_ps[:, :2, :2], eps2)
    np.testing.assert_array_equal(e_ps[:, 2, :], 0.0)
    np.testing.assert_array_equal(e_ps[:, :, 2], 0.0)
    s = elastic_stress(e_ps, p)
    scale = p.E * 1e-4  # stress magnitude of the sample
    # sigma_zz = lambda tr(eps) = nu (sigma_xx + sigma_yy): two roundings of O(scale).
    np.testing.assert_allclose(
        s[:, 2, 2], nu * (s[:, 0, 0] + s[:, 1, 1]), rtol=RTOL, atol=1e-12 * scale
    )

    e_pl = full_strain(eps2, nu, "plane_stress")
    np.testing.assert_allclose(
        e_pl[:, 2, 2], -nu / (1 - nu) * (eps2[:, 0, 0] + eps2[:, 1, 1]), rtol=1e-14
    )
    np.testing.assert_allclose(elastic_stress(e_pl, p)[:, 2, 2], 0.0, atol=1e-12 * scale)

    e3 = random_sym(rng, 4)
    np.testing.assert_array_equal(full_strain(e3, nu, "3d"), e3)
    assert STRAIN_STATES == ("3d", "plane_strain", "plane_stress")
    with pytest.raises(ValueError, match="^state:"):
        full_strain(eps2, nu, "axisymmetric")
    with pytest.raises(ValueError):
        full_strain(e3, nu, "plane_strain")  # 3x3 given for a plane state

    # Damaged stress is the secant one, pointwise.
    D = rng.uniform(0.0, 0.9, size=100)
    np.testing.assert_allclose(stress(e_ps, D, p), (1 - D)[:, None, None] * s, rtol=1e-15)


def test_damage_tangent_against_closed_form():
    """Biaxial plane-strain extension (ε = diag(a, b), a, b > 0): all effective stresses are
    tensile, so α_t = 1 and D = D_t(√(a² + b²)), whose gradient is written out here:
    dD/dε_xx = D_t'(κ) a/κ, dD/dε_yy = D_t'(κ) b/κ, dD/dε_xy = 0 with
    D_t'(κ) = κ0(1 − A_t)/κ² + A_t B_t exp(−B_t(κ − κ0)). The tangent is in closed form
    too: the two agree to rounding (1e-12); the central differences of step 1e-6 κ0 to
    their truncation error ~ (h/κ0)² and rounding (D ~ 1 over 2h ~ 2e-10: ~1e-6 absolute
    on slopes ~ 1e4, 1e-10 relative), within 1e-7."""
    p = TENSION
    rng = np.random.default_rng(7)
    a, b = rng.uniform(1.2e-4, 6e-4, size=(2, 50))
    eps = np.zeros((50, 2, 2))
    eps[:, 0, 0], eps[:, 1, 1] = a, b
    committed = MazarsState.initial(50, p)
    kappa = np.hypot(a, b)
    slope = p.kappa0 * (1 - p.A_t) / kappa**2 + p.A_t * p.B_t * np.exp(-p.B_t * (kappa - p.kappa0))
    for tangent, rtol in ((damage_tangent(eps, committed, p, "plane_strain"), 1e-12),
                          (mazars.damage_tangents_by_differences(
                              eps, committed, p, "plane_strain")[0], 1e-7)):
        np.testing.assert_allclose(tangent[:, 0, 0], slope * a / kappa, rtol=rtol)
        np.testing.assert_allclose(tangent[:, 1, 1], slope * b / kappa, rtol=rtol)
        np.testing.assert_allclose(tangent[:, 0, 1], 0.0, atol=rtol * slope.max())
    # Below the threshold, or where the history holds D, the tangent vanishes.
    held = MazarsState(kappa=2 * kappa, D=np.full(50, 0.99), D_t=np.full(50, 0.99),
                       D_c=np.zeros(50))
    assert np.all(damage_tangent(eps, held, p, "plane_strain") == 0.0)


@pytest.mark.parametrize("state", ["plane_strain", "plane_stress"])
@pytest.mark.parametrize("name", ["COMPRESSION", "TENSION"])
def test_closed_form_tangents_are_the_differences_of_the_update(name, state):
    """Mixed tension-compression states (random strains of a few κ0) from a virgin and from
    an unrelated damaged history (loading, unloading and weight changes at fixed κ all
    occur): the closed-form dD/dε (local model) and dD/dε, dD/dε̄ (a driving strain 0.5 to
    1.5 times the local one) equal the central differences of the whole update within
    1e-7 of the largest slope (their truncation and rounding error, see above; measured:
    6e-10). Only the kinks are left out: a central difference across D = max(D_n, ...) or
    a clip gives half the slope there (none of these random points sits on one)."""
    p = getattr(mazars, name)
    rng = np.random.default_rng(11)

    def strains(n):
        e = rng.normal(size=(n, 2, 2)) * 3 * p.kappa0
        return 0.5 * (e + np.swapaxes(e, 1, 2))

    eps = strains(3000)
    damaged = mazars.update(full_strain(strains(3000), p.nu, state),
                            MazarsState.initial(3000, p), p)
    eps_eq = mazars.equivalent_strain(full_strain(eps, p.nu, state))
    for history in (MazarsState.initial(3000, p), damaged):
        for driving in (None, eps_eq * rng.uniform(0.5, 1.5, 3000)):
            G, H = mazars.damage_tangents(eps, history, p, state, driving)
            G_fd, H_fd = mazars.damage_tangents_by_differences(eps, history, p, state,
                                                               driving)
            assert np.abs(G_fd).max() > 0
            assert np.abs(G - G_fd).max() <= 1e-7 * np.abs(G_fd).max()
            if driving is not None:
                assert np.abs(H - H_fd).max() <= 1e-7 * np.abs(H_fd).max()


def _central(function, eps, h):
    """Central differences of a point function over the in-plane strain components."""
    out = np.zeros_like(eps)
    for i in range(2):
        for j in range(2):
            de = np.zeros((2, 2))
            de[i, j] += 0.5 * h
            de[j, i] += 0.5 * h
            out[:, i, j] = (function(eps + de) - function(eps - de)) / (2 * h)
    return out


@pytest.mark.parametrize("state", ["plane_strain", "plane_stress"])
def test_equivalent_strain_tangent_matches_differences(state):
    rng = np.random.default_rng(3)
    eps = rng.standard_normal((50, 2, 2)) * 1e-4
    eps = 0.5 * (eps + np.swapaxes(eps, 1, 2))
    exact = mazars.equivalent_strain_tangent(eps, 0.2, state)
    fd = _central(lambda e: mazars.equivalent_strain(mazars.full_strain(e, 0.2, state)),
                  eps, 1e-10)
    assert np.max(np.abs(exact - fd)) < 1e-6 * np.max(np.abs(fd))


def test_driven_tangents_take_the_loading_branch_at_the_front():
    """At the front (driving strain = kappa_n) dD/d(eps_bar) is the loading slope dD/dkappa,
    not the half a central difference across the kink of max(kappa_n, eps_bar) gives; away
    from it the tangents are the plain central differences of the update."""
    p = mazars.COMPRESSION
    eps = np.zeros((2, 2, 2))
    eps[:, 0, 0], eps[:, 1, 1] = 3e-4, -1e-4
    kappa = np.array([3e-4, 3e-4])
    committed = mazars.update(mazars.full_strain(eps, p.nu, "plane_strain"),
                              mazars.MazarsState.initial(2, p), p, eps_driving=kappa)
    driving = np.array([3e-4, 4e-4])  # on the front, and loading past it
    _, slope = mazars.driven_damage_tangents(eps, committed, p, "plane_strain", driving)
    h = 1e-12
    eps3 = mazars.full_strain(eps, p.nu, "plane_strain")
    forward = (mazars.update(eps3, committed, p, driving + h).D
               - mazars.update(eps3, committed, p, driving).D) / h
    assert slope[0] == pytest.approx(forward[0], rel=1e-4)
    assert slope[1] == pytest.approx(forward[1], rel=1e-4)
    assert forward[0] > 0
    # The committed history is left as it was.
    assert np.array_equal(committed.kappa, kappa)


def _state(D):
    D = np.asarray(D, dtype=float)
    return MazarsState(kappa=1e-4 + D * 1e-3, D=D.copy(), D_t=D.copy(), D_c=np.zeros_like(D))


TOLERANCE = 1e-3  # a damage


def test_cycling_points_are_held_then_released():
    committed = _state([0.2, 0.2])
    guard = CyclingPoints(2, TOLERANCE)
    # Point 0 flips between growing by 1e-4 and staying at D_n, as at a kink; point 1 grows.
    held = None
    for k in range(CYCLING_FLIPS + 1):
        trial = _state([0.2 + (1e-4 if k % 2 == 0 else 0.0), 0.25])
        held = guard.hold(trial, committed)
    assert held.tolist() == [True, False]
    assert guard.value[0] == pytest.approx(0.2 + 1e-4)  # held where it was then
    assert trial.D[1] == 0.25  # untouched
    # Held while its law stays within the tolerance of the held value, released past it.
    trial = _state([0.2, 0.25])
    assert guard.hold(trial, committed)[0] and trial.D[0] == pytest.approx(0.2 + 1e-4)
    assert guard.gap() == pytest.approx(1e-4)
    trial = _state([0.2 + 1e-4 + 5 * TOLERANCE, 0.25])
    assert not guard.hold(trial, committed)[0]
    assert trial.D[0] == pytest.approx(0.2 + 1e-4 + 5 * TOLERANCE)
    assert guard.flips[0] == 0  # it must cycle again to be held again
    guard.reset()
    assert not guard.held.any() and not guard.flips.any()


def test_held_values_bisect_to_the_law():
    # One held point whose law answers a held value v with f(v): the fixed point v <- f(v)
    # alone converges slowly (f' = -0.9) or runs away (f' = 1.5, a softening point that
    # localises); the secant steps inside their bracket find the root either way.
    for f, solution in ((lambda v: 0.5 - 0.9 * v, 0.5 / 1.9), (lambda v: 1.5 * v - 0.1, 0.2)):
        _check_settles(f, solution)


def test_a_held_value_at_a_jump_of_its_law_is_found():
    """A law that jumps down across v = 0.3 (the solve switched another point there), its
    gap +2e-3 below and -2e-3 above, has no root (neither branch's root lies on its own
    side): the search closes its bracket on the jump (at_jump), where the gap stays and the
    open gap, what the search can still close, is zero (solver.hold_sweeps then gives up)."""
    committed = _state([0.0])
    guard = CyclingPoints(1, tolerance=0.5)
    guard.held[0], guard.value[0] = True, 0.1
    sweeps = 0
    while sweeps < 60:
        v = guard.value[0]
        guard.hold(_state([0.5 * v + 0.15 + (2e-3 if v < 0.3 else -2e-3)]), committed)
        if guard.open_gap() <= 1e-3:
            break
        guard.settle(committed)
        sweeps += 1
    assert sweeps < 40  # bisection from a bracket of 0.1 to JUMP_WIDTH: 17 halvings
    assert guard.at_jump()[0]
    assert guard.value[0] == pytest.approx(0.3, abs=2 * mazars.JUMP_WIDTH)
    assert guard.gap() == pytest.approx(2e-3, rel=1e-3)
    assert guard.open_gap() == 0.0
    # A continuous law is never taken for a jump: it is solved (test above).
    guard = CyclingPoints(1, tolerance=0.5)
    guard.held[0], guard.value[0] = True, 0.1
    for _ in range(40):
        guard.hold(_state([max(0.0, 0.5 - 0.9 * guard.value[0])]), committed)
        assert not guard.at_jump()[0]
        if guard.gap() <= 1e-9:
            break
        guard.settle(committed)
    assert guard.open_gap() == guard.gap() <= 1e-9


def _check_settles(f, solution):
    committed = _state([0.0])
    guard = CyclingPoints(1, tolerance=0.5)
    guard.held[0], guard.value[0] = True, 0.1
    for _ in range(40):
        trial = _state([max(0.0, f(guard.value[0]))])
        guard.hold(trial, committed)
        if guard.gap() <= 1e-6:
            break
        guard.settle(committed)
    assert guard.gap() <= 1e-6
    assert guard.value[0] == pytest.approx(solution, abs=1e-6)


def test_closed_form_principal_values_match_eigvalsh():
    """Plane strains take the closed form; it gives eigvalsh's values to rounding, also with
    eps_zz below, between and above the in-plane pair, repeated values and pure shear."""
    rng = np.random.default_rng(7)
    eps = rng.normal(size=(2000, 2, 2)) * 1e-4
    eps[:5] = [[[1e-4, 0], [0, 1e-4]], [[0, 2e-4], [2e-4, 0]], [[0, 0], [0, 0]],
               [[-1e-4, 3e-5], [3e-5, -1e-4]], [[2e-4, 0], [0, -2e-4]]]
    for state in ("plane_stress", "plane_strain"):
        eps3 = mazars.full_strain(eps, 0.2, state)
        expected = np.linalg.eigvalsh(0.5 * (eps3 + np.swapaxes(eps3, 1, 2)))
        np.testing.assert_allclose(mazars._principal_values(eps3), expected, rtol=0,
                                   atol=1e-15 * 1e-4)
    eps3 = mazars.full_strain(rng.normal(size=(50, 3, 3)) * 1e-4, 0.2, "3d")  # xz, yz shear
    np.testing.assert_allclose(mazars._principal_values(eps3),
                               np.linalg.eigvalsh(0.5 * (eps3 + np.swapaxes(eps3, 1, 2))),
                               rtol=0, atol=1e-15 * 1e-4)
