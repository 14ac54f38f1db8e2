"""Benchmarks: cost of the damage loop: plain staggered, Anderson-accelerated, and Newton.

Runs each case once to warm the form cache, then times it, and writes
``benchmarks/results/staggered.csv`` and ``.md``. Report the ratios: absolute times on a
shared machine are noise.

    python benchmarks/run.py [--mesh-size 0.1]
"""

import argparse
import tempfile
import time
from pathlib import Path

from mpi4py import MPI

from contactdamage.post.tables import write_csv
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--mesh-size", type=float, default=0.05)
args = parser.parse_args()
comm = MPI.COMM_WORLD

# A block clamped on its base: damage concentrates at the corners, so the staggered loop
# has real work (the roller-supported block is homogeneous and converges at once).
CASES = {
    "homogeneous (rollers)": ("block_compression", []),
    "clamped base": ("block_compression", ['supports.0.fix=["x", "y"]', "loading.value=-1.0e-3",
                                           "loading.steps=10"]),
    "notched bar, tension": ("notched_bar", ['model.regularisation="local"',
                                             'solver.scheme="staggered"',
                                             "loading.value=1.0e-5", "loading.steps=10"]),
}
SCHEMES = {"none": ['solver.damage_acceleration="none"'],
           "anderson": ['solver.damage_acceleration="anderson"'],
           "newton": ['solver.scheme="newton"']}
rows = []
for case, (name, overrides) in CASES.items():
    for acceleration, scheme in SCHEMES.items():
        scene = load_scene(name, overrides + scheme + [
            f"geometry.mesh_size={args.mesh_size / (10 if name == 'notched_bar' else 1)}",
            "output.fields=false", "output.plots=false"])
        with tempfile.TemporaryDirectory() as tmp:
            out = Path(comm.bcast(tmp, root=0))
            run_scene(scene, out / "warm", comm, quiet=True)  # JIT-compile the forms
            start = time.perf_counter()
            summary = run_scene(scene, out / "run", comm, quiet=True)
            wall = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
        rows.append({"case": case, "acceleration": acceleration, "dofs": summary["num_dofs"],
                     "steps": summary["steps"], "step_cuts": summary["step_cuts"],
                     "staggered_iterations": summary["staggered_iterations"],
                     "snes_iterations": summary["snes_iterations"],
                     "D_max": round(summary["D_max"], 6), "wall_time_s": round(wall, 3)})

if comm.rank == 0:
    folder = Path(__file__).parent / "results"
    folder.mkdir(exist_ok=True)
    write_csv(rows, folder / "staggered.csv")
    lines = [f"# Damage loop: plain staggered, Anderson, Newton (block mesh size "
             f"{args.mesh_size} m, bar {args.mesh_size / 10} m, {comm.size} rank(s))", "",
             "| case | scheme | dofs | steps | cuts | staggered its | Newton its | D_max "
             "| time (s) | time / plain |", "|---|---|---|---|---|---|---|---|---|---|"]
    for row in rows:
        plain = next(r for r in rows if r["case"] == row["case"] and r["acceleration"] == "none")
        lines.append(f"| {row['case']} | {row['acceleration']} | {row['dofs']} | {row['steps']} "
                     f"| {row['step_cuts']} | {row['staggered_iterations']} "
                     f"| {row['snes_iterations']} | {row['D_max']} "
                     f"| {row['wall_time_s']} | {row['wall_time_s'] / plain['wall_time_s']:.2f} |")
    (folder / "staggered.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
