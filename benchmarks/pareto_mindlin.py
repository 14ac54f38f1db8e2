"""Benchmark: Cattaneo-Mindlin's stick zone against solve time, per contact method, over
mesh refinement.

The built-in ``mindlin`` scene (a concrete half disk pressed, then sheared, on a block of
the same concrete: two bodies, mortar, mu = 0.5), as ``demos/mindlin.py`` runs it, at four
element sizes at the contact (a/h = 4.75 to 38), for penalty (gamma 10, 100, 1000) and
Nitsche (theta = 1, gamma0 = 100). Each point: the error of the stick half-width c fitted
to the sticking nodes' slack against ``sqrt(1 - Q / (mu P))`` (the worst of the four
tangential steps, Q/(mu P) = 0.2 to 0.77), the RMS error of the final tangential traction
against Cattaneo-Mindlin's over the contact (relative to mu p0), against the wall time of
the load steps (forms compiled, mesh built). The markdown says which method reaches a given
accuracy first.

Writes ``benchmarks/results/pareto_mindlin.{csv,md,png}``; not a test.

    python benchmarks/pareto_mindlin.py [--quick]
"""

import argparse
import logging
import math
from pathlib import Path

import numpy as np
import pareto_chart  # benchmarks/pareto_chart.py: the panels the Pareto charts share
from timed_steps import timed_steps  # benchmarks/timed_steps.py: the load steps on the clock

from mpi4py import MPI

from contactdamage.post.tables import markdown, pareto, which_to_pick, write_csv
from contactdamage.studies import mindlin

METHODS = {
    "penalty γ=10": ("penalty", ["contact.0.gamma=10"]),
    "penalty γ=100": ("penalty", ["contact.0.gamma=100"]),
    "penalty γ=1000": ("penalty", ["contact.0.gamma=1000"]),
    "Nitsche θ=1": ("nitsche", ["contact.0.theta=1", "contact.0.gamma=100"]),
}
SIZES = (1e-3, 5e-4, 2.5e-4, 1.25e-4)  # element size at the contact (m); a = 4.75 mm
TARGETS = (1e-2, 3e-3, 1e-3)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="the two coarsest sizes only")
parser.add_argument("--table", type=Path, default=Path(__file__).parent / "results")
args = parser.parse_args()
comm = MPI.COMM_WORLD
logging.disable(logging.INFO)  # the JIT build of FFCx forms logs every compiler call
sizes = SIZES[:2] if args.quick else SIZES


def measure(method: str, overrides: list[str], h: float) -> dict:
    """One run: its dofs, Newton iterations, solve time and stick-zone errors."""
    settings = {**mindlin.DEFAULT, "method": method, "fine_size": h}
    scene = mindlin.scene(settings, *overrides, "output.plots=false")
    rows = []
    run = timed_steps(scene, comm, lambda problem, record: rows.append(
        mindlin.step_row(problem, settings["mu"], record.load_factor)))
    problem, result = run.problem, run.result
    sheared = [r for r in rows if r["Q_over_muP"] > 1e-3]
    profile = mindlin.final_profile(problem, settings["mu"])
    inside = np.abs(profile["x"]) < profile["a"]
    traction = np.abs(profile["t"][inside]) - profile["exact"][inside]
    row = {"dofs": problem.num_dofs(), "converged": result.converged,
           "newton": sum(r.snes_iterations for r in result.history), "solve_s": run.wall,
           "err_c": max((abs(r["error_pct"]) / 100 for r in sheared), default=math.nan),
           "traction_rms": float(np.sqrt(np.mean(traction**2)) / (settings["mu"]
                                                                 * profile["p0"]))}
    problem.destroy()
    return row


def error(row: dict) -> float:
    return row["err_c"] if row["converged"] else math.inf


rows = []
for name, (method, overrides) in METHODS.items():
    measure(method, overrides, sizes[0])  # JIT-compile its forms
    for h in sizes:
        row = {"method": name, "fine_size": h, **measure(method, overrides, h)}
        rows.append(row)
        if comm.rank == 0:
            print(f"{name:16s} h {h:.3g}: {row['dofs']:7d} dofs, {row['newton']:3d} Newton, "
                  f"{row['solve_s']:7.2f} s, c {100 * row['err_c']:.3f} %, "
                  f"traction {row['traction_rms']:.4f}", flush=True)

if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = args.table
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(rows, folder / "pareto_mindlin.csv")
    front = pareto([r for r in rows if r["converged"]], error)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.6), constrained_layout=True)
    measures = (("err_c", "|error of c / a| (worst tangential step)"),
                ("traction_rms", "RMS of |t| − t_CM over |x| < a, / (μ p0)"))
    for ax, (key, label) in zip(axes, measures, strict=True):
        for name in METHODS:
            pareto_chart.series(ax, rows, key, name)
        if key == "err_c":
            pareto_chart.front(ax, front, key)
        pareto_chart.finish(ax, label, comm.size)
    axes[0].legend(fontsize=8)
    fig.suptitle("Cattaneo–Mindlin (cylinder on a block of the same concrete, μ = 0.5):\n"
                 f"accuracy against time, element size at the contact {sizes[0]:.3g} → "
                 f"{sizes[-1]:.3g} m (a = 4.75 mm)")
    fig.savefig(folder / "pareto_mindlin.png", dpi=110)

    columns = {"method": ("method", ""), "fine_size": ("element size (m)", ".3g"),
               "dofs": ("dofs", "d"), "newton": ("Newton", "d"), "solve_s": ("solve (s)", ".2f"),
               "err_c": ("c error", ".2e"), "traction_rms": ("traction RMS / μp0", ".4f"),
               "converged": ("converged", "")}
    lines = ["# Cattaneo–Mindlin: accuracy against solve time (Pareto)", "",
             f"`benchmarks/pareto_mindlin.py`, {comm.size} rank(s). c error: the stick "
             "half-width fitted to the sticking nodes' slack against sqrt(1 − Q/(μP)), the "
             "worst of the four tangential steps; traction: the final step's |t| against "
             "Cattaneo–Mindlin's. Time: the load steps alone (forms compiled, mesh built). "
             "Chart: `pareto_mindlin.png`.", ""]
    lines += markdown(rows, columns)
    lines += ["", *which_to_pick(rows, error, TARGETS, "c error is")]
    (folder / "pareto_mindlin.md").write_text("\n".join(lines) + "\n")
    print(f"written {folder / 'pareto_mindlin.md'}")
