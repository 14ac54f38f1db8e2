"""Benchmark: the linear solver of Newton on one contact problem of about 1e5 dofs.

Hertz (Nitsche, elastic) refined to 9.2e4 dofs, solved with MUMPS's LU (the default), with
MUMPS's Cholesky (the system is symmetric: Nitsche with theta = 1, no friction, no damage)
and with GMRES on GAMG (``solver.linear_solver = "gamg"``), in alternating order after a
warm-up that compiles the forms. The answers must agree. Writes
``benchmarks/results/linear_solvers.{csv,md}``; report the ratios of one round.

    python benchmarks/linear_solvers.py [--quick] [--rounds 1]
"""

import argparse
import tempfile
import time
from pathlib import Path

from solve_counts import contexts  # benchmarks/solve_counts.py: the solves' counts

from mpi4py import MPI

from petsc4py import PETSc

from contactdamage import linear
from contactdamage.post.tables import markdown, write_csv
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="the scene's own mesh (1.4e4 dofs)")
parser.add_argument("--rounds", type=int, default=1)
parser.add_argument("--table", type=Path, default=Path("benchmarks/results"))
args = parser.parse_args()
comm = MPI.COMM_WORLD

MESH = [] if args.quick else ["geometry.fine_size=4.5e-5"]
# Each variant: scene overrides and PETSc options of the displacement solve (prefix cd_).
VARIANTS = {
    "MUMPS LU": ([], {}),
    "MUMPS Cholesky": ([], {"cd_pc_type": "cholesky"}),
    "GMRES + GAMG": (['solver.linear_solver="gamg"'], {}),
}
# Every option some variant sets, cleared before each run.
OPTIONS = {key for _, options in VARIANTS.values() for key in options}


def run(name: str, out: Path) -> dict:
    overrides, options = VARIANTS[name]
    petsc = PETSc.Options()
    for key in OPTIONS:
        petsc.delValue(key)
    for key, value in options.items():
        petsc[key] = value
    scene = load_scene("hertz", MESH + overrides + ["output.fields=false",
                                                    "output.plots=false"])
    contexts.clear()
    start = time.perf_counter()
    summary = run_scene(scene, out, comm, quiet=True)
    wall = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    counts = linear.total(*contexts)
    return {"solver": name, "dofs": summary["num_dofs"], "newton": summary["snes_iterations"],
            "factorisations": counts.factorisations,
            "factor_solve_s": counts.fresh_seconds if counts.factorisations else None,
            "wall_s": wall, "force_N": summary["peak_force"],
            "converged": summary["converged"]}


rows = []
with tempfile.TemporaryDirectory() as tmp:
    out = Path(comm.bcast(tmp, root=0))
    run("MUMPS LU", out / "warm")
    names = list(VARIANTS)
    for rnd in range(args.rounds):
        for name in names if rnd % 2 == 0 else names[::-1]:
            row = run(name, out / name.replace(" ", "_"))
            row["round"] = rnd
            rows.append(row)
            if comm.rank == 0:
                print(row, flush=True)

if comm.rank == 0:
    base = {r["round"]: r["wall_s"] for r in rows if r["solver"] == "MUMPS LU"}
    for r in rows:
        r["wall_over_lu"] = r["wall_s"] / base[r["round"]]
    write_csv(rows, args.table / "linear_solvers.csv")
    lines = ["# The linear solver of Newton on Hertz at about 1e5 dofs", "",
             f"`benchmarks/linear_solvers.py`, {comm.size} rank(s). factor+solve: the "
             "seconds of the solves that factorised (MUMPS); wall: the whole run (meshing, "
             "set-up, 4 load steps, fields and plots off). The ratio is to MUMPS LU in the "
             "same round.", ""]
    lines += markdown(rows, {
        "round": ("round", "d"), "solver": ("solver", ""), "dofs": ("dofs", "d"),
        "newton": ("Newton", "d"), "factorisations": ("factorisations", "d"),
        "factor_solve_s": ("factor+solve (s)", ".2f"), "wall_s": ("wall (s)", ".2f"),
        "wall_over_lu": ("wall / LU", ".2f"), "force_N": ("contact force (N)", ".6e"),
        "converged": ("converged", "")})
    (args.table / "linear_solvers.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
