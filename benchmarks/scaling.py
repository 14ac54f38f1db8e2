"""Benchmark: time and memory of the Hertz scene from 1e4 to 1e6 dofs, direct and AMG, on 1
and 2 ranks (and of a damaging scene, ``--scene frictional``).

The built-in ``hertz`` scene (Nitsche, elastic cylinder on a rigid plane, 4 load steps) is
refined at the contact (``geometry.fine_size``) and run as a user runs it a second time
(its mesh read from the mesh cache, which a serial build of each size fills first and
times; fields and plots off), each case in a process of its own so that its peak memory
is its own:

* ``MUMPS``: ``solver.linear_solver = "mumps"`` (what ``"auto"`` takes below 7e5 dofs): an
  LU factorisation, kept while the Jacobian changes only in a few contact dofs (exact
  low-rank updates, ``solver.kept_rank``, docs/solver.md);
* ``MUMPS-refactor``: ``solver.kept_rank = 0``, a factorisation per Newton iteration (the
  baseline of the updates, in the same run);
* ``BoomerAMG``: ``solver.linear_solver = "amg"``: GMRES on hypre's BoomerAMG with HMIS
  coarsening, extended+i interpolation (4 entries a row) and one level of aggressive
  coarsening, to 1e-8 relative (``linear.AMG_OPTIONS``);
* ``BoomerAMG-defaults``: ``solver.linear_solver = "gamg"`` with the PETSc options
  ``-cd_pc_type hypre -cd_ksp_rtol 1e-8``: hypre's own defaults (Falgout coarsening,
  classical interpolation), as measured before ``"amg"`` existed.
  (GAMG itself, and ML, took more time at 1.3e4 and 9e4 dofs; GAMG with the rigid-body
  near-nullspace more iterations than without: docs/solver.md.)

``--scene frictional`` runs ``block_compression_friction`` instead (local Mazars under a
frictional base, the staggered loop, 7 load steps to 0.7 mm, before its peak; the size is
``geometry.mesh_size``): the Jacobian of a damaging, frictional (nonsymmetric) body, which
``"auto"`` leaves to MUMPS at every size.

Each row: dofs, Newton iterations, wall time, CPU seconds (all ranks, the interpreter's
start-up included), peak resident memory (all ranks, each rank's 0.2 GB of libraries
included) and per dof. The markdown fits ``time ~ dofs^p`` (and the time per Newton
iteration) over the sizes of 5e4 dofs and more, the 2-rank speed-up and each solver's
time over MUMPS's. Writes ``benchmarks/results/<name>.{csv,md,png}`` (``--name``, default
``scaling``); not a test.

    python benchmarks/scaling.py [--quick] [--ranks 1 2] [--solvers MUMPS BoomerAMG]
                                 [--sizes H ...] [--name N] [--scene frictional]
"""

import argparse
import csv
import json
import math
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SIZES = (1.25e-4, 4.5e-5, 2.25e-5, 1.2e-5)  # element size at the contact (m)
SOLVERS = {
    "MUMPS": (['solver.linear_solver="mumps"'], {}),
    "MUMPS-refactor": (['solver.linear_solver="mumps"', "solver.kept_rank=0"], {}),
    "BoomerAMG": (['solver.linear_solver="amg"'], {}),
    "BoomerAMG-defaults": (['solver.linear_solver="gamg"'],
                           {"cd_pc_type": "hypre", "cd_ksp_rtol": "1e-8"}),
}
# Each scene: (built-in scene, the size's key, further overrides, the chart's title).
SCENES = {
    "hertz": ("hertz", "geometry.fine_size", [], "Hertz (Nitsche, elastic)"),
    "frictional": ("block_compression_friction", "geometry.mesh_size",
                   ['solver.scheme="staggered"', "loading.value=-0.7e-3", "loading.steps=7",
                    "solver.energy_tolerance=0.0"],
                   "frictional block (local Mazars, staggered, before its peak)"),
}
# Open MPI refuses root and more ranks than cores unless told (harmless otherwise).
MPI_ENV = {"OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "OMPI_MCA_rmaps_base_oversubscribe": "1",
           "PRTE_MCA_rmaps_default_mapping_policy": ":oversubscribe", "OMP_NUM_THREADS": "1"}


def one(size: float, solver: str, case: str) -> None:
    """Run one case in this process (under mpirun: its ranks); rank 0 prints its row."""
    from mpi4py import MPI

    from petsc4py import PETSc

    from contactdamage.run import run_scene
    from contactdamage.scene import load_scene

    comm = MPI.COMM_WORLD
    overrides, options = SOLVERS[solver]
    for key, value in options.items():
        PETSc.Options()[key] = value
    name, key, extra, _ = SCENES[case]
    scene = load_scene(name, [f"{key}={size}", *extra, *overrides,
                              "output.fields=false", "output.plots=false"])
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(comm.bcast(tmp, root=0))
        comm.barrier()
        start = time.perf_counter()
        summary = run_scene(scene, out / "run", comm, quiet=True)
        wall = comm.allreduce(time.perf_counter() - start, op=MPI.MAX)
    usage = resource.getrusage(resource.RUSAGE_SELF)
    cpu = comm.allreduce(usage.ru_utime + usage.ru_stime, op=MPI.SUM)
    rss = comm.allreduce(usage.ru_maxrss * 1024.0, op=MPI.SUM)  # ru_maxrss: KiB on Linux
    if comm.rank == 0:
        print(json.dumps({"solver": solver, "ranks": comm.size, "fine_size": size,
                          "dofs": summary["num_dofs"], "newton": summary["snes_iterations"],
                          "wall_s": wall, "cpu_s": cpu, "rss_GB": rss / 1e9,
                          "kB_per_dof": rss / 1e3 / summary["num_dofs"],
                          "force_N": summary["peak_force"],
                          "converged": summary["converged"]}), flush=True)


def mesh(size: float, case: str) -> None:
    """Build the case's mesh in this process, serially, so that it is in the mesh cache for
    the timed runs; prints the seconds gmsh took and whether it was cached already."""
    from mpi4py import MPI

    from contactdamage.geometry import build_mesh
    from contactdamage.scene import load_scene

    name, key, _, _ = SCENES[case]
    start = time.perf_counter()
    data = build_mesh(load_scene(name, [f"{key}={size}"]).geometry, MPI.COMM_SELF)
    print(json.dumps({"fine_size": size, "mesh_s": time.perf_counter() - start,
                      "was_cached": data.cached is not None}), flush=True)


def exponent(rows: list[dict], key: str) -> float:
    """The least-squares slope of log(key) against log(dofs) over ``rows``."""
    if len(rows) < 2:
        return math.nan
    x = np.log([r["dofs"] for r in rows])
    return float(np.polyfit(x, np.log([r[key] for r in rows]), 1)[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the two coarsest sizes only")
    parser.add_argument("--ranks", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--solvers", nargs="+", default=list(SOLVERS), choices=list(SOLVERS))
    parser.add_argument("--table", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--name", default="scaling", help="the results' file stem")
    parser.add_argument("--sizes", type=float, nargs="+", help="element sizes at the contact "
                        "(m; default: the four of SIZES, or two with --quick)")
    parser.add_argument("--scene", choices=list(SCENES), default="hertz")
    parser.add_argument("--replot", action="store_true",
                        help="the table and chart again from the CSV of an earlier run")
    parser.add_argument("--one", nargs=2, metavar=("SIZE", "SOLVER"), help=argparse.SUPPRESS)
    parser.add_argument("--mesh", type=float, metavar="SIZE", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        one(float(args.one[0]), args.one[1], args.scene)
        return
    if args.mesh:
        mesh(args.mesh, args.scene)
        return
    if args.replot:
        with open(args.table / f"{args.name}.csv", newline="") as f:
            write([{k: v if k == "solver" else json.loads(v.lower()) for k, v in row.items()}
                   for row in csv.DictReader(f)], args.table, args.name, args.scene)
        return
    sizes = args.sizes or (SIZES[:2] if args.quick else SIZES)
    env = {**os.environ, **MPI_ENV}
    rows = []
    # The meshes first, into the mesh cache (geometry.cache_path): the timed runs read them
    # (gmsh meshes on one rank, however many the run has).
    meshing = {}
    for size in sizes:
        done = subprocess.run([sys.executable, __file__, "--mesh", str(size),
                               "--scene", args.scene],
                              capture_output=True, text=True, env=env, check=True)
        meshing[size] = json.loads(done.stdout.strip().splitlines()[-1])
        print(meshing[size], flush=True)
    for size in sizes:
        for solver in args.solvers:
            for ranks in args.ranks:
                command = [sys.executable, __file__, "--one", str(size), solver,
                           "--scene", args.scene]
                if ranks > 1:
                    command = ["mpirun", "-n", str(ranks), *command]
                done = subprocess.run(command, capture_output=True, text=True, env=env)
                if done.returncode != 0:
                    print(f"{solver}, {ranks} rank(s), fine_size {size}: failed\n"
                          f"{done.stderr[-2000:]}", flush=True)
                    continue
                row = json.loads(done.stdout.strip().splitlines()[-1])
                row["gmsh_s"] = meshing[size]["mesh_s"]
                rows.append(row)
                print(row, flush=True)
    write(rows, args.table, args.name, args.scene)


def write(rows: list[dict], folder: Path, name: str = "scaling", case: str = "hertz") -> None:
    """The table, the fitted exponents, the speed-ups and the chart."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from contactdamage.post.tables import markdown, write_csv

    folder.mkdir(parents=True, exist_ok=True)
    write_csv(rows, folder / f"{name}.csv")
    serial = {(r["solver"], r["fine_size"]): r for r in rows if r["ranks"] == 1}
    for r in rows:
        base = serial.get((r["solver"], r["fine_size"]))
        r["speedup"] = base["wall_s"] / r["wall_s"] if base else math.nan
        r["per_newton_s"] = r["wall_s"] / r["newton"]
    cached = "gmsh_s" in rows[0]
    title = SCENES[case][3]
    lines = [f"# {title}: time and memory against size", "",
             "`benchmarks/scaling.py`, one process per case (" + (
                 "the mesh read from the mesh cache, which a serial build of each mesh filled "
                 "before the timed runs; mesh: the seconds of that build, gmsh's meshing "
                 "included unless the cache held the mesh already), " if cached else
                 "meshing, ") +
             "set-up and the load steps; fields and plots off). CPU: user + system seconds "
             "summed over the ranks; memory: peak resident set summed over the ranks. "
             "Speed-up: the serial wall time of the same case over this one's.", ""]
    lines += markdown(rows, {
        "solver": ("solver", ""), "ranks": ("ranks", "d"), "dofs": ("dofs", "d"),
        "newton": ("Newton", "d"), **({"gmsh_s": ("mesh (s)", ".1f")} if cached else {}),
        "wall_s": ("wall (s)", ".1f"), "cpu_s": ("CPU (s)", ".1f"),
        "speedup": ("speed-up", ".2f"), "rss_GB": ("memory (GB)", ".2f"),
        "kB_per_dof": ("kB / dof", ".2f"), "force_N": ("contact force (N)", ".6e"),
        "converged": ("converged", "")})
    direct = {(r["ranks"], r["fine_size"]): r for r in rows if r["solver"] == "MUMPS"}
    for solver, what in (("MUMPS-refactor", "a factorisation per Newton iteration: the exact "
                          "low-rank updates' baseline"), ("BoomerAMG", 'solver.linear_solver = '
                          '"amg"'), ("BoomerAMG-defaults", "hypre's defaults")):
        pairs = [(r, direct[r["ranks"], r["fine_size"]]) for r in rows
                 if r["solver"] == solver and (r["ranks"], r["fine_size"]) in direct]
        if pairs:
            lines += ["", f"Wall time of {solver} ({what}) over MUMPS, the same "
                      "ranks and size:", ""]
            lines += [f"- {r['dofs']} dofs, {r['ranks']} rank(s): "
                      f"{r['wall_s'] / base['wall_s']:.2f}" for r, base in pairs]
    lines += ["", "Fitted exponent p of time ~ dofs^p over the sizes of 5e4 dofs and more:", ""]
    fig, ax = plt.subplots(figsize=(6.5, 4.6), constrained_layout=True)
    for key in dict.fromkeys((r["solver"], r["ranks"]) for r in rows):
        mine = sorted((r for r in rows if (r["solver"], r["ranks"]) == key and r["converged"]),
                      key=lambda r: r["dofs"])
        large = [r for r in mine if r["dofs"] >= 5e4]
        lines.append(f"- {key[0]}, {key[1]} rank(s): wall p = {exponent(large, 'wall_s'):.2f}, "
                     f"CPU p = {exponent(large, 'cpu_s'):.2f}, wall per Newton iteration "
                     f"p = {exponent(large, 'per_newton_s'):.2f}")
        ax.loglog([r["dofs"] for r in mine], [r["wall_s"] for r in mine], marker="o",
                  ls="-" if key[1] == 1 else "--", label=f"{key[0]}, {key[1]} rank(s)")
    ax.set(xlabel="dofs", ylabel="wall time of the whole run (s)",
           title=f"{title}: time against size")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(folder / f"{name}.png", dpi=110)
    (folder / f"{name}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
