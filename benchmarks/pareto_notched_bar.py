"""Benchmark: the notched bar's peak load and dissipated energy against solve time (Pareto).

The built-in ``notched_bar`` (plane stress, tension, l_c = 20 mm), loaded as the mesh
objectivity study loads it (24 µm in 48 steps, ``contactdamage.studies.objectivity``: past
the peak, to about a third of it), over mesh refinement in its band (h = 10, 5, 2.5,
1.25 mm: h/l_c = 1/2 to 1/16), for the gradient model (staggered loop with Anderson
acceleration, the plain staggered loop, the monolithic Newton, IMPL-EX) and the integral
model (staggered, Anderson and plain; IMPL-EX). Each point: the relative errors of the peak
force and of the damage dissipated at the end of the loading against a reference, the same
model on a finer mesh (gradient: h = 0.625 mm, monolithic Newton; integral: h = 1.25 mm, Anderson,
so that its points stop at 2.5 mm: its weights grow with the square of the points),
against the wall time of the load steps (the forms compiled by a first run, the mesh
built; the last step's ``wall_time_s``). The local model is left out: its softening
localises into one row of elements and its dissipation goes to zero with h
(``docs/results/objectivity.md``), so it has no reference to converge to.

Writes ``benchmarks/results/pareto_notched_bar.{csv,md,png}``; not a test.

    python benchmarks/pareto_notched_bar.py [--quick]
"""

import argparse
import json
import logging
import tempfile
from pathlib import Path

import numpy as np
import pareto_chart  # benchmarks/pareto_chart.py: the panels the Pareto charts share

from mpi4py import MPI

from contactdamage.post.tables import fastest_within, markdown, pareto, write_csv, write_markdown
from contactdamage.run import run_scene
from contactdamage.scene import load_scene
from contactdamage.studies import objectivity

METHODS = {
    "gradient, staggered + Anderson": ['model.regularisation="gradient"',
                                       'solver.scheme="staggered"'],
    "gradient, staggered plain": ['model.regularisation="gradient"', 'solver.scheme="staggered"',
                                  'solver.damage_acceleration="none"'],
    "gradient, monolithic Newton": ['model.regularisation="gradient"', 'solver.scheme="newton"'],
    "gradient, IMPL-EX": ['model.regularisation="gradient"', 'solver.scheme="implex"'],
    "integral, staggered + Anderson": ['model.regularisation="integral"'],
    "integral, staggered plain": ['model.regularisation="integral"',
                                  'solver.damage_acceleration="none"'],
    "integral, IMPL-EX": ['model.regularisation="integral"', 'solver.scheme="implex"'],
}
SIZES = (0.01, 0.005, 0.0025, 0.00125)
REFERENCES = {"gradient": ("gradient, monolithic Newton", 0.000625),
              "integral": ("integral, staggered + Anderson", 0.00125)}
TARGETS = (1e-2, 3e-3, 1e-3)

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="the two coarsest sizes only")
parser.add_argument("--table", type=Path, default=Path(__file__).parent / "results")
args = parser.parse_args()
comm = MPI.COMM_WORLD
logging.disable(logging.INFO)  # the JIT build of FFCx forms logs every compiler call
sizes = SIZES[:2] if args.quick else SIZES


def measure(overrides: list[str], h: float) -> dict:
    """One run of the bar at band element size ``h``: its peak force, final dissipation
    and the summed wall time of its steps."""
    scene = load_scene("notched_bar", overrides + [
        f"geometry.mesh_size={h}", *objectivity.LOADING, f"loading.steps={objectivity.STEPS}",
        "output.fields=false", "output.plots=false"])
    with tempfile.TemporaryDirectory() as folder:
        folder = comm.bcast(folder, root=0)
        summary = run_scene(scene, Path(folder), quiet=True)
        if comm.rank == 0:
            history = np.genfromtxt(Path(folder) / "history.csv", delimiter=",", names=True)
            row = {"dofs": summary["num_dofs"], "converged": summary["converged"],
                   "steps": summary["steps"], "step_cuts": summary["step_cuts"],
                   "staggered_its": summary["staggered_iterations"],
                   "newton_its": summary["snes_iterations"],
                   "solve_s": float(np.atleast_1d(history["wall_time_s"])[-1]),
                   "peak_N": summary["peak_force"],
                   "dissipated_mJ": 1e3 * float(np.atleast_1d(history["damage_dissipation"])[-1])}
        else:
            row = None
    return comm.bcast(row, root=0)


rows = []
for method, overrides in METHODS.items():
    measure(overrides, sizes[0])  # JIT-compile its forms
    # A model's reference mesh is not one of its points (its error would be 0 by definition).
    finest = REFERENCES[method.split(",")[0]][1]
    for h in (sizes if args.quick else [h for h in sizes if h > finest]):
        rows.append({"method": method, "h_mm": 1e3 * h, **measure(overrides, h)})
        if comm.rank == 0:
            print(json.dumps(rows[-1]), flush=True)
references = {}
for model, (method, h) in REFERENCES.items():
    if args.quick:  # the finest of the quick sizes stands in
        h = sizes[-1]
        ref = next(r for r in rows if r["method"] == method and r["h_mm"] == 1e3 * h)
    else:
        ref = {"method": method + " (reference)", "h_mm": 1e3 * h,
               **measure(METHODS[method], h)}
    references[model] = ref
for r in rows:
    ref = references[r["method"].split(",")[0]]
    r["err_peak"] = r["peak_N"] / ref["peak_N"] - 1
    r["err_energy"] = r["dissipated_mJ"] / ref["dissipated_mJ"] - 1


def error(row: dict) -> float:
    return max(abs(row["err_peak"]), abs(row["err_energy"]))


if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = args.table
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(rows + [r for r in references.values() if "reference" in r["method"]],
              folder / "pareto_notched_bar.csv")
    converged = [r for r in rows if r["converged"]]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
    for ax, (key, label) in zip(axes, (("err_peak", "|error of the peak force|"),
                                       ("err_energy", "|error of the dissipated energy|")),
                                strict=True):
        for model in REFERENCES:  # the front in this panel's own error
            pareto_chart.front(ax, pareto([r for r in converged if r["method"].startswith(model)],
                                          lambda r, key=key: abs(r[key])), key, None)
        for method in METHODS:
            pareto_chart.series(ax, converged, key, method, ls="--" if "plain" in method else "-")
        pareto_chart.finish(ax, label, comm.size)
    axes[0].legend(fontsize=8)
    fig.suptitle("Notched bar in tension (plane stress, l_c = 20 mm): accuracy against time "
                 f"over refinement (h = {1e3 * sizes[0]:g} → {1e3 * sizes[-1]:g} mm in the band)\n"
                 "grey: each model's Pareto front in that error; the gradient model's energy "
                 "error changes sign between 10 and 5 mm")
    fig.savefig(folder / "pareto_notched_bar.png", dpi=110)

    columns = {"method": ("method", ""), "h_mm": ("h (mm)", "g"), "dofs": ("dofs", "d"),
               "converged": ("converged", ""), "steps": ("steps", "d"),
               "step_cuts": ("cuts", "d"), "staggered_its": ("staggered its", "d"),
               "newton_its": ("Newton its", "d"), "solve_s": ("solve (s)", ".2f"),
               "peak_N": ("peak (N)", ".1f"), "err_peak": ("peak error", "+.2%"),
               "dissipated_mJ": ("dissipated (mJ)", ".3f"),
               "err_energy": ("energy error", "+.2%")}
    refs = "; ".join(f"{m}: {r['method']} at h = {r['h_mm']:g} mm, peak {r['peak_N']:.1f} N, "
                     f"{r['dissipated_mJ']:.3f} mJ" for m, r in references.items())
    lines = ["# Notched bar: accuracy against solve time (Pareto)", "",
             f"`benchmarks/pareto_notched_bar.py`, {comm.size} rank(s), one run each. Errors "
             f"against each model's reference ({refs}); time: the load steps alone (forms "
             "compiled, mesh built). Chart: `pareto_notched_bar.png`.", "",
             *markdown(rows, columns), "", "## Which method to pick", "",
             "The fastest converged run whose peak and energy errors are both within the "
             "target, per model (the gradient model's energy error changes sign between 10 "
             "and 5 mm, so its small value at 5 mm is a crossing, not the trend):", ""]
    for model in REFERENCES:
        mine = [r for r in converged if r["method"].startswith(model)]
        lines += [f"- {model}, " + line[2:] for line in fastest_within(
            mine, error, TARGETS, lambda r: f"{r['method']} at h = {r['h_mm']:g} mm "
                                            f"({r['dofs']} dofs, {r['solve_s']:.2f} s)")]
        lines.append(f"- {model}, Pareto front: " + "; ".join(
            f"{r['method'].split(', ')[1]} at {r['h_mm']:g} mm" for r in pareto(mine, error)))
    write_markdown(lines, folder / "pareto_notched_bar.md")
