"""Mesh objectivity: the notched bar in tension, local against nonlocal Mazars damage.

Three meshes h = l_c/2, l_c/4, l_c/8 in the band where damage localises, for each of the
local, gradient-enhanced and integral models. The local model's peak load and damage band
follow the mesh; the nonlocal models converge to a band of finite width
(``contactdamage.studies.objectivity``). Writes ``<--table>/objectivity.csv`` and ``.md``,
force-displacement curves and damage profiles.

    python demos/objectivity.py                 # all three meshes (a few minutes)
    python demos/objectivity.py --levels 2      # the two coarsest only (quick)
"""

import argparse

from mpi4py import MPI

from contactdamage.studies import objectivity as study
from contactdamage.studies.options import add_folders, add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--levels", type=int, help="meshes h = l_c/2 ... l_c/2^levels (3)")
parser.add_argument("--models", default=",".join(study.MODELS))
add_quick(parser, study.QUICK)
add_folders(parser, "results/objectivity", "objectivity.{csv,md,png}")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
models = args.models.split(",")
rank0 = MPI.COMM_WORLD.rank == 0

rows, curves, profiles = [], {}, {}
for model in models:
    for level in range(1, args.levels + 1):
        row, curves[model, level], profiles[model, level] = study.run(
            model, level, args.out / f"{model}-h{level}")
        rows.append(row)
        if rank0:
            print({k: (round(v, 6) if isinstance(v, float) else v) for k, v in row.items()},
                  flush=True)

if rank0:
    print("\n".join(study.write_tables(rows, curves, profiles, models, args.levels,
                                       args.table)))
