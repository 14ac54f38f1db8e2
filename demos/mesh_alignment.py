"""Thesis scene 3: mesh alignment, the eccentric blocks on left and right diagonal meshes.

Runs the built-in scene ``eccentric_blocks`` (the upper block eccentric on the lower one,
a uniform pressure on top, Coulomb friction mu = 0.5 between the blocks and on the rigid
base) on two structured triangle meshes of the same vertices whose diagonals all lean
left (``\\``) or right (``/``), for the local and the gradient model. Writes the thesis's
tables VI.3 and VI.4 (converged, staggered iterations, D_max, stress maxima) with, for
each mesh, the direction of its main damage band, and for each model the difference of
its left and right damage fields on a common grid: the mesh's share of the result, which
a nonlocal model should shrink. Tables and the four damage maps go to
``<--table>/mesh_alignment.{csv,md,png}``.

    python demos/mesh_alignment.py            # 4 runs, about 20 s
    python demos/mesh_alignment.py --quick    # mesh size 0.05 m, 5 steps: what the tests pin
    mpirun -n 2 python demos/mesh_alignment.py
"""

import argparse
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.post import alignment as al
from contactdamage.post.tables import (
    SUMMARY_COLUMNS,
    markdown,
    summary_row,
    write_csv,
    write_markdown,
)
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

# Tables VI.3 (local) and VI.4 (nonlocal), Cast3M: (iterations, D_max, sigma_11, sigma_22,
# von Mises), stresses in MPa.
THESIS = {("local", "left"): (15, 0.96, 36, 26, 24.7), ("local", "right"): (28, 0.82, 37, 21, 22.4),
          ("gradient", "left"): (32, 0.97, 25, 17, 16.5),
          ("gradient", "right"): (30, 0.82, 31, 22, 23)}
DIAGONALS = ("left", "right")

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--models", nargs="+", default=["local", "gradient"],
                    choices=("local", "gradient", "integral"))
# The scene's 17.5 MPa (chosen for the friction sweep's D_max ~0.4) leaves the local model
# at D_max 0.40 (left) / 0.76 (right); 20 MPa brings it to the thesis's 0.8-0.97 and stays
# below the peak of the pressure-controlled response: at 21 MPa the right mesh stalls in
# softening at 97 % of the load (20.3 MPa), the left one at 22.5 MPa at 95 %.
parser.add_argument("--value", type=float, default=20e6, help="pressure on top (Pa)")
parser.add_argument("--mesh-size", type=float, help="element size (m; the scene's 0.025)")
parser.add_argument("--quick", action="store_true", help="mesh size 0.05 m, 5 steps")
parser.add_argument("--band", type=float, default=0.25,
                    help="main band: the cells above this fraction of the mesh's D_max")
parser.add_argument("--grid", type=int, default=201, help="grid nodes along the width")
parser.add_argument("--out", type=Path, default=Path("results/mesh_alignment"))
parser.add_argument("--table", type=Path, default=Path("results"),
                    help="folder of mesh_alignment.{csv,md,png} (make demos: docs/results)")
args = parser.parse_args()
comm = MPI.COMM_WORLD

overrides = [f"loading.value={args.value}", "output.plots=false"]
if args.quick:
    overrides += ["geometry.mesh_size=0.05", "loading.steps=5"]
if args.mesh_size:
    overrides.append(f"geometry.mesh_size={args.mesh_size}")

rows, fields, bands = [], {}, {}
for model in args.models:
    for diagonal in DIAGONALS:
        scene = load_scene("eccentric_blocks", overrides + [
            f'model.regularisation="{model}"', f'geometry.diagonal="{diagonal}"'])
        out = args.out / f"{model}_{diagonal}"
        summary = run_scene(scene, out, comm, quiet=True)
        if comm.rank != 0:
            continue
        # Cell means of D: the same data on every partition (fields.xdmf holds the whole mesh).
        field = fields[model, diagonal] = al.read_cell_field(out, "D")
        # The main band is the connected zone that holds the most damage: the second moment
        # of every damaged cell would mix the zones under both corners of the upper block.
        main = al.main_band(field.centroids, field.values, args.band * field.values.max(),
                            field.areas)
        band = bands[model, diagonal] = al.band_orientation(
            field.centroids[main], field.values[main], areas=field.areas[main])
        thesis = THESIS.get((model, diagonal))
        rows.append({
            "model": model, "orientation": diagonal, **summary_row(summary),
            "D_max_cells": float(field.values.max()),
            "band_D_max": float(field.values[main].max()),
            "band_angle_deg": band.angle, "band_elongation": band.ratio,
            "band_cells": band.count, "band_x": band.centroid[0], "band_y": band.centroid[1],
            "num_cells": summary["num_cells"], "wall_time_s": summary["wall_time_s"],
            "thesis_iterations": thesis[0] if thesis else None,
            "thesis_D_max": thesis[1] if thesis else None,
            "thesis_sigma11": thesis[2] if thesis else None,
            "thesis_sigma22": thesis[3] if thesis else None,
            "thesis_von_mises": thesis[4] if thesis else None,
        })
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()},
              flush=True)

if comm.rank == 0:
    # Left against right on one grid: the meshes share their vertices but not their cells,
    # so the cell centroids differ and the fields are interpolated (linear, Delaunay of
    # each mesh's centroids); "nearest" is a check that the interpolant does not decide.
    args.table.mkdir(parents=True, exist_ok=True)
    differences = []
    for model in args.models:
        left, right = fields[model, "left"], fields[model, "right"]
        diff = {m: al.field_difference(left.centroids, left.values, right.centroids,
                                       right.values, n=args.grid, method=m)
                for m in ("linear", "nearest")}
        differences.append({
            "model": model, "max_diff": diff["linear"].max, "l2_diff": diff["linear"].l2,
            "rms_diff": diff["linear"].rms, "rms_diff_nearest": diff["nearest"].rms,
            "relative_l2": diff["linear"].l2 / diff["linear"].mean_l2,
            "relative_l2_nearest": diff["nearest"].l2 / diff["nearest"].mean_l2,
            "angle_left_deg": bands[model, "left"].angle,
            "angle_right_deg": bands[model, "right"].angle,
            "elongation_left": bands[model, "left"].ratio,
            "elongation_right": bands[model, "right"].ratio})
    # How much the nonlocal model shrinks the mesh's share, against the local one: in D
    # (L2), and relative to each model's own damage (the gradient model damages less, so
    # a smaller difference in D may only be a smaller D).
    local = next((d for d in differences if d["model"] == "local"), None)
    for d in differences:
        d["l2_ratio_to_local"] = d["l2_diff"] / local["l2_diff"] if local else None
        d["relative_ratio_to_local"] = (d["relative_l2"] / local["relative_l2"]
                                        if local else None)

    # One CSV: each row also carries its model's left/right measures.
    for row in rows:
        measures = next(d for d in differences if d["model"] == row["model"])
        row.update({f"lr_{k}": v for k, v in measures.items() if k != "model"})
    write_csv(rows, args.table / "mesh_alignment.csv")
    table = markdown(rows, {
        "model": ("model", ""), "orientation": ("orientation", ""), **SUMMARY_COLUMNS,
        "band_D_max": ("main band's D_max", ".3f"),
        "band_angle_deg": ("main band angle (°)", ".0f"),
        "band_elongation": ("band elongation", ".1f"), "band_cells": ("band cells", "d"),
        "thesis_iterations": ("thesis: iterations", "d"), "thesis_D_max": ("thesis D_max", "g"),
        "thesis_sigma11": ("thesis σ11", "g"), "thesis_sigma22": ("thesis σ22", "g"),
        "thesis_von_mises": ("thesis von Mises", "g")})
    difference_table = markdown(differences, {
        "model": ("model", ""), "max_diff": ("max abs(D_left − D_right)", ".3f"),
        "l2_diff": ("L2 (m)", ".4f"), "rms_diff": ("RMS = L2 / √area", ".4f"),
        "relative_l2": ("relative L2", ".3f"),
        "relative_l2_nearest": ("relative L2, nearest", ".3f"),
        "l2_ratio_to_local": ("L2 / local's", ".2f"),
        "relative_ratio_to_local": ("relative L2 / local's", ".2f"),
        "angle_left_deg": ("band angle, left (°)", ".0f"),
        "angle_right_deg": ("band angle, right (°)", ".0f"),
        "elongation_left": ("elongation, left", ".1f"),
        "elongation_right": ("elongation, right", ".1f")})
    size = scene.geometry.mesh_size  # the last scene's: all four have the same
    text = [
        "# Mesh alignment: the eccentric blocks on left and right diagonal meshes",
        "",
        f"Written by `demos/mesh_alignment.py` (scene `eccentric_blocks`, μ = 0.5 on both "
        f"contacts, pressure {args.value / 1e6:g} MPa, structured triangles of size {size:g} m, "
        f"{rows[0]['num_cells']} cells; the gradient model with the scene's l_c). The thesis's "
        "tables VI.3 and VI.4 in the last columns (its iterations are those of its global "
        "algorithm at convergence; ours are staggered iterations summed over the load steps). "
        f"Main band: of the connected zones of cells with D above {args.band:g} × the mesh's "
        "D_max, the one that holds the most damage ∫D dA (`alignment.main_band`); its "
        "direction the major axis of their D·area-weighted second moment "
        "(`alignment.band_orientation`; 0° horizontal, 90° vertical, elongation = major / "
        "minor moment).",
        "",
        *table,
        "",
        "Left against right (`alignment.field_difference`: cell means of D sampled on a "
        f"common {args.grid}-node grid, linear interpolation of each mesh's centroids, or the "
        "nearest centroid as a check; the RMS is the L2 norm over the square root of the "
        "area, in units of D; relative L2 = ‖D_left − D_right‖ / ‖(D_left + D_right) / 2‖). "
        "The ratios compare each model's left/right difference with the local model's: "
        "below 1, the model is less steered by the mesh.",
        "",
        *difference_table,
    ]
    write_markdown(text, args.table / "mesh_alignment.md")

    from contactdamage.plots import damage_axes, plt

    fig, axes = plt.subplots(1, 2 * len(args.models), figsize=(4.2 * 2 * len(args.models), 4),
                             constrained_layout=True, squeeze=False)
    for i, (model, diagonal) in enumerate((m, d) for m in args.models for d in DIAGONALS):
        field, band, ax = fields[model, diagonal], bands[model, diagonal], axes[0, i]
        # One colour scale per model, so that its left and right maps compare by eye.
        vmax = max(fields[model, d].values.max() for d in DIAGONALS)
        cells = damage_axes(ax, field.polygons, field.values, f"{model}, {diagonal}", vmax)
        # The main band's axis, as long as its extent along it (two standard deviations).
        angle = np.radians(band.angle)
        half = 2.0 * np.sqrt(band.moments[0]) * np.array([np.cos(angle), np.sin(angle)])
        ax.plot(*np.transpose([band.centroid - half, band.centroid + half]), "c-", lw=1.5)
        fig.colorbar(cells, ax=ax, shrink=0.8)
    fig.savefig(args.table / "mesh_alignment.png", dpi=110)
    print(f"tables and figure in {args.table.resolve()}; runs in {args.out.resolve()}")
