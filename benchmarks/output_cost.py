"""Benchmark: cost of writing the results of one step, for runs of 10, 100 and 1000 steps.

Times ``ResultsWriter.write_step`` (history row, cell means, gathers, the step's ``.h5``,
``fields.xdmf`` append) on a real problem whose state is left as it is (no solve:
only the output is measured), and separately the file part (``TimeSeriesFile.write_step``).
The first and the last ten steps of each run tell whether the cost grows with the number of
steps. Writes ``benchmarks/results/output_cost.md``; not a test.

    python benchmarks/output_cost.py [--mesh-size 0.05]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.geometry import build_mesh
from contactdamage.output import ResultsWriter
from contactdamage.problem import DamageProblem
from contactdamage.scene import load_scene
from contactdamage.stepping import StepRecord
from contactdamage.xdmf import TimeSeriesFile

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--mesh-size", type=float, default=0.05)
parser.add_argument("--steps", type=int, nargs="+", default=[10, 100, 1000])
args = parser.parse_args()
comm = MPI.COMM_WORLD

scene = load_scene("block_compression", [f"geometry.mesh_size={args.mesh_size}",
                                         "output.plots=false"])
problem = DamageProblem(scene, build_mesh(scene.geometry, comm, gdim=2))
num_cells = problem.mesh.topology.index_map(2).size_global

# The file part, timed inside the writer without changing it.
file_times: list[float] = []
original = TimeSeriesFile.write_step


def timed_write_step(self, *a, **k):
    t0 = time.perf_counter()
    original(self, *a, **k)
    file_times.append(time.perf_counter() - t0)


TimeSeriesFile.write_step = timed_write_step
rows = []
for n in args.steps:
    folder = Path(comm.bcast(tempfile.mkdtemp(prefix="cd-bench-") if comm.rank == 0 else None))
    writer = ResultsWriter(folder, problem)
    file_times.clear()
    times = []
    for step in range(1, n + 1):
        record = StepRecord(step=step, load_factor=step / n, displacement=0.0, force=0.0,
                            staggered_iterations=1, snes_iterations=1, D_max=0.0,
                            wall_time_s=0.0)
        comm.barrier()
        t0 = time.perf_counter()
        writer.write_step(record)
        times.append(time.perf_counter() - t0)
    times = np.array(times) * 1e3
    files = np.array(file_times[1:]) * 1e3 if comm.rank == 0 else np.zeros(1)  # [0]: t = 0
    if comm.rank == 0:
        h5 = sum(f.stat().st_size for f in (folder / "fields").iterdir()) / 1e6
        xml = (folder / "fields.xdmf").stat().st_size / 1e6
        rows.append((n, times[:10].mean(), times[-10:].mean(), times.mean(),
                     files[:10].mean(), files[-10:].mean(), h5, xml))
        print(f"{n:5d} steps: {times[:10].mean():.2f} ms first 10, "
              f"{times[-10:].mean():.2f} ms last 10; files {files[-10:].mean():.2f} ms",
              flush=True)
        import shutil

        shutil.rmtree(folder)
    comm.barrier()
problem.destroy()

if comm.rank == 0:
    out = Path(__file__).parent / "results" / "output_cost.md"
    lines = [f"# Output cost per step (block, {num_cells} cells, 13 fields, "
             f"{comm.size} rank(s))", "",
             "`write_step`: history row, cell means, gathers and files; `files`: the "
             "step's `fields/step_<n>.h5` and the `fields.xdmf` append alone. Milliseconds.", "",
             "| steps | write_step, first 10 | write_step, last 10 | write_step, mean "
             "| files, first 10 | files, last 10 | fields/ (MB) | fields.xdmf (MB) |",
             "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {n} | {a:.2f} | {b:.2f} | {c:.2f} | {d:.2f} | {e:.2f} | {h:.1f} | {x:.2f} |"
              for n, a, b, c, d, e, h, x in rows]
    out.write_text("\n".join(lines) + "\n")
    print(f"written {out}")
