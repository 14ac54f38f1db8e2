"""Mesh objectivity: the notched bar in tension, local against nonlocal Mazars damage.

Three meshes h = l_c/2, l_c/4, l_c/8 in the band where damage localises, for each of the
local, gradient-enhanced and integral models. The local model's peak load and damage band
follow the mesh; the nonlocal models converge to a band of finite width. Writes
``<--table>/objectivity.csv`` and ``.md``, force-displacement curves and damage profiles.

    python demos/objectivity.py                 # all three meshes (a few minutes)
    python demos/objectivity.py --levels 2      # the two coarsest only (quick)
"""

import argparse
import csv
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.run import run_scene
from contactdamage.scene import load_scene

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--levels", type=int, default=3, help="meshes h = l_c/2 ... l_c/2^levels")
parser.add_argument("--models", default="local,gradient,integral")
parser.add_argument("--quick", action="store_true", help="the coarsest mesh only (h = l_c/2)")
parser.add_argument("--out", type=Path, default=Path("results/objectivity"))
parser.add_argument("--table", type=Path, default=Path("results"),
                    help="folder of the tables (make demos: docs/results)")
args = parser.parse_args()
if args.quick:
    args.levels = 1
comm = MPI.COMM_WORLD

base = load_scene("notched_bar")
g = base.geometry
length = base.model.length
# The damage profile runs across the band, l_c above the notch tip; its width is measured
# at half its maximum (FWHM), which needs no threshold on D itself.
y_line = g.notch_depth + length
line = [0.5 * g.width - g.band_width, y_line, 0.5 * g.width + g.band_width, y_line]

rows, curves, profiles = [], {}, {}
for model in args.models.split(","):
    for level in range(1, args.levels + 1):
        h = length / 2**level
        scene = load_scene("notched_bar", [
            f'model.regularisation="{model}"', f"geometry.mesh_size={h}",
            "loading.value=2.4e-5", "loading.steps=48", "solver.damage_tolerance=1e-5",
            f"output.profile={line}", "output.fields=false", "output.plots=false"]
            # Newton with the damage tangent follows the local model past the sudden
            # softening at the notch corner, where the staggered loop stalls.
            + (['solver.scheme="newton"'] if model == "local" else []))
        out = args.out / f"{model}-h{level}"
        summary = run_scene(scene, out, comm, quiet=True)
        history = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
        profile = np.genfromtxt(out / "profile.csv", delimiter=",", names=True)
        u = np.concatenate([[0.0], history["displacement"]])
        f = np.concatenate([[0.0], history["force"]])
        # Dissipated = external work - elastic energy left (damage unloads to the origin).
        dissipated = np.trapz(f, u) - 0.5 * f[-1] * u[-1]
        band = profile["s"][profile["D"] >= 0.5 * profile["D"].max()]
        rows.append({"model": model, "h": h, "h/l_c": 1 / 2**level, "dofs": summary["num_dofs"],
                     "converged": summary["converged"], "u_reached": u[-1],
                     "peak_force_N": summary["peak_force"], "dissipated_J": dissipated,
                     "band_width_m": band.max() - band.min() if profile["D"].max() > 0 else 0.0,
                     "D_line_max": profile["D"].max(),
                     "D_max": summary["D_max"], "staggered_its": summary["staggered_iterations"],
                     "wall_time_s": summary["wall_time_s"]})
        curves[model, level] = (u, f)
        profiles[model, level] = (profile["s"] - profile["s"][-1] / 2, profile["D"])
        if comm.rank == 0:
            print({k: (round(v, 6) if isinstance(v, float) else v) for k, v in rows[-1].items()},
                  flush=True)

if comm.rank == 0:
    args.table.mkdir(parents=True, exist_ok=True)
    with open(args.table / "objectivity.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    lines = ["| model | h/l_c | dofs | converged | u reached (µm) | peak force (N) | change "
             "| dissipated (mJ) | change | band FWHM (mm) | D max on line | its | time (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows):
        prev = rows[i - 1] if i and rows[i - 1]["model"] == r["model"] else None
        dp = f"{100 * (r['peak_force_N'] / prev['peak_force_N'] - 1):+.1f} %" if prev else ""
        de = f"{100 * (r['dissipated_J'] / prev['dissipated_J'] - 1):+.1f} %" if prev else ""
        lines.append(f"| {r['model']} | {r['h/l_c']:g} | {r['dofs']} | {r['converged']} "
                     f"| {1e6 * r['u_reached']:.1f} | {r['peak_force_N']:.0f} | {dp} "
                     f"| {1e3 * r['dissipated_J']:.3f} | {de} | {1e3 * r['band_width_m']:.1f} "
                     f"| {r['D_line_max']:.3f} | {r['staggered_its']} | {r['wall_time_s']:.1f} |")
    # Gradient against integral on the same mesh: the damage profiles across the band.
    if {"gradient", "integral"} <= set(args.models.split(",")):
        lines += ["", "Gradient against integral, damage across the band l_c above the notch "
                  "(same mesh, same final displacement):", "",
                  "| h/l_c | max abs(D_grad - D_int) | L2 difference / L2 norm | "
                  "time integral / gradient |", "|---|---|---|---|"]
        for level in range(1, args.levels + 1):
            (_, dg), (_, di) = profiles["gradient", level], profiles["integral", level]
            tg, ti = (next(r["wall_time_s"] for r in rows if r["model"] == m
                           and r["h/l_c"] == 1 / 2**level) for m in ("gradient", "integral"))
            lines.append(f"| {1 / 2**level:g} | {np.max(np.abs(dg - di)):.3f} | "
                         f"{np.linalg.norm(dg - di) / np.linalg.norm(dg):.3f} | {ti / tg:.2f} |")
    (args.table / "objectivity.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    models = args.models.split(",")
    fig, axes = plt.subplots(2, len(models), figsize=(4.2 * len(models), 6.5),
                             constrained_layout=True, squeeze=False)
    for j, model in enumerate(models):
        for level in range(1, args.levels + 1):
            u, f = curves[model, level]
            axes[0, j].plot(1e6 * u, f, "-", label=f"h = l_c/{2**level}")
            s, d = profiles[model, level]
            axes[1, j].plot(1e3 * s, d, "-", label=f"h = l_c/{2**level}")
        axes[0, j].set(title=model, xlabel="displacement (µm)", ylabel="force (N)")
        axes[1, j].set(xlabel="x - L/2 (mm)", ylabel="D, l_c above the notch tip")
        axes[0, j].legend()
    fig.savefig(args.table / "objectivity.png", dpi=110)
