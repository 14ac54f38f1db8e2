"""Thesis scene 5: the Brazilian splitting test (NF P 18-408), local against nonlocal.

Runs the built-in scene ``brazilian`` (a quarter of the cylinder's section on a bearing
strip, plane strain): once elastic, to check the tensile stress at the centre against
2P/(pi D L); then with Mazars damage for each model, to see where it fails: under the
load (crushing, the local model) or along the loaded diameter (splitting, the nonlocal
one). Reports the peak load, the splitting tensile strength 2 P_peak / (pi D L) against the
material's tensile strength E kappa0, and where D_t > 0.9 lies along the loaded diameter.

    python demos/brazilian.py                      # a few minutes
    python demos/brazilian.py --models gradient
    python demos/brazilian.py --quick              # the tests' coarser mesh
"""

import argparse
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.post.alignment import read_cell_field
from contactdamage.post.tables import markdown, write_csv
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--models", nargs="+", default=["local", "gradient"],
                    choices=("local", "gradient", "integral"))
parser.add_argument("--set", action="append", default=[], help="more KEY=VALUE overrides")
parser.add_argument("--quick", action="store_true",
                    help="an 8 mm mesh, 0.5 mm at the strip, 15 steps (the tests' mesh)")
parser.add_argument("--out", type=Path, default=Path("results/brazilian"))
parser.add_argument("--table", type=Path, default=Path("results"),
                    help="folder of brazilian.{csv,md,png} (make demos: docs/results)")
args = parser.parse_args()
comm = MPI.COMM_WORLD
QUICK = ["geometry.mesh_size=0.008", "geometry.fine_size=5e-4", "loading.steps=15"]
overrides = (QUICK if args.quick else []) + args.set

# Elastic: the stress along the loaded diameter (x = 0), over its central quarter.
scene = load_scene("brazilian", overrides + [
    "materials.cylinder.elastic=true", "loading.steps=1", "output.plots=false",
    "output.profile=[1e-5, 0.0, 1e-5, 0.08]", "output.profile_points=161"])
R, L = scene.geometry.radius, scene.model.thickness
summary = run_scene(scene, args.out / "elastic", comm, quiet=True)
profile = np.genfromtxt(args.out / "elastic" / "profile.csv", delimiter=",", names=True)
closed_form = 2 * (2 * summary["peak_force"]) / (np.pi * 2 * R * L)  # P = 2 x the quarter's
middle = (profile["y"] > 0.75 * R) & (profile["y"] < 0.999 * R)
ratio = profile["sigma_xx"][middle] / closed_form
if comm.rank == 0:
    print(f"elastic: sigma_xx at the centre / (2P / (pi D L)) = {ratio.min():.4f} to "
          f"{ratio.max():.4f} over the central quarter of the loaded diameter", flush=True)

rows, maps = [], {}
for model in args.models:
    # Past the peak the staggered loop stalls (docs/thesis_scenes.md): 3 cuts, not 6.
    scene = load_scene("brazilian", ["solver.max_step_cuts=3"] + overrides
                       + [f'model.regularisation="{model}"'])
    out = args.out / model
    summary = run_scene(scene, out, comm, quiet=True)
    params = scene.materials["cylinder"]
    P_peak = 2 * summary["peak_force"]  # the full cylinder
    cylinder = {}
    for name in ("D", "D_t", "D_c"):
        field = read_cell_field(out, name)
        inside = field.centroids[:, 1] > 0  # the strip (y < 0) is elastic
        cylinder[name] = field.values[inside]
        cylinder["x"], cylinder["y"] = field.centroids[inside, 0], field.centroids[inside, 1]
        cylinder["polygons"] = field.polygons[inside]
    maps[model] = cylinder
    # Along the loaded diameter: y is the distance from the load point, R the centre.
    cracked = cylinder["D_t"] > 0.9
    y_cracked = cylinder["y"][cracked]
    rows.append({
        "model": model, "converged": summary["converged"], "reason": summary["reason"],
        "steps": summary["steps"], "dofs": summary["num_dofs"],
        "peak_load_kN": P_peak / 1e3,
        "splitting_strength_MPa": 2 * P_peak / (np.pi * 2 * R * L) / 1e6,
        "tensile_strength_MPa": params.E * params.kappa0 / 1e6,
        "D_max": summary["D_max"], "D_t_max": summary["D_t_max"], "D_c_max": summary["D_c_max"],
        "D_t>0.9_from_y_mm": 1e3 * min(y_cracked, default=np.nan),
        "D_t>0.9_to_y_mm": 1e3 * max(y_cracked, default=np.nan),
        "D_t>0.9_max_x_mm": 1e3 * max(cylinder["x"][cracked], default=np.nan),
        "D_c_max_at_y_mm": 1e3 * cylinder["y"][np.argmax(cylinder["D_c"])],
        "wall_time_s": summary["wall_time_s"],
    })
    if comm.rank == 0:
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()},
              flush=True)

if comm.rank == 0:
    write_csv(rows, args.table / "brazilian.csv")
    lines = [f"Elastic: σ_xx at the centre / (2P/(πDL)) = {ratio.min():.4f} to "
             f"{ratio.max():.4f} over the central quarter of the loaded diameter.", ""]
    lines += markdown(rows, {
        "model": ("model", ""), "converged": ("converged", ""), "steps": ("steps", "d"),
        "peak_load_kN": ("peak load P (kN)", ".1f"),
        "splitting_strength_MPa": ("2P/(πDL) (MPa)", ".2f"),
        "tensile_strength_MPa": ("f_t = E κ0 (MPa)", ".2f"), "D_t_max": ("D_t max", ".3f"),
        "D_c_max": ("D_c max", ".3f"), "D_t>0.9_from_y_mm": ("D_t > 0.9 from y (mm)", ".1f"),
        "D_t>0.9_to_y_mm": ("to y (mm)", ".1f"), "D_t>0.9_max_x_mm": ("within x (mm)", ".1f"),
        "D_c_max_at_y_mm": ("D_c max at y (mm)", ".1f")})
    lines += ["", "y is the distance from the load point along the loaded diameter (the "
              f"centre is at y = {1e3 * R:.0f} mm); last converged state of each run."]
    (args.table / "brazilian.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib.pyplot as plt

    from contactdamage.plots import damage_axes

    fig, axes = plt.subplots(1, len(args.models), figsize=(4 * len(args.models), 3.8),
                             constrained_layout=True, squeeze=False)
    for ax, model in zip(axes[0], args.models, strict=True):
        m = maps[model]
        cells = damage_axes(ax, 1e3 * m["polygons"], m["D"], f"{model}: D", vmax=1.0)
        ax.set(xlabel="x (mm)", ylabel="y (mm) from the load point")
    fig.colorbar(cells, ax=axes[0, -1])
    fig.savefig(args.table / "brazilian.png", dpi=110)
