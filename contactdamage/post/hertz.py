"""Hertz line contact: the closed form, and how a computed pressure profile is measured.

A cylinder of radius ``R`` pressed on a rigid plane by a line load ``P`` (N per metre of
length) in plane strain touches it over ``|x| <= a`` with the elliptic pressure
``p(x) = p0 sqrt(1 - x^2 / a^2)``:

    a = sqrt(4 P R / (pi E*)),   p0 = 2 P / (pi a),   E* = E / (1 - nu^2)

(the rigid plane contributes no compliance to ``E*``). It assumes ``a << R`` (both bodies
are half-spaces near the contact); the corrections are of order ``(a / R)^2``.

Two measurements of a computed profile (nodal pressures along the contact boundary):

* the **edge**: where ``p^2``, interpolated linearly through the last two nodes in contact,
  vanishes (``p^2`` is linear in ``a - x`` near the edge). It is local: its error is a
  fraction of the element size ``h`` and depends on where the nodes fall.
* the **fit**: least squares of ``p^2 = p0^2 - (p0 / a)^2 x^2`` (linear in ``x^2``) over the
  nodes in contact. It uses the whole profile, so its error is far below ``h / a``.

Pure numpy: no DOLFINx.
"""

from __future__ import annotations

import math

import numpy as np


def closed_form(P: float, R: float, E: float, nu: float,
                E2: float | None = None, nu2: float | None = None) -> tuple[float, float]:
    """Hertz half-width ``a`` (m) and peak pressure ``p0`` (Pa) of a cylinder on a plane.

    Args:
        P: Line load of the full cylinder, N/m.
        R: Radius, m.
        E: Young's modulus of the cylinder, Pa.
        nu: Its Poisson's ratio (plane strain).
        E2: Young's modulus of an elastic half-space under it (default: a rigid plane);
            ``1 / E* = (1 - nu^2) / E + (1 - nu2^2) / E2``, so ``E* = E / (2 (1 - nu^2))``
            for identical bodies.
        nu2: Its Poisson's ratio (default ``nu``).
    """
    compliance = (1.0 - nu * nu) / E
    if E2 is not None:
        nu2 = nu if nu2 is None else nu2
        compliance += (1.0 - nu2 * nu2) / E2
    e_star = 1.0 / compliance
    a = math.sqrt(4.0 * P * R / (math.pi * e_star))
    return a, 2.0 * P / (math.pi * a)


def edge(x: np.ndarray, pressure: np.ndarray) -> float:
    """Half-width where the pressure vanishes, from the last two nodes in contact.

    Near the edge the Hertz pressure goes like ``sqrt(a - x)``, so ``p^2`` (not ``p``) is
    interpolated linearly through the last two nodes with a positive pressure and
    extrapolated to zero; the edge lies between the last node in contact and the next.

    Args:
        x: Distances of the nodes from the centre of the contact (N,), any order.
        pressure: Their contact pressures (N,).
    """
    order = np.argsort(x)
    x, p = np.asarray(x)[order], np.asarray(pressure)[order]
    inside = np.flatnonzero(p > 0)
    if len(inside) < 2:
        return float(x[inside[0]]) if len(inside) else 0.0
    i = inside.max()
    q2, q1 = p[i - 1] ** 2, p[i] ** 2
    if q2 <= q1:  # not a square-root edge: stay at the last node in contact
        return float(x[i])
    return float(x[i] + q1 / (q2 - q1) * (x[i] - x[i - 1]))


def fit(x: np.ndarray, pressure: np.ndarray) -> tuple[float, float]:
    """Half-width ``a`` and peak ``p0`` of the Hertz profile fitted to nodal pressures.

    Args:
        x: Distances of the nodes from the centre of the contact (N,).
        pressure: Their contact pressures (N,); only the positive ones are used.

    Returns:
        ``(a, p0)`` of the least-squares fit of ``p^2`` against ``x^2``.
    """
    x, p = np.asarray(x), np.asarray(pressure)
    m = p > 0
    A = np.vstack([np.ones(m.sum()), x[m] ** 2]).T
    (c0, c1), *_ = np.linalg.lstsq(A, p[m] ** 2, rcond=None)
    return math.sqrt(-c0 / c1), math.sqrt(c0)


def stick_half_width(a: float, P: float, Q: float, mu: float) -> float:
    """Cattaneo-Mindlin's stick half-width ``c = a sqrt(1 - Q / (mu P))`` (0 at sliding).

    Valid for a constant normal load ``P`` followed by a growing tangential load
    ``0 <= Q <= mu P`` between elastically similar bodies (the normal and tangential
    problems then uncouple; Johnson, *Contact Mechanics*, 1985, section 7.1).
    """
    return a * math.sqrt(max(1.0 - Q / (mu * P), 0.0))


def cattaneo_traction(x: np.ndarray, a: float, p0: float, mu: float, c: float) -> np.ndarray:
    """Magnitude of the Cattaneo-Mindlin tangential traction of a 2D Hertz contact.

    ``q(x) = mu p0 sqrt(1 - x^2 / a^2)`` (full slip) minus, over the stick zone ``|x| < c``,
    the corrective ``mu p0 (c / a) sqrt(1 - x^2 / c^2)``; 0 outside the contact.
    """
    x = np.asarray(x, dtype=float)
    q = mu * p0 * np.sqrt(np.clip(1.0 - (x / a) ** 2, 0.0, None))
    if c > 0:
        q = q - mu * p0 * (c / a) * np.sqrt(np.clip(1.0 - (x / c) ** 2, 0.0, None))
    return q


def fit_stick(x: np.ndarray, slack: np.ndarray) -> tuple[float, float]:
    """Stick half-width ``c`` and centre ``e`` fitted to the slack of the stick nodes.

    In Cattaneo-Mindlin's stick zone the slack ``mu p - |t|`` is the corrective traction
    ``mu p0 (c / a) sqrt(1 - (x - e)^2 / c^2)``, so its square is a parabola in ``x``: its
    least-squares fit over the sticking nodes gives ``c`` and ``e`` with an error far below
    the element size (the analogue of :func:`fit` for the pressure). A threshold on the slack
    (where a node turns from stick to slip) would be a fraction of ``h`` off.

    Args:
        x: Coordinates of the sticking nodes along the contact (N,), N >= 3.
        slack: Their ``mu p - |t|`` (N,), positive.

    Returns:
        ``(c, e)``.
    """
    c2, c1, c0 = np.polyfit(np.asarray(x), np.asarray(slack) ** 2, 2)
    scale = -c2
    e = c1 / (2.0 * scale)
    return math.sqrt(c0 / scale + e * e), e
