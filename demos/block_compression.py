"""Thesis scene 1: a 1 m concrete block in plane stress, compressed or pulled on a rigid base.

Runs the built-in scenes ``block_compression`` and ``block_tension`` (on rollers) and
``block_compression_friction`` (on a frictional rigid plane, mu = 0.5), each into its own
results folder (``fields.xdmf`` for ParaView, ``history.csv``, ``summary.json``, plots), and
compares the peak stress with the Mazars threshold and D_max with the thesis's. Writes
``<--table>/block.{csv,md}``.

    python demos/block_compression.py                        # the three scenes, ~30 s
    python demos/block_compression.py --scenes block_tension
    mpirun -n 2 python demos/block_compression.py --mesh-size 0.05
"""

import argparse
import math
import shutil
from pathlib import Path

from mpi4py import MPI

from contactdamage.post.tables import markdown, write_csv
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

SCENES = ("block_compression", "block_tension", "block_compression_friction")
THESIS_D_MAX = {"block_compression": 0.91, "block_tension": 0.97,
                "block_compression_friction": 0.91}

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--scenes", nargs="+", default=list(SCENES), choices=SCENES)
parser.add_argument("--mesh-size", type=float, help="element size (m)")
parser.add_argument("--steps", type=int, help="number of load steps")
parser.add_argument("--quick", action="store_true", help="mesh size 0.2 m, 10 steps")
parser.add_argument("--out", type=Path, default=Path("results"), help="parent results folder")
parser.add_argument("--table", type=Path, default=Path("results"),
                    help="folder of block.{csv,md} (make demos: docs/results)")
args = parser.parse_args()

# The scene files hold everything; the command-line options only override them.
overrides = []
if args.mesh_size or args.quick:
    overrides.append(f"geometry.mesh_size={args.mesh_size or 0.2}")
if args.steps or args.quick:
    overrides.append(f"loading.steps={args.steps or 10}")

rows = []
for name in args.scenes:
    scene = load_scene(name, overrides)
    summary = run_scene(scene, args.out / name)
    # Peak stress against the damage threshold: in uniaxial compression under plane stress
    # the equivalent strain is sqrt(2) nu |eps_1|, so damage starts at
    # |sigma| = E kappa0 / (sqrt(2) nu); in tension at E kappa0.
    params = next(iter(scene.materials.values()))
    tension = "tension" in name
    threshold = params.E * params.kappa0 / (1 if tension else math.sqrt(2) * params.nu)
    peak_stress = summary["peak_force"] / (scene.geometry.width * scene.model.thickness)
    rows.append({"scene": name, "converged": summary["converged"],
                 "load_factor": summary["load_factor"], "D_max": summary["D_max"],
                 "thesis_D_max": THESIS_D_MAX[name], "peak_stress_MPa": peak_stress / 1e6,
                 "peak_over_threshold": peak_stress / threshold, "reason": summary["reason"]})

if MPI.COMM_WORLD.rank == 0:
    write_csv(rows, args.table / "block.csv")
    lines = markdown(rows, {
        "scene": ("scene", ""), "converged": ("converged", ""),
        "load_factor": ("load factor reached", ".3f"), "D_max": ("D_max", ".3f"),
        "thesis_D_max": ("thesis D_max", "g"), "peak_stress_MPa": ("peak stress (MPa)", ".2f"),
        "peak_over_threshold": ("peak / damage threshold", ".2f")})
    (args.table / "block.md").write_text("\n".join(lines) + "\n")
    for name in args.scenes:  # the README's curves
        shutil.copy(args.out / name / "force_displacement.png", args.table / f"{name}_force.png")
    print("\n".join(lines))
    print(f"results: {args.out.resolve()}/<scene> (open fields.xdmf in ParaView)")
