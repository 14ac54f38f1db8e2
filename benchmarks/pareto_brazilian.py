"""Benchmark: the Brazilian test's centre stress against solve time, per way of refining the
mesh.

The built-in ``brazilian`` scene, elastic and in one load step (as the elastic check of
``contactdamage.studies.brazilian``: the quarter cylinder on its hardboard strip, two-body
contact, mortar). The element sizes of the scene file (4 mm in the bulk, 0.25 mm at the
contact) are scaled by 2, 1, 1/2 and 1/4: both together, the bulk's alone or the contact's
alone (penalty, the scene's), and both together with Nitsche (theta = 1, gamma0 = 100).
Each point: the tensile stress sigma_xx at the centre, as the weighted mean over the central
half of the loaded diameter read from the discrete equilibrium (:func:`centre_ratio`), over
``2P/(pi D L)``, the splitting-test formula; its error against the same measure on a run
twice as fine as the finest (both sizes / 8), against the wall time of the load step (forms
compiled, mesh built). The load goes in through a strip 10 mm wide, so the ratio is not 1:
Hondros's disc under a uniform pressure over the half-angle alpha gives
``(sin 2 alpha - alpha) / alpha``, 0.9948 for the strip's width.

Writes ``benchmarks/results/pareto_brazilian.{csv,md,png}``; not a test.

    python benchmarks/pareto_brazilian.py [--quick]
"""

import argparse
import logging
from pathlib import Path

import numpy as np
import pareto_chart  # benchmarks/pareto_chart.py: the panels the Pareto charts share
from timed_steps import timed_steps  # benchmarks/timed_steps.py: the load steps on the clock

from mpi4py import MPI

from petsc4py import PETSc

import dolfinx.fem.petsc as fem_petsc
from dolfinx import fem

from contactdamage import compat
from contactdamage.post.tables import fastest_within, markdown, pareto, write_csv
from contactdamage.studies import brazilian

PENALTY = ['contact.0.method="penalty"', "contact.0.gamma=100"]  # the scene's
NITSCHE = ['contact.0.method="nitsche"', "contact.0.theta=1", "contact.0.gamma=100"]
# name -> (the bulk's size scaled, the contact's scaled, the contact method)
METHODS = {
    "both sizes, penalty": (True, True, PENALTY),
    "bulk only, penalty": (True, False, PENALTY),
    "contact only, penalty": (False, True, PENALTY),
    "both sizes, Nitsche": (True, True, NITSCHE),
}
FACTORS = (2.0, 1.0, 0.5, 0.25)  # of the scene file's element sizes (4 mm; 0.25 mm)
REFERENCE = ("both sizes, penalty", 0.125)
GAMMAS = (1.0, 10.0, 1000.0)  # the penalty's, at the scene's sizes, against its 100
TARGETS = (1e-3, 1e-4, 3e-5)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true",
                    help="the two coarsest sizes only, against a reference at 1/2")
parser.add_argument("--table", type=Path, default=Path(__file__).parent / "results")
args = parser.parse_args()
comm = MPI.COMM_WORLD
logging.disable(logging.INFO)  # the JIT build of FFCx forms logs every compiler call
factors = FACTORS[:2] if args.quick else FACTORS
reference = (REFERENCE[0], 0.5) if args.quick else REFERENCE
base = brazilian.elastic_scene().geometry


def centre_ratio(problem, scene, load: float) -> float:
    """The mean of sigma_xx over the central half of the loaded diameter, weighted by
    ``psi(y) = sin^2(pi (y - R/2) / R)`` (y from the load point; 1 at the centre, 0 with
    its slope at y = R/2), over ``2P/(pi D L)`` (collective).

    It is read as a reaction, not from the cells along the line: with ``w = (psi(y), 0)``
    in the whole cylinder, zero near the contact, the equilibrium of the discrete solution
    gives ``int sigma : eps(w) = - L int_{x=0} sigma_xx psi dy`` (the other boundaries do no
    work on w: traction-free, or sigma_xy = 0 on the cut y = R), which converges with the
    energy, not with the cell-wise stress.
    """
    R = scene.geometry.radius
    w = fem.Function(problem.V)
    w.interpolate(lambda x: np.vstack([np.where(x[1] > R / 2, np.sin(np.pi * (x[1] - R / 2)
                                                                     / R) ** 2, 0.0),
                                       np.zeros(x.shape[1])]))
    internal = fem_petsc.assemble_vector(problem.internal_form)  # int sigma : eps(v), all v
    internal.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    work = internal.dot(compat.petsc_vec(w))
    internal.destroy()
    mean = -work / (problem.thickness * R / 4)  # int psi dy over (R/2, R) = R / 4
    return float(mean / brazilian.splitting_stress(load, scene))


def measure(method: str, factor: float) -> dict:
    """One elastic run: its dofs, Newton iterations, solve time and centre-stress ratio."""
    bulk, contact, overrides = METHODS[method]
    sizes = {"mesh_size": (factor if bulk else 1.0) * base.mesh_size,
             "fine_size": (factor if contact else 1.0) * base.fine_size}
    scene = brazilian.elastic_scene(*overrides, *(f"geometry.{k}={v}" for k, v in sizes.items()))
    run = timed_steps(scene, comm)
    problem, result = run.problem, run.result
    load = 2 * abs(result.history[-1].force) if result.history else np.nan
    row = {"method": method, "factor": factor, **sizes, "dofs": problem.num_dofs(),
           "converged": result.converged,
           "newton": sum(r.snes_iterations for r in result.history), "solve_s": run.wall,
           "load_kN": load / 1e3,
           "ratio": centre_ratio(problem, scene, load) if result.converged else np.nan}
    problem.destroy()
    if comm.rank == 0:
        print(f"{method:22s} x{factor:<6g} {row['dofs']:7d} dofs, {row['newton']:3d} Newton, "
              f"{row['solve_s']:7.2f} s, ratio {row['ratio']:.6f}", flush=True)
    return row


rows = []
charted = list(METHODS)
for name in charted:
    measure(name, factors[0])  # JIT-compile its forms
    rows += [measure(name, f) for f in factors]
exact = measure(*reference)
METHODS.update({f"penalty γ={g:g}": (True, True, ['contact.0.method="penalty"',
                                                  f"contact.0.gamma={g}"]) for g in GAMMAS})
gammas = [measure(f"penalty γ={g:g}", 1.0) for g in GAMMAS]
scene_row = next(r for r in rows if r["method"] == "both sizes, penalty" and r["factor"] == 1)
for r in rows:
    r["error"] = abs(r["ratio"] - exact["ratio"]) / exact["ratio"]


def error(row: dict) -> float:
    return row["error"] if row["converged"] else np.inf


if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = args.table
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(rows + [{**exact, "error": 0.0}], folder / "pareto_brazilian.csv")
    front = pareto([r for r in rows if r["converged"]], error)
    fig, ax = plt.subplots(figsize=(6.5, 4.6), constrained_layout=True)
    for name in charted:
        pareto_chart.series(ax, rows, "error", name)
    pareto_chart.front(ax, front, "error")
    pareto_chart.finish(ax, "|error| of the centre stress (against the reference)", comm.size)
    ax.set_title("Brazilian test, elastic: centre stress against time\n"
                 f"element sizes × {factors[0]:g} → {factors[-1]:g} of the scene's "
                 f"(reference: both × {reference[1]:g})")
    ax.legend(fontsize=8)
    fig.savefig(folder / "pareto_brazilian.png", dpi=110)

    columns = {"method": ("refined", ""), "factor": ("sizes ×", "g"),
               "mesh_size": ("bulk element (m)", ".3g"),
               "fine_size": ("at the contact (m)", ".3g"), "dofs": ("dofs", "d"),
               "newton": ("Newton", "d"), "solve_s": ("solve (s)", ".2f"),
               "load_kN": ("P (kN)", ".2f"), "ratio": ("σ_xx / (2P/(πDL))", ".6f"),
               "error": ("error", ".2e"), "converged": ("converged", "")}
    alpha = np.arcsin(base.strip_width / 2 / base.radius)
    hondros = (np.sin(2 * alpha) - alpha) / alpha
    lines = ["# Brazilian test (elastic): centre stress against solve time (Pareto)", "",
             f"`benchmarks/pareto_brazilian.py`, {comm.size} rank(s). The ratio: σ_xx at the "
             "centre, the mean over the central half of the loaded diameter weighted by "
             "sin²(π (y − R/2)/R) and read from the discrete equilibrium (a reaction, not the "
             "cells along the line), over 2P/(πDL), the splitting-test formula of a line load. "
             "The error: against the same ratio of the reference run, "
             f"{reference[0]} with the element sizes × {reference[1]:g} "
             f"({exact['dofs']} dofs): **{exact['ratio']:.6f}**. It is below 1 because the "
             "load spreads over the strip: Hondros's disc under a uniform pressure over the "
             f"strip's half-angle α = {alpha:.4f} gives (sin 2α − α)/α = {hondros:.6f}. "
             "Time: the load step alone (forms compiled, mesh built). Sizes ×: of the scene "
             f"file's, {base.mesh_size:g} m in the bulk and {base.fine_size:g} m at the "
             "contact. Chart: `pareto_brazilian.png`.", ""]
    lines += markdown(rows, columns)
    lines += ["", "The contact method hardly matters here (the hardboard strip, E = 4 GPa, is "
              "far softer than any penalty): at the scene's sizes the ratio with penalty γ = "
              + ", ".join(f"{g['method'].split('=')[1]}: {g['ratio'] - scene_row['ratio']:+.1e}"
                          for g in gammas)
              + " from γ = 100's.", "", "## Which to pick", "",
              "The fastest run whose centre-stress error is within the target:", ""]
    converged = [r for r in rows if r["converged"]]
    lines += fastest_within(converged, error, TARGETS,
                            lambda r: f"{r['method']} × {r['factor']:g} (bulk "
                                      f"{r['mesh_size']:.3g} m, contact {r['fine_size']:.3g} "
                                      f"m; {r['dofs']} dofs, {r['solve_s']:.2f} s)")
    lines += ["", "Pareto front (no other run is both faster and more accurate): "
              + "; ".join(f"{r['method']} × {r['factor']:g}" for r in pareto(converged, error))
              + "."]
    (folder / "pareto_brazilian.md").write_text("\n".join(lines) + "\n")
    print(f"written {folder / 'pareto_brazilian.md'}")
