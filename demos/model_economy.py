"""Model no more than a scene needs: what each built-in scene instantiates, and its cost.

For every built-in scene (on a coarse mesh, see ``contactdamage.studies.economy.COARSE``) and a few
variants that switch a piece of physics off or on, build the mesh and the problem and
report: displacement dofs, quadrature points, the nonlocal field (and its size), the
contact pairs (rigid obstacle or second body), friction terms, Newton's damage tangent,
the number of compiled forms; then the wall time of the build (first, which compiles the
forms unless they are cached, and again with the forms cached) and of a short run: the
scene's first two nominal load steps. Writes ``<--table>/model_economy.md`` and
``.csv``; also runs under ``mpirun``.

    python demos/model_economy.py               # quick meshes, all scenes and variants
    python demos/model_economy.py --full        # the scenes' own meshes
    python demos/model_economy.py --quick       # the built-in scenes only
    python demos/model_economy.py --scenes hertz,two_blocks --no-variants
"""

import argparse
import csv
import logging
import time
from pathlib import Path

from mpi4py import MPI

from contactdamage.geometry import build_mesh
from contactdamage.post.inventory import inventory
from contactdamage.problem import DamageProblem
from contactdamage.scene import builtin_scenes, load_scene
from contactdamage.stepping import run_steps
from contactdamage.studies.economy import COARSE, VARIANTS

COLUMNS = ["case", "regularisation", "displacement_dofs", "cells", "quadrature_points",
           "nonlocal_dofs", "nonlocal_nonzeros", "rigid_pairs", "two_body_pairs",
           "friction_terms", "friction_fields", "damage_tangent", "forms", "forms_by_part",
           "first_build_s", "build_s", "run_steps", "run_s", "converged", "D_max", "overrides"]


def short_run(scene_overrides: list[str], spec: str) -> list[str]:
    """Overrides that make the run the scene's first two nominal steps (the same increments).

    A scene whose load is held (``ramp_to < 1``) or whose obstacle moves is run over its
    whole load in two steps instead: scaling its value would change its load path.
    """
    scene = load_scene(spec, scene_overrides)
    lo = scene.loading
    if lo.steps <= 2:
        return []
    if lo.ramp_to < 1 or any(c.motion for c in scene.contacts):
        return ["loading.steps=2"]
    return [f"loading.value={lo.value * 2 / lo.steps!r}", "loading.steps=2"]


def build(scene, comm):
    mesh_data = build_mesh(scene.geometry, comm, gdim=scene.dim)
    return DamageProblem(scene, mesh_data)


def measure(label: str, spec: str, overrides: list[str], comm) -> dict:
    scene = load_scene(spec, overrides)
    comm.barrier()
    start = time.perf_counter()
    problem = build(scene, comm)
    first = time.perf_counter() - start
    problem.destroy()
    comm.barrier()
    start = time.perf_counter()
    problem = build(scene, comm)
    warm = time.perf_counter() - start
    row = {"case": label, **inventory(problem)}
    problem.destroy()

    run_scene = load_scene(spec, overrides + short_run(overrides, spec))
    problem = build(run_scene, comm)
    comm.barrier()
    start = time.perf_counter()
    result = run_steps(problem, lambda record: None, log=lambda line: None)
    run_time = time.perf_counter() - start
    d_max = comm.allreduce(float(problem.state.committed.D.max(initial=0.0)), op=MPI.MAX)
    problem.destroy()
    row.update(first_build_s=first, build_s=warm, run_steps=len(result.history),
               run_s=run_time, converged=result.converged, D_max=d_max,
               overrides=" ".join(overrides))
    return row


def markdown(rows: list[dict], comm_size: int, full: bool) -> str:
    def fmt(v):
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return f"{v:.3g}"
        if isinstance(v, dict):
            return ", ".join(f"{k} {n}" for k, n in v.items())
        return str(v)

    shown = ["case", "regularisation", "displacement_dofs", "quadrature_points",
             "nonlocal_dofs", "nonlocal_nonzeros", "rigid_pairs", "two_body_pairs",
             "friction_terms", "friction_fields", "damage_tangent", "forms", "first_build_s",
             "build_s", "run_steps", "run_s", "D_max"]
    heads = ["case", "nonlocal", "u dofs", "q points", "nonlocal dofs", "integral weights",
             "rigid pairs", "two-body pairs", "friction terms", "friction fields",
             "damage tangent", "forms", "1st build (s)", "build (s)", "steps", "run (s)",
             "D_max"]
    lines = [
        "# Model economy: what each scene instantiates",
        "",
        "Written by `demos/model_economy.py` "
        f"({'the scenes’ own meshes' if full else 'quick meshes'}, {comm_size} MPI rank(s)). "
        "`forms` counts the compiled forms held by the problem and its parts (by part in "
        "the CSV); `nonlocal dofs` is the gradient field's CG1 dofs or the integral model's "
        "points (`integral weights`: the nonzeros of its weight matrix); `friction fields`: "
        "the friction history (u_n, the stretch) is allocated (only where some μ > 0); "
        "`1st build` includes compiling the forms unless they are "
        "cached, `build` is the same build again; `run` is the scene's first two nominal "
        "load steps (the load scaled to 2/steps). Times from one run on this machine.",
        "",
        "| " + " | ".join(heads) + " |",
        "|" + "---|" * len(heads),
    ]
    for row in rows:
        lines.append("| " + " | ".join(fmt(row[c]) for c in shown) + " |")
    lines += ["", "Overrides of each case (beyond the built-in scene):", ""]
    lines += [f"- `{row['case']}`: `{row['overrides'] or '(none)'}`" for row in rows]
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--full", action="store_true", help="the scenes' own meshes")
    parser.add_argument("--scenes", default="", help="comma-separated built-in scenes (all)")
    parser.add_argument("--no-variants", action="store_true", help="the built-in scenes only")
    parser.add_argument("--quick", action="store_true",
                        help="the built-in scenes only, on their quick meshes")
    parser.add_argument("--table", type=Path, default=Path("results"),
                        help="folder of the tables (make demos: docs/results)")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    logging.disable(logging.INFO)  # the JIT build of FFCx forms logs every compiler call

    names = args.scenes.split(",") if args.scenes else list(builtin_scenes())
    cases = [(name, name, []) for name in names]
    if not (args.no_variants or args.quick):
        cases += [v for v in VARIANTS if v[1] in names]
    rows = []
    for label, spec, extra in cases:
        overrides = ([] if args.full else COARSE.get(spec, [])) + extra
        row = measure(label, spec, overrides, comm)
        rows.append(row)
        if comm.rank == 0:
            print(f"{label:34s} {row['displacement_dofs']:6d} dofs  {row['forms']:2d} forms  "
                  f"build {row['build_s']:.2f} s  run {row['run_s']:.2f} s", flush=True)
    if comm.rank == 0:
        args.table.mkdir(parents=True, exist_ok=True)
        with open(args.table / "model_economy.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
            writer.writeheader()
            for row in rows:
                writer.writerow({k: (" ".join(f"{p}={n}" for p, n in v.items())
                                     if isinstance(v, dict) else v) for k, v in row.items()})
        (args.table / "model_economy.md").write_text(markdown(rows, comm.size, args.full))
        print(f"wrote {args.table / 'model_economy.md'} and .csv")


if __name__ == "__main__":
    main()
