"""Benchmark: the integral model's memory and time, its weights stored or evaluated on the fly.

At a fixed internal length the integral model's weights grow as the square of the point
count (each point has (l_c / h)^2 neighbours). The averager stores them while they fit in
``model.integral_memory`` (GB per rank) and evaluates them in every average beyond
(contactdamage/gaussian_weights.py). On the built-in notched bar (l_c = 20 mm), refined to
``geometry.mesh_size``, each case in a process of its own so that its peak memory is its own:

* ``averager`` rows: the mesh, then one ``IntegralAverager`` (build time, peak resident
  memory over the mesh's own, the median of 3 averages);
* ``run`` rows: the whole scene as a user runs it (fields and plots off), stored and on the
  fly: wall time, peak memory and the peak force, which must agree.

``--baseline DIR`` adds the averager rows of another checkout (``git worktree add DIR
<commit>``), measured in the same run: the KD-tree build this module replaced. Writes
``benchmarks/results/integral_memory.{csv,md}``; not a test.

    python benchmarks/integral_memory.py [--quick] [--baseline DIR]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SIZES = (2.5e-3, 1.25e-3, 6.25e-4, 4e-4)  # geometry.mesh_size of the notched bar (m)
RUN_SIZES = (2.5e-3, 1.25e-3)
MODES = {"stored": 1e3, "on the fly": 0.0}  # model.integral_memory (GB per rank)
# Peak bytes a weight of a stored build takes (measured at 1.25 mm), and what this machine
# has to spare for one: a case that would need more is not run.
STORED_BYTES, BASELINE_BYTES, MACHINE_GB = 13.0, 86.0, 16.0


def _peak_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9


def averager(size: float, memory: float | None) -> dict:
    """Build one averager on the notched bar's mesh (``memory``: its ``memory_limit``, not
    passed to a checkout whose averager has none, the baseline's)."""
    import inspect

    import numpy as np

    from mpi4py import MPI

    from contactdamage.geometry import build_mesh
    from contactdamage.nonlocal_ import IntegralAverager
    from contactdamage.problem import quadrature_degree
    from contactdamage.scene import load_scene

    scene = load_scene("notched_bar", ['model.regularisation="integral"',
                                       f"geometry.mesh_size={size}"])
    data = build_mesh(scene.geometry, MPI.COMM_WORLD)
    qdeg = quadrature_degree(data.mesh.topology.cell_name(), scene.model.degree)
    before = _peak_gb()
    kwargs = {}
    if "memory_limit" in inspect.signature(IntegralAverager).parameters:
        kwargs["memory_limit"] = memory
    start = time.perf_counter()
    averager = IntegralAverager(data.mesh, data.cell_tags, scene.model.length, qdeg, **kwargs)
    build = time.perf_counter() - start
    values = np.random.default_rng(0).random(averager.coordinates.shape[0])
    times = []
    for _ in range(3):
        start = time.perf_counter()
        result = averager.average(values)
        times.append(time.perf_counter() - start)
    return {"points": averager.num_points, "weights": averager.num_nonzeros,
            "stored": getattr(averager, "stored", True), "build_s": build,
            "average_s": float(np.median(times)), "memory_GB": _peak_gb() - before,
            "checksum": float(result.sum())}


def run(size: float, memory: float) -> dict:
    """The notched bar, integral model, as a user runs it."""
    from mpi4py import MPI

    from contactdamage.run import run_scene
    from contactdamage.scene import load_scene

    scene = load_scene("notched_bar", ['model.regularisation="integral"',
                                       f"geometry.mesh_size={size}",
                                       f"model.integral_memory={memory}",
                                       "output.fields=false", "output.plots=false"])
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        summary = run_scene(scene, Path(tmp) / "run", MPI.COMM_WORLD, quiet=True)
        wall = time.perf_counter() - start
    return {"dofs": summary["num_dofs"], "steps": summary["steps"],
            "staggered_its": summary["staggered_iterations"], "wall_s": wall,
            "memory_GB": _peak_gb(), "peak_force_N": summary["peak_force"],
            "converged": summary["converged"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="the two coarsest sizes only")
    parser.add_argument("--baseline", type=Path, help="a checkout to measure beside this one")
    parser.add_argument("--table", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        case = json.loads(args.one)
        task = averager if case.pop("what") == "averager" else run
        print(json.dumps(task(**case)), flush=True)
        return
    sizes = SIZES[:2] if args.quick else SIZES
    code = {"this checkout": None}
    if args.baseline:
        code["baseline"] = args.baseline.resolve()
    rows = []
    for size in sizes:
        # On the fly first: it gives the number of weights, which says what else fits.
        first = _child({"what": "averager", "size": size, "memory": MODES["on the fly"]}, None,
                       {"code": "this checkout", "mode": "on the fly"})
        rows.append(first)
        weights = first.get("weights", 0)
        for source, path in code.items():
            row = {"what": "averager", "code": source, "mode": "stored",
                   "mesh_size_mm": size * 1e3, "weights": weights}
            needs = weights * (BASELINE_BYTES if path else STORED_BYTES) / 1e9
            if needs > MACHINE_GB:
                rows.append({**row, "note": f"not run: about {needs:.0f} GB"})
                continue
            case = {"what": "averager", "size": size, "memory": MODES["stored"]}
            rows.append(_child(case, path, row))
    for size in RUN_SIZES[:len(sizes)]:
        for mode, memory in MODES.items():
            rows.append(_child({"what": "run", "size": size, "memory": memory}, None,
                               {"code": "this checkout", "mode": mode}))
    write(rows, args.table, args.baseline)


def _child(case: dict, path: Path | None, labels: dict) -> dict:
    """Run one case in a process of its own; its row, or a row saying it failed."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    if path is not None:
        env["PYTHONPATH"] = str(path)
    command = [sys.executable, __file__, "--one", json.dumps(case)]
    done = subprocess.run(command, capture_output=True, text=True, env=env)
    row = {"what": case["what"], "mesh_size_mm": case["size"] * 1e3, **labels}
    if done.returncode != 0:
        row["note"] = f"failed: {done.stderr.strip().splitlines()[-1:]}"
    else:
        row.update(json.loads(done.stdout.strip().splitlines()[-1]))
    print(row, flush=True)
    return row


def write(rows: list[dict], folder: Path, baseline: Path | None) -> None:
    from contactdamage.post.tables import markdown, write_csv, write_markdown

    keys = list(dict.fromkeys(k for row in rows for k in row))
    write_csv([{k: row.get(k) for k in keys} for row in rows], folder / "integral_memory.csv")
    for row in rows:
        if row.get("weights") and row.get("memory_GB") is not None:
            row["bytes_per_weight"] = row["memory_GB"] * 1e9 / row["weights"]
        if row.get("points") and row.get("memory_GB") is not None:
            row["kB_per_point"] = row["memory_GB"] * 1e6 / row["points"]
    commit = ""
    if baseline:
        commit = subprocess.run(["git", "-C", str(baseline), "log", "-1", "--format=%h"],
                                capture_output=True, text=True).stdout.strip()
        commit = f"; baseline: commit {commit}, the KD-tree build"
    lines = ["# The integral model's memory: weights stored or evaluated on the fly", "",
             f"`benchmarks/integral_memory.py`, 1 rank, one process per case{commit}, "
             "measured in the same run. The built-in notched bar "
             "(l_c = 20 mm, cut-off 3 l_c), refined to the mesh size. Memory: the peak "
             "resident set over the mesh's own (averager rows) or of the whole process "
             "(run rows).", "", "## The averager alone", ""]
    lines += markdown([r for r in rows if r["what"] == "averager"], {
        "code": ("code", "s"), "mode": ("weights are", "s"), "mesh_size_mm": ("h (mm)", "g"),
        "points": ("points", "d"), "weights": ("weights", ".3g"),
        "build_s": ("build (s)", ".2f"), "average_s": ("one average (s)", ".3f"),
        "memory_GB": ("memory (GB)", ".3f"), "bytes_per_weight": ("B / weight", ".1f"),
        "kB_per_point": ("kB / point", ".2f"), "note": ("", "s")})
    lines += ["", "## The scene as a user runs it", ""]
    lines += markdown([r for r in rows if r["what"] == "run"], {
        "mode": ("weights are", "s"), "mesh_size_mm": ("h (mm)", "g"), "dofs": ("dofs", "d"),
        "steps": ("steps", "d"), "staggered_its": ("sweeps", "d"),
        "wall_s": ("wall (s)", ".2f"), "memory_GB": ("memory (GB)", ".3f"),
        "peak_force_N": ("peak force (N)", ".6g"), "converged": ("converged", ""),
        "note": ("", "s")})
    write_markdown(lines, folder / "integral_memory.md")


if __name__ == "__main__":
    main()
