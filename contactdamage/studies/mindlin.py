"""Cattaneo-Mindlin: the stick zone of a cylinder pressed, then sheared, on a flat.

By default the built-in ``mindlin`` scene, a concrete half disk on a block of the same
concrete (two bodies, where the formula is exact); with ``rigid`` the ``hertz`` half disk on
a rigid plane, which moves along +x (there the normal and tangential problems couple). In
both, the flat top is lowered by ``approach`` over load factor 0 to 0.5 (the normal load P,
measured), then the top (or the plane) is shifted by ``shift`` over 0.5 to 1 (the
tangential load Q, measured). Each step measures P, Q / (mu P), the contact half-width a
against Hertz and the stick half-width c fitted to the slack of the sticking nodes, against
``sqrt(1 - Q / (mu P))``; the last one the tangential traction against Cattaneo-Mindlin's.
``demos/mindlin.py`` is its command line; docs/contact.md says what the numbers show.

The measurements need the live problem at every step (the pair's forces and its nodes), so
the study runs the stepper itself, as ``contactdamage.api.run`` does, without the results.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.friction import STICK
from contactdamage.geometry import build_mesh
from contactdamage.post.hertz import cattaneo_traction, closed_form, fit_stick, stick_half_width
from contactdamage.post.tables import markdown, write_csv
from contactdamage.problem import DamageProblem
from contactdamage.scene import apply_overrides, read_scene_table, scene_from_dict
from contactdamage.stepping import run_steps

# Options: ``rigid`` on a rigid plane (else on a block), ``frictionless_normal_stage``
# friction only from load factor 0.5 on (``contact.friction_from``), the top lowered by
# ``approach`` (m), shifted by ``shift`` (m), ``fine_size`` the element size at the contact.
DEFAULT = {"rigid": False, "frictionless_normal_stage": False, "method": "penalty", "mu": 0.5,
           "approach": 5.6e-4, "shift": 3.0e-4, "fine_size": 5e-4, "steps": 8}
QUICK = {"fine_size": 1e-3, "steps": 4}

COLUMNS = {"load_factor": ("load factor", ".4f"), "Q_over_muP": ("Q/(μP)", ".4f"),
           "a_over_a_hertz": ("a / a_Hertz (width)", ".4f"),
           "c_fit_over_a": ("c / a (fit)", ".4f"), "formula": ("sqrt(1 − Q/(μP))", ".4f"),
           "error_pct": ("difference (%)", "+.2f"),
           "c_over_a_width": ("c / a (stick width)", ".4f")}


def scene(settings: dict, *extra: str):
    """The scene of the run: ``mindlin`` (two bodies) or the ``hertz`` half disk (rigid).

    Args:
        settings: The options (``DEFAULT``, ``QUICK`` or a mix).
        extra: More ``KEY=VALUE`` overrides, last.
    """
    if not settings["rigid"]:
        data, _ = read_scene_table("mindlin")
        overrides = [f"supports.0.value={settings['shift']}"]
    else:
        data, _ = read_scene_table("hertz")
        data["supports"] = [{"group": "top", "fix": ["x"], "value": settings["shift"],
                             "ramp": [0.5, 1.0]}]
        overrides = ["geometry.half_disk=true", 'loading.kind="displacement"',
                     'loading.component="y"', "loading.ramp_to=0.5"]
    friction_from = 0.5 if settings["frictionless_normal_stage"] else 0.0
    return scene_from_dict(apply_overrides(data, overrides + [
        f"geometry.fine_size={settings['fine_size']}", f"loading.value={-settings['approach']}",
        f"loading.steps={settings['steps']}", f'contact.0.method="{settings["method"]}"',
        f"contact.0.friction={settings['mu']}", "output.fields=false",
        f"contact.0.friction_from={friction_from}", *extra]))


def hertz(scene) -> Callable[[float], tuple[float, float]]:
    """P -> Hertz's (a, p0) of the scene's cylinder, on its block or on a rigid plane."""
    body, R = scene.materials["cylinder"], scene.geometry.radius
    block = scene.materials.get("block")
    return lambda P: closed_form(P, R, body.E, body.nu, *((block.E, block.nu) if block else ()))


def sticking(nodes: dict) -> np.ndarray:
    """The contact nodes in stick."""
    return nodes["status"] == STICK


def fitted_stick_half_width(nodes: dict, mu: float) -> float:
    """The stick half-width c (m) fitted to the slack ``mu p - |t|`` of the sticking nodes
    (:func:`contactdamage.post.hertz.fit_stick`).

    Args:
        nodes: The pair's gathered friction nodes (``x``, ``pressure``,
            ``tangential_traction``, ``status``).
        mu: The friction coefficient.
    """
    stick = sticking(nodes)
    slack = mu * nodes["pressure"] - np.abs(nodes["tangential_traction"])
    return fit_stick(nodes["x"][stick], slack[stick])[0]


def contact_of(problem):
    """The contact that carries the cylinder: the rigid plane's or the pair's."""
    return problem.contact if problem.contact is not None else problem.pairing


def step_row(problem, mu: float, load_factor: float) -> dict:
    """The measures of a converged step (collective)."""
    contact = contact_of(problem)
    P, Q = contact.force(), contact.friction.force()
    width, stick = contact.width(), contact.friction.stick_width()
    a = hertz(problem.scene)(P)[0]
    nodes = contact.friction.gathered()
    c_fit = math.nan
    if Q > 1e-3 * mu * P and sticking(nodes).sum() >= 3:
        c_fit = fitted_stick_half_width(nodes, mu)
    formula = stick_half_width(1.0, P, Q, mu)
    return {"load_factor": load_factor, "P": P, "Q_over_muP": Q / (mu * P),
            "a_over_a_hertz": width / 2 / a, "c_over_a_width": stick / width,
            "c_fit_over_a": c_fit / a, "formula": formula,
            "error_pct": 100 * (c_fit / a / formula - 1)}


def progress(row: dict) -> str:
    """One line on a step."""
    return (f"load {row['load_factor']:.4f}  P {row['P']:.4e}  Q/(mu P) {row['Q_over_muP']:.4f}"
            f"  a/a_Hertz {row['a_over_a_hertz']:.4f}  c/a {row['c_over_a_width']:.4f}  "
            f"c_fit/a_Hertz {row['c_fit_over_a']:.4f}  formula {row['formula']:.4f}")


def run(settings: dict, *extra: str, on_row=None, comm=MPI.COMM_WORLD):
    """Run the study: the problem at its end, how the run ended and the rows of its steps.

    Args:
        settings: The options.
        extra: More overrides.
        on_row: Called with each step's row and the problem (a progress line, say).
        comm: The communicator.
    """
    s = scene(settings, *extra)
    problem = DamageProblem(s, build_mesh(s.geometry, comm, gdim=2))
    rows = []

    def on_step(record) -> None:
        rows.append(step_row(problem, settings["mu"], record.load_factor))
        if on_row is not None:
            on_row(rows[-1], problem)

    result = run_steps(problem, on_step, log=lambda line: None)
    return problem, result, rows


def final_profile(problem, mu: float) -> dict:
    """The final state's traction profile: the nodes' ``x``, ``p``, ``t`` and
    Cattaneo-Mindlin's ``exact`` there, Hertz's ``a``, ``p0``, ``P``, ``Q`` and ``c``
    (collective)."""
    contact = contact_of(problem)
    nodes = contact.friction.gathered()
    P, Q = contact.force(), contact.friction.force()
    a, p0 = hertz(problem.scene)(P)
    c = stick_half_width(a, P, Q, mu)
    x = nodes["x"]
    return {"x": x, "p": nodes["pressure"], "t": nodes["tangential_traction"],
            "exact": cattaneo_traction(x, a, p0, mu, c), "a": a, "p0": p0, "P": P, "Q": Q,
            "c": c}


def write_tables(rows: list[dict], profile: dict, mu: float, dofs: int, command: str,
                 table: Path) -> None:
    """The steps as ``<table>.csv`` and ``.md``, the final traction profile against the
    closed form as ``<table>.png``. Rank 0 only.

    Args:
        rows: The steps' rows.
        profile: :func:`final_profile`.
        mu: The friction coefficient.
        dofs: The problem's displacement dofs.
        command: The command line, for the markdown's first line.
        table: The path of the tables, without a suffix.
    """
    write_csv(rows, table.with_suffix(".csv"))
    lines = [f"`{command}` ({dofs} dofs):", ""]
    lines += markdown([r for r in rows if r["Q_over_muP"] > 1e-3], COLUMNS)
    table.with_suffix(".md").write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x, p, t = profile["x"], profile["p"], profile["t"]
    a, p0, c = profile["a"], profile["p0"], profile["c"]
    order = np.argsort(x)
    fig, ax = plt.subplots(figsize=(5.5, 3.6), constrained_layout=True)
    xs = np.linspace(-a, a, 401)
    ax.plot(1e3 * xs, cattaneo_traction(xs, a, p0, mu, c) / (mu * p0), "k-",
            label="Cattaneo–Mindlin")
    ax.plot(1e3 * x[order], np.abs(t[order]) / (mu * p0), "o", ms=3, label="|t|, FE")
    ax.plot(1e3 * x[order], p[order] / p0, "-", lw=0.8, label="p / p0, FE")
    ax.set(xlabel="x (mm)", ylabel="traction / (μ p0)", xlim=(-1.2e3 * a, 1.2e3 * a),
           title=f"Q/(μP) = {profile['Q'] / (mu * profile['P']):.2f}, c/a = {c / a:.3f}")
    ax.legend(fontsize=8)
    fig.savefig(table.with_suffix(".png"), dpi=110)
