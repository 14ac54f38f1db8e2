"""Benchmark: how much of a run's load steps at about 1e5 dofs is Python glue.

The three scenes of ``large_cases.py`` run with their defaults, once to compile their forms
and once on the clock without a profiler, then once under ``cProfile``. Each profiled
function's own time goes to one of: PETSc (petsc4py's methods: assembly into PETSc objects
excluded, solves, factorisations, vector operations), DOLFINx (its C++ functions: assembly,
packing, interpolation), numpy (its C kernels: ufuncs, linear algebra, array methods), MPI
(mpi4py), other C (the interpreter's built-ins), and Python: the frames of .py files, ours
(``contactdamage``) and the libraries' (the Python layers of DOLFINx, numpy, petsc4py's
callbacks into us are ours). Glue is the Python share. It is an upper bound twice over: a
Python frame's own time includes the numpy operators it runs inline (``a @ b``, slicing,
arithmetic: no function call for cProfile to see), and cProfile adds a cost to every
Python call (the plain and profiled times are both reported). Written:
``benchmarks/results/glue.{csv,md}``.

    python benchmarks/glue.py [--quick]
"""

import argparse
import cProfile
import pstats
from pathlib import Path

from large_cases import CASES  # benchmarks/large_cases.py: the scenes at 1e5 dofs
from timed_steps import timed_steps  # benchmarks/timed_steps.py: the load steps on the clock

from mpi4py import MPI

from contactdamage.post.tables import write_csv
from contactdamage.scene import load_scene

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="cases of about 1e4 dofs")
args = parser.parse_args()
comm = MPI.COMM_WORLD

KINDS = ("PETSc", "DOLFINx", "numpy", "MPI", "other C", "Python: contactdamage",
         "Python: libraries")


def kind(filename: str, name: str) -> str:
    """Where a profiled function's own time goes (cProfile's file and function name)."""
    if filename != "~":  # a Python frame
        return "Python: contactdamage" if "/contactdamage/" in filename else "Python: libraries"
    for marker, label in (("petsc4py", "PETSc"), ("dolfinx", "DOLFINx"), ("basix", "DOLFINx"),
                          ("numpy", "numpy"), ("mpi4py", "MPI")):
        if marker in name:
            return label
    return "other C"


def shares(profile: cProfile.Profile) -> tuple[dict[str, float], list[tuple[float, str]]]:
    """Seconds of own time by kind, and the Python frames' own seconds by function."""
    seconds = dict.fromkeys(KINDS, 0.0)
    frames = []
    for (filename, line, name), (_, _, own, _, _) in pstats.Stats(profile).stats.items():
        seconds[kind(filename, name)] += own
        if filename != "~":
            frames.append((own, f"{Path(filename).name}:{line} {name}"))
    return seconds, sorted(frames, reverse=True)


rows = []
for case, (name, large, small) in CASES.items():
    scene = load_scene(name, (small if args.quick else large)
                       + ["output.fields=false", "output.plots=false"])
    timed_steps(scene, comm).problem.destroy()  # compiles the forms
    plain = timed_steps(scene, comm)
    dofs, steps = plain.problem.num_dofs(), len(plain.result.history)
    plain.problem.destroy()
    profile = cProfile.Profile()
    profiled = timed_steps(scene, comm, profile=profile)
    profiled.problem.destroy()
    seconds, frames = shares(profile)
    total = sum(seconds.values())
    row = {"case": case, "dofs": dofs, "steps": steps, "plain_s": round(plain.wall, 2),
           "profiled_s": round(profiled.wall, 2)}
    row.update({k: round(100 * v / total, 1) for k, v in seconds.items()})
    row["glue"] = round(row["Python: contactdamage"] + row["Python: libraries"], 1)
    row["largest frames"] = "; ".join(f"{where} {100 * own / total:.1f} %"
                                      for own, where in frames[:3])
    rows.append(row)
    if comm.rank == 0:
        print(f"{case}: {dofs} dofs, {plain.wall:.2f} s ({profiled.wall:.2f} s profiled), "
              f"glue {row['glue']} % (ours {row['Python: contactdamage']} %)", flush=True)

if comm.rank == 0:
    stem = Path(__file__).parent / "results" / ("glue_quick" if args.quick else "glue")
    stem.parent.mkdir(exist_ok=True)
    write_csv(rows, stem.with_suffix(".csv"))
    lines = [
        "# Python glue in the load steps at about 1e5 dofs",
        "",
        f"`benchmarks/glue.py{' --quick' if args.quick else ''}`, {comm.size} rank(s), rank "
        "0's profile. Shares of the profiled load steps' own time (cProfile), in %: the "
        "kernels of PETSc, DOLFINx (C++), numpy and MPI; other C (built-ins); Python, ours "
        "and the libraries' Python layers. Glue = the two Python columns, an upper bound: "
        "a Python frame's own time holds the numpy operators it runs inline (`@`, slices, "
        "arithmetic), and the profiler slows Python calls (plain / profiled: the same "
        "steps without and with it).",
        "",
        "| case | dofs | steps | plain (s) | profiled (s) | " + " | ".join(KINDS)
        + " | glue |",
        "|---|---|---|---|---|" + "---|" * (len(KINDS) + 1),
    ]
    for r in rows:
        lines.append(f"| {r['case']} | {r['dofs']} | {r['steps']} | {r['plain_s']} | "
                     f"{r['profiled_s']} | " + " | ".join(f"{r[k]}" for k in KINDS)
                     + f" | **{r['glue']}** |")
    lines += ["", "The largest Python frames (own time, % of the profiled steps):", ""]
    lines += [f"- {r['case']}: {r['largest frames']}" for r in rows]
    stem.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"written {stem.with_suffix('.md')}")
