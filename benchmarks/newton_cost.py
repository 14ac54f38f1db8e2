"""Benchmark: what a Newton iteration costs, with a factorisation per Jacobian and with
kept factorisations (``solver.refactor_iterations``, contactdamage.linear).

Each case runs twice per round, direct (``refactor_iterations = 0``) and kept, in
alternating order, after one warm-up run that compiles the forms. Written:
``benchmarks/results/newton_cost.{csv,md}``. Report the ratios of one round: absolute times
on a shared machine are noise.

    python benchmarks/newton_cost.py [--quick] [--rounds 1]
"""

import argparse
import tempfile
import time
from pathlib import Path

from solve_counts import contexts  # benchmarks/solve_counts.py: the solves' counts

from mpi4py import MPI

from contactdamage import linear
from contactdamage.post.tables import write_csv
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--quick", action="store_true", help="cases of about 1e4 dofs")
parser.add_argument("--rounds", type=int, default=1)
args = parser.parse_args()
comm = MPI.COMM_WORLD

# About 1e5 dofs each (1e4 with --quick). The frictional block runs the staggered loop, so
# that its Jacobians change by the damage between solves, to well below its peak (the local
# model localises on the fine mesh nearer the peak, and its steps are cut).
CASES = {
    "hertz (Nitsche, elastic)": ("hertz", ["geometry.fine_size=4.5e-5"],
                                 ["geometry.fine_size=1.25e-4"]),
    "eccentric blocks (gradient, two-body)": (
        "eccentric_blocks", ['model.regularisation="gradient"', "geometry.mesh_size=0.005"],
        ['model.regularisation="gradient"', "geometry.mesh_size=0.0125"]),
    "frictional block (local, staggered)": (
        "block_compression_friction",
        ['solver.scheme="staggered"', "loading.value=-0.8e-3", "loading.steps=8",
         "solver.energy_tolerance=0.0", "geometry.mesh_size=0.0045"],
        ['solver.scheme="staggered"', "loading.value=-0.8e-3", "loading.steps=8",
         "solver.energy_tolerance=0.0", "geometry.mesh_size=0.015"]),
}
# solver.refactor_iterations of the two modes (the scenes' default is 0: direct).
MODES = {"direct": 0, "kept": 4}


def run(name: str, overrides: list[str], refactor: int, out: Path) -> dict:
    scene = load_scene(name, overrides + [f"solver.refactor_iterations={refactor}",
                                          "output.fields=false", "output.plots=false"])
    contexts.clear()
    start = time.perf_counter()
    summary = run_scene(scene, out, comm, quiet=True)
    wall = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    counts = linear.total(*contexts)
    return {"summary": summary, "wall": wall, "counts": counts}


rows = []
with tempfile.TemporaryDirectory() as tmp:
    out = Path(comm.bcast(tmp, root=0))
    for case, (name, large, small) in CASES.items():
        overrides = small if args.quick else large
        run(name, overrides, 0, out / "warm")
        for rnd in range(args.rounds):
            order = list(MODES.items()) if rnd % 2 == 0 else list(MODES.items())[::-1]
            results = {mode: run(name, overrides, r, out / mode) for mode, r in order}
            for mode, res in results.items():
                s, c = res["summary"], res["counts"]
                fresh = c.fresh_seconds / max(c.factorisations, 1)
                per_kept_it = c.kept_seconds / c.kept_iterations if c.kept_iterations else 0.0
                rows.append({
                    "case": case, "round": rnd, "mode": mode, "dofs": s["num_dofs"],
                    "converged": s["converged"], "steps": s["steps"],
                    "newton_iterations": s["snes_iterations"], "linear_solves": c.solves,
                    "factorisations": c.factorisations, "gmres_iterations": c.kept_iterations,
                    "linear_s": round(c.fresh_seconds + c.kept_seconds, 2),
                    "factor_and_solve_s": round(fresh, 4),
                    "kept_iteration_s": round(per_kept_it, 4),
                    "wall_s": round(res["wall"], 2), "D_max": s["D_max"],
                    "peak_force": s["peak_force"]})

if comm.rank == 0:
    folder = Path(__file__).parent / "results"
    folder.mkdir(exist_ok=True)
    stem = "newton_cost_quick" if args.quick else "newton_cost"
    write_csv(rows, folder / f"{stem}.csv")
    lines = [
        "# What a Newton iteration costs: a factorisation per Jacobian against kept ones",
        "",
        f"`benchmarks/newton_cost.py{' --quick' if args.quick else ''}`, {comm.size} rank(s). "
        "direct: `solver.refactor_iterations = 0` (a MUMPS factorisation per Jacobian); "
        f"kept: `refactor_iterations = {MODES['kept']}`, GMRES on the last factorisation until a "
        "solve "
        f"needs more than {MODES['kept']} iterations. linear: seconds in the Newton solves' "
        "linear solves (the trust-region fallback's included); factor+solve: one "
        "solve with a new factorisation; GMRES it.: one iteration on a kept one (a "
        "re-solve and a mat-vec).",
        "",
        "| case | mode | dofs | Newton | solves | factorisations | GMRES its | linear (s) "
        "| factor+solve (s) | GMRES it. (s) | wall (s) | D_max | peak force (N) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['mode']} | {r['dofs']} | {r['newton_iterations']} | "
            f"{r['linear_solves']} | {r['factorisations']} | {r['gmres_iterations']} | "
            f"{r['linear_s']} | {r['factor_and_solve_s']} | {r['kept_iteration_s']} | "
            f"{r['wall_s']} | {r['D_max']:.6f} | {r['peak_force']:.6e} |")
    lines += ["", "Ratios (kept / direct, same round):", ""]
    for case in CASES:
        for rnd in range(args.rounds):
            pair = {r["mode"]: r for r in rows if r["case"] == case and r["round"] == rnd}
            d, k = pair["direct"], pair["kept"]
            per_it = d["factor_and_solve_s"] / max(k["kept_iteration_s"], 1e-12)
            lines.append(
                f"- {case}, round {rnd}: linear solves {k['linear_s'] / d['linear_s']:.2f}, "
                f"wall {k['wall_s'] / d['wall_s']:.2f}; the linear solves were "
                f"{d['linear_s'] / d['wall_s']:.0%} of the direct run's wall time; a "
                f"factorisation costs {per_it:.0f} GMRES iterations on a kept one")
    (folder / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
