"""Benchmark: what a Newton iteration costs, with a factorisation per Jacobian, with kept
factorisations as GMRES preconditioners (``solver.refactor_iterations``) and with exact
low-rank updates of a kept one (``solver.kept_rank``, contactdamage.linear).

Each case runs once per mode and round (direct, kept, update; the order reversed every
other round), after one warm-up run that compiles the forms. The cost of a Newton
iteration is set against one re-solve on a kept factorisation (the updates' own y = F⁻¹ b).
Written: ``benchmarks/results/newton_cost.{csv,md}``. Report the ratios of one round:
absolute times on a shared machine are noise.

    python benchmarks/newton_cost.py [--quick] [--rounds 1]
"""

import argparse
import tempfile
import time
from pathlib import Path

from large_cases import CASES  # benchmarks/large_cases.py: the scenes at 1e5 dofs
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

# solver.refactor_iterations and solver.kept_rank of the modes (the scenes' default: direct).
MODES = {"direct": (0, 0), "kept": (4, 0), "update": (0, 500)}


def run(name: str, overrides: list[str], mode: tuple[int, int], out: Path) -> dict:
    refactor, rank = mode
    scene = load_scene(name, overrides + [f"solver.refactor_iterations={refactor}",
                                          f"solver.kept_rank={rank}",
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
        run(name, overrides, MODES["direct"], out / "warm")
        for rnd in range(args.rounds):
            order = list(MODES.items()) if rnd % 2 == 0 else list(MODES.items())[::-1]
            results = {mode: run(name, overrides, r, out / mode) for mode, r in order}
            for mode, res in results.items():
                s, c = res["summary"], res["counts"]
                fresh = c.fresh_seconds / max(c.factorisations, 1)
                per_kept_it = c.kept_seconds / c.kept_iterations if c.kept_iterations else 0.0
                resolve = c.resolve_seconds / c.resolves if c.resolves else 0.0
                rows.append({
                    "case": case, "round": rnd, "mode": mode, "dofs": s["num_dofs"],
                    "converged": s["converged"], "steps": s["steps"],
                    "newton_iterations": s["snes_iterations"], "linear_solves": c.solves,
                    "factorisations": c.factorisations, "gmres_iterations": c.kept_iterations,
                    "updates": c.updates, "update_columns": c.update_columns,
                    "linear_s": round(c.fresh_seconds + c.kept_seconds, 2),
                    "factor_and_solve_s": round(fresh, 4),
                    "kept_iteration_s": round(per_kept_it, 4), "resolve_s": round(resolve, 4),
                    "steps_s": round(s["wall_time_s"], 2),
                    "wall_s": round(res["wall"], 2), "D_max": s["D_max"],
                    "peak_force": s["peak_force"]})

if comm.rank == 0:
    folder = Path(__file__).parent / "results"
    folder.mkdir(exist_ok=True)
    stem = "newton_cost_quick" if args.quick else "newton_cost"
    write_csv(rows, folder / f"{stem}.csv")
    lines = [
        "# What a Newton iteration costs: a factorisation per Jacobian, kept ones, updates",
        "",
        f"`benchmarks/newton_cost.py{' --quick' if args.quick else ''}`, {comm.size} rank(s). "
        "direct: a MUMPS factorisation per Jacobian (`solver.refactor_iterations = 0`, "
        "`kept_rank = 0`); "
        f"kept: `refactor_iterations = {MODES['kept'][0]}`, GMRES on the last factorisation "
        f"until a solve needs more than {MODES['kept'][0]} iterations; update: "
        f"`kept_rank = {MODES['update'][1]}`, the kept factorisation updated exactly where the "
        "Jacobian changed in few dofs (Woodbury). linear: seconds in the Newton solves' "
        "linear solves (the trust-region fallback's included); factor+solve: one "
        "solve with a new factorisation; GMRES it.: one iteration on a kept one (a "
        "re-solve and a mat-vec); re-solve: y = F⁻¹ b on a kept factorisation; steps: the "
        "load steps' wall time.",
        "",
        "| case | mode | dofs | Newton | solves | factorisations | GMRES its | updates "
        "(columns) | linear (s) | factor+solve (s) | GMRES it. (s) | re-solve (s) | steps (s) "
        "| wall (s) | D_max | peak force (N) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['case']} | {r['mode']} | {r['dofs']} | {r['newton_iterations']} | "
            f"{r['linear_solves']} | {r['factorisations']} | {r['gmres_iterations']} | "
            f"{r['updates']} ({r['update_columns']}) | "
            f"{r['linear_s']} | {r['factor_and_solve_s']} | {r['kept_iteration_s']} | "
            f"{r['resolve_s']} | {r['steps_s']} | "
            f"{r['wall_s']} | {r['D_max']:.6f} | {r['peak_force']:.6e} |")
    lines += ["", "Ratios (same round; a Newton iteration: the load steps' time over the "
              "Newton iterations, against one re-solve of the update run, or where it made "
              "none one GMRES iteration of the kept run):", ""]
    for case in CASES:
        for rnd in range(args.rounds):
            pair = {r["mode"]: r for r in rows if r["case"] == case and r["round"] == rnd}
            d, k, u = pair["direct"], pair["kept"], pair["update"]
            # one re-solve: the updates' own; where none was made, a GMRES iteration on a
            # kept factorisation (a re-solve and a mat-vec)
            resolve = u["resolve_s"] or k["kept_iteration_s"] or float("nan")
            per_it = {m: r["steps_s"] / max(r["newton_iterations"], 1) / resolve
                      for m, r in pair.items()}
            lines.append(
                f"- {case}, round {rnd}: linear solves kept / direct "
                f"{k['linear_s'] / d['linear_s']:.2f}, update / direct "
                f"{u['linear_s'] / d['linear_s']:.2f}; steps kept / direct "
                f"{k['steps_s'] / d['steps_s']:.2f}, update / direct "
                f"{u['steps_s'] / d['steps_s']:.2f}; a Newton iteration costs "
                f"{per_it['direct']:.1f} (direct), {per_it['kept']:.1f} (kept), "
                f"{per_it['update']:.1f} (update) re-solves; a factorisation costs "
                f"{d['factor_and_solve_s'] / resolve:.1f} re-solves")
    (folder / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
