"""Hertz contact: an elastic cylinder pressed on a rigid plane, against the closed form.

The built-in scene ``hertz`` (a quarter disk in plane strain, refined at the contact, a
pressure q on its flat top: the full cylinder under the line load ``P = 2 R q``). Measures
the contact half-width and the peak pressure four ways (the fit and the edge of the nodal
pressures, the fitted and the largest nodal peak; :mod:`contactdamage.post.hertz`) against
``a = sqrt(4 P R / (pi E*))``, ``p0 = 2 P / (pi a)``; the refinement study of
docs/contact.md (h = a/10 ... a/80 for penalty and Nitsche, and the penalty's gamma at
h = a/40) writes ``hertz_refinement.md``. ``demos/hertz.py`` is its command line.

The measurements read the contact's nodal pressures of the live problem, so the study runs
the stepper itself (with a results writer for the demo's run).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage import api, compat
from contactdamage.geometry import build_mesh
from contactdamage.output import ResultsWriter
from contactdamage.post import hertz
from contactdamage.problem import DamageProblem
from contactdamage.stepping import run_steps

SCENE = "hertz"
NO_FILES = ["output.fields=false", "output.plots=false"]
# The refinement study: element sizes at the contact a / division, penalty and Nitsche at
# the scene's gamma = 100 (Nitsche theta = 1), and the penalty's gamma at one of them.
METHODS = ("penalty", "nitsche")
GAMMAS = (1, 10, 100, 1000)

# Options: None keeps the scene file's value (penalty, gamma 100, a/39 at the contact).
DEFAULT = {"method": None, "gamma": None, "theta": None, "fine_size": None,
           "divisions": (10, 20, 40, 80), "gamma_division": 40}
QUICK = {"fine_size": 5e-4, "divisions": (10, 20), "gamma_division": 20}

ERRORS = ("a_edge", "a_fit", "p0_max", "p0_fit")  # the four measures, in the tables' order


def overrides(settings: dict) -> list[str]:
    """The scene overrides of the options that are set."""
    out = []
    if settings.get("method"):
        out.append(f'contact.0.method="{settings["method"]}"')
    if settings.get("gamma"):
        out.append(f"contact.0.gamma={settings['gamma']}")
    if settings.get("theta") is not None:
        out.append(f"contact.0.theta={settings['theta']}")
    if settings.get("fine_size"):
        out.append(f"geometry.fine_size={settings['fine_size']}")
    return out


def line_load(scene, load_factor: float = 1.0) -> float:
    """The full cylinder's line load P (N/m): the quarter disk's top pressure q times 2 R."""
    return 2 * scene.geometry.radius * scene.loading.value * load_factor


def closed_form(scene, load_factor: float = 1.0) -> tuple[float, float]:
    """Hertz's half-width a (m) and peak pressure p0 (Pa) of the scene at a load factor: on
    a rigid plane, or on the elastic ``block`` of ``hertz_block``."""
    body, block = scene.materials["cylinder"], scene.materials.get("block")
    return hertz.closed_form(line_load(scene, load_factor), scene.geometry.radius, body.E,
                             body.nu, *((block.E, block.nu) if block is not None else ()))


def contact_pressures(problem) -> tuple[np.ndarray, np.ndarray]:
    """The slave nodes' x and contact pressures, every rank's, on every rank (collective):
    the rigid contact's nodal pressures, or the two-body pairing's (its master displacement
    ``P u`` brought up to the current ``u`` first)."""
    comm = problem.comm
    terms = problem.contact
    if problem.pairing is not None:
        terms = problem.pairing
        terms.transfer(compat.petsc_vec(problem.u))
    nodes = terms.nodal()
    return (np.concatenate(comm.allgather(nodes["x"][:, 0])),
            np.concatenate(comm.allgather(nodes["pressure"])))


def measure(problem) -> dict:
    """Hertz's values and the computed ones at the problem's load factor (collective).

    Returns:
        ``P`` (N/m), ``R``, Hertz's ``a`` and ``p0``, the measured ``a_fit``, ``p0_fit``
        (least squares of p² against x²), ``a_edge`` (where p² vanishes), ``p0_max`` (the
        largest nodal pressure) and ``force`` (the quarter's contact force, N/m).
    """
    scene = problem.scene
    load_factor = float(problem.load_factor.value)
    a, p0 = closed_form(scene, load_factor)
    x, p = contact_pressures(problem)
    a_fit, p0_fit = hertz.fit(x, p)
    return {"P": line_load(scene, load_factor), "R": scene.geometry.radius, "a": a, "p0": p0,
            "a_fit": a_fit, "a_edge": hertz.edge(x, p), "p0_fit": p0_fit, "p0_max": p.max(),
            "force": problem.contact.force()}


def errors(problem) -> dict:
    """Relative errors of the computed half-width and peak pressure against Hertz, and of
    the contact force against the quarter's P / 2; with ``a/R`` (collective)."""
    m = measure(problem)
    return {"a/R": m["a"] / m["R"], "a_edge": m["a_edge"] / m["a"] - 1,
            "a_fit": m["a_fit"] / m["a"] - 1, "p0_max": m["p0_max"] / m["p0"] - 1,
            "p0_fit": m["p0_fit"] / m["p0"] - 1, "force": m["force"] / (m["P"] / 2) - 1}


def report(problem) -> list[str]:
    """The comparison with Hertz, as lines (collective)."""
    m, scene = measure(problem), problem.scene
    c = scene.contacts[0]
    lines = ["", f"{c.method} (gamma {c.gamma:g}"
             f"{f', theta {c.theta}' if c.method == 'nitsche' else ''}), element size at the "
             f"contact a/{m['a'] / scene.geometry.fine_size:.0f}, a/R = {m['a'] / m['R']:.4f}",
             f"{'':22s}{'Hertz':>12s}{'computed':>12s}{'error':>10s}"]
    for label, exact, value in (("half-width a (fit)", m["a"], m["a_fit"]),
                                ("half-width a (edge)", m["a"], m["a_edge"]),
                                ("p0 (fit)", m["p0"], m["p0_fit"]),
                                ("p0 (max nodal)", m["p0"], m["p0_max"])):
        lines.append(f"{label:22s}{exact:12.5e}{value:12.5e}{100 * (value / exact - 1):+9.3f} %")
    lines.append(f"contact force {m['force']:.6e} N (half of P = {m['P'] / 2:.6e} N)")
    return lines


def run(settings: dict, out: Path | None = None, comm=MPI.COMM_WORLD,
        log: Callable[[str], None] | None = None):
    """Solve the scene of the options; with ``out``, write its results there (what
    ``contactdamage run hertz`` does, the problem kept open for the measurements).

    Returns:
        The problem and how its run ended.
    """
    scene = api.scene(SCENE, *overrides(settings), *([] if out else NO_FILES))
    start = time.perf_counter()
    problem = DamageProblem(scene, build_mesh(scene.geometry, comm, gdim=2))
    writer = ResultsWriter(out, problem) if out else None
    result = run_steps(problem, writer.write_step if writer else lambda record: None,
                       log=log or (lambda line: None))
    if writer:
        writer.finish(result, time.perf_counter() - start)
    return problem, result


def refinement_errors(method: str, division: int, gamma: float | None = None,
                      comm=MPI.COMM_WORLD) -> dict:
    """The errors (:func:`errors`) and dofs at the element size a / ``division`` at the
    contact, a the scene's Hertz half-width.

    Raises:
        RuntimeError: The run did not converge.
    """
    a = closed_form(api.scene(SCENE))[0]
    problem, result = run({"method": method, "gamma": gamma, "fine_size": a / division},
                          comm=comm)
    if not result.converged:
        raise RuntimeError(f"hertz, {method}, h = a/{division}: {result.reason}")
    out = {"dofs": problem.num_dofs(), **errors(problem)}
    problem.destroy()
    return out


def refinement_table(settings: dict, comm=MPI.COMM_WORLD) -> list[str]:
    """The refinement study of docs/contact.md, as markdown lines (collective): the errors
    for h = a / each of ``settings["divisions"]``, penalty and Nitsche, then the penalty's
    gamma at h = a / ``settings["gamma_division"]``."""
    lines = ["| method | h/a | dofs | a/R | a (edge) | a (fit) | p0 (max) | p0 (fit) |",
             "|---|---|---|---|---|---|---|---|"]
    for method in METHODS:
        for division in settings["divisions"]:
            e = refinement_errors(method, division, comm=comm)
            lines.append(f"| {method} | 1/{division} | {e['dofs']} | {e['a/R']:.4f} | "
                         + " | ".join(f"{100 * e[k]:+.3f} %" for k in ERRORS) + " |")
    lines += ["", "| penalty gamma | a (edge) | a (fit) | p0 (max) | p0 (fit) |",
              "|---|---|---|---|---|"]
    for gamma in GAMMAS:
        e = refinement_errors("penalty", settings["gamma_division"], gamma, comm=comm)
        lines.append(f"| {gamma} | " + " | ".join(f"{100 * e[k]:+.3f} %" for k in ERRORS)
                     + " |")
    return lines
