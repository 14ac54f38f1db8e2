"""Benchmark: the same runs on Debian's reference BLAS and on OpenBLAS, alternating.

``make setup`` installs OpenBLAS (``libopenblas0-serial``), which Debian's BLAS alternatives
then give to PETSc and MUMPS with no change to the code. This measures what that buys: each
case runs as a subprocess with ``LD_LIBRARY_PATH`` pointing at one BLAS or the other
(which of them a process loaded is read from its memory maps), in alternating rounds, and
the results must agree. Writes ``benchmarks/results/blas.md`` and ``.csv``; not a test.

    python benchmarks/blas.py [--rounds 2] [--quick]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from contactdamage.post.tables import write_csv

LIB = Path("/usr/lib/x86_64-linux-gnu")
BLAS = {"reference": f"{LIB / 'blas'}:{LIB / 'lapack'}", "openblas": str(LIB / "openblas-serial")}
# Hertz refined to about 1e5 dofs, and the gradient eccentric blocks at about 3e4.
CASES = {
    "hertz": ["hertz", "geometry.fine_size=3.4e-5", "geometry.fine_radius=0.008",
              "geometry.mesh_size=0.004"],
    "eccentric_blocks (gradient)": ["eccentric_blocks", 'model.regularisation="gradient"',
                                    "geometry.mesh_size=0.008"],
}
QUICK = {"hertz": ["hertz"]}

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--rounds", type=int, default=2)
parser.add_argument("--quick", action="store_true", help="the default Hertz mesh only")
args = parser.parse_args()


def loaded_blas(env: dict) -> str:
    """Which BLAS a process with this environment loads along with PETSc."""
    probe = ("from petsc4py import PETSc\n"
             "maps = open('/proc/self/maps').read()\n"
             "print('openblas' if 'openblas' in maps else 'reference')")
    return subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                          text=True, check=True).stdout.strip()


def run(case: list[str], env: dict, out: Path) -> dict:
    scene, *overrides = case
    command = [sys.executable, "-m", "contactdamage", "run", scene, "--quiet", "--out", str(out),
               "--set", "output.fields=false", "--set", "output.plots=false"]
    for o in overrides:
        command += ["--set", o]
    subprocess.run(command, env=env, check=True)
    return json.loads((out / "summary.json").read_text())


available = {name: path for name, path in BLAS.items()
             if all(Path(p).is_dir() for p in path.split(":"))}
rows = []
with tempfile.TemporaryDirectory(prefix="cd-blas-") as tmp:
    envs = {}
    for name, path in available.items():
        envs[name] = dict(os.environ, LD_LIBRARY_PATH=path)
        if loaded_blas(envs[name]) != name:
            sys.exit(f"LD_LIBRARY_PATH={path} does not load the {name} BLAS")
    for case, spec in (QUICK if args.quick else CASES).items():
        run(spec, envs[next(iter(envs))], Path(tmp) / "warm")  # JIT-compile the forms
        times = {name: [] for name in envs}
        summaries = {}
        for r in range(args.rounds):
            for name, env in envs.items():
                s = run(spec, env, Path(tmp) / f"{name}{r}")
                times[name].append(s["wall_time_s"])
                summaries[name] = s
                print(f"{case}: {name} {s['wall_time_s']:.2f} s ({s['num_dofs']} dofs, "
                      f"{s['snes_iterations']} Newton iterations)", flush=True)
        # A field of the solution (the loads are pressures: the peak force is the load).
        stress = [s["von_mises_max"] for s in summaries.values()]
        for name in envs:
            s = summaries[name]
            rows.append({"case": case, "blas": name, "dofs": s["num_dofs"],
                         "newton_iterations": s["snes_iterations"],
                         "wall_time_s": round(statistics.median(times[name]), 3),
                         "times": " ".join(f"{t:.2f}" for t in times[name]),
                         "von_mises_max_rel_diff":
                             f"{abs(s['von_mises_max'] / stress[0] - 1):.1e}"})

folder = Path(__file__).parent / "results"
folder.mkdir(exist_ok=True)
write_csv(rows, folder / "blas.csv")
lines = ["# The same runs on the reference BLAS and on OpenBLAS (serial), alternating", "",
         f"{args.rounds} rounds, whole runs (`summary.json` wall time: meshing, set-up, "
         "solve, output with fields and plots off), medians; 1 rank. The ratio is "
         "reference / OpenBLAS (> 1: OpenBLAS faster).", "",
         "| case | dofs | Newton iterations | reference (s) | OpenBLAS (s) | ratio | "
         "largest von Mises stress, relative difference |", "|---|---|---|---|---|---|---|"]
for case in dict.fromkeys(r["case"] for r in rows):
    by = {r["blas"]: r for r in rows if r["case"] == case}
    if len(by) < 2:
        continue
    ref, fast = by["reference"], by["openblas"]
    lines.append(f"| {case} | {ref['dofs']} | {ref['newton_iterations']} | "
                 f"{ref['wall_time_s']:.2f} | {fast['wall_time_s']:.2f} | "
                 f"{ref['wall_time_s'] / fast['wall_time_s']:.2f} | "
                 f"{fast['von_mises_max_rel_diff']} |")
(folder / "blas.md").write_text("\n".join(lines) + "\n")
print(f"written {folder / 'blas.md'}")
