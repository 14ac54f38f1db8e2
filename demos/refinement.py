"""Thesis scene 4: mesh refinement at the contact zone, triangles and quadrilaterals.

The thesis (fig. V.13, V.14) refines the mesh at a contact and watches D_max: triangles
237 -> 617 elements, D_max 0.19 -> 0.21; quadrilaterals 180 -> 500, 0.27 -> 0.31. Here,
for the local and the gradient model, the triangles of ``eccentric_blocks`` refined at the
blocks' interface then everywhere, and the quadrilaterals of ``block_compression_friction``
refined uniformly (``contactdamage.studies.refinement`` says why). Writes
``<--table>/refinement.{csv,md}``.

    python demos/refinement.py            # 14 runs, about a minute
    python demos/refinement.py --quick    # coarser meshes, 5 steps: what the tests pin
    mpirun -n 2 python demos/refinement.py
"""

import argparse

from mpi4py import MPI

from contactdamage.studies import refinement as study
from contactdamage.studies.options import add_folders, add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--models", nargs="+", default=list(study.MODELS),
                    choices=("local", "gradient", "integral"))
parser.add_argument("--tri-size", type=float, help="triangles' coarse h (m; 0.05)")
parser.add_argument("--quad-size", type=float, help="quadrilaterals' coarse h (m; 0.1)")
parser.add_argument("--quad-value", type=float,
                    help="block_compression_friction's top displacement (m; -1e-3)")
parser.add_argument("--steps", type=int, help="load steps (10)")
add_quick(parser, study.QUICK)
add_folders(parser, "results/refinement", "refinement.{csv,md}")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
rank0 = MPI.COMM_WORLD.rank == 0

rows = []
for model in args.models:
    coarse = {}
    for case in study.cases(vars(args)):
        summary = study.run(case, model, args.steps, args.out / study.folder_name(case, model))
        coarse.setdefault((case.cell, case.scene), summary)
        rows.append(study.row(case, model, summary, coarse[case.cell, case.scene]))
        if rank0:
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()},
                  flush=True)

if rank0:
    study.write_tables(rows, vars(args), args.table)
