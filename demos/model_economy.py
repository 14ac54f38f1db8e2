"""Model no more than a scene needs: what each built-in scene instantiates, and its cost.

For every built-in scene (on a coarse mesh, see ``contactdamage.studies.economy.COARSE``)
and a few variants that switch a piece of physics off or on, build the mesh and the problem
and report: displacement dofs, quadrature points, the nonlocal field (and its size), the
contact pairs (rigid obstacle or second body), friction terms, Newton's damage tangent,
the number of compiled forms; then the wall time of the build (first, which compiles the
forms unless they are cached, and again with the forms cached) and of a short run: the
scene's first two nominal load steps. Writes ``<--table>/model_economy.md`` and
``.csv``; also runs under ``mpirun``.

    python demos/model_economy.py               # coarse meshes, all scenes and variants
    python demos/model_economy.py --full        # the scenes' own meshes
    python demos/model_economy.py --quick       # the built-in scenes only
    python demos/model_economy.py --scenes hertz,two_blocks --no-variants
"""

import argparse
import logging

from mpi4py import MPI

from contactdamage.studies import economy as study
from contactdamage.studies.options import add_folders, add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--full", action="store_true", default=None,
                    help="the scenes' own meshes")
parser.add_argument("--scenes", default="", help="comma-separated built-in scenes (all)")
parser.add_argument("--no-variants", dest="variants", action="store_const", const=False,
                    help="the built-in scenes only")
add_quick(parser, study.QUICK)
add_folders(parser, None, "model_economy.{csv,md}")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
comm = MPI.COMM_WORLD
logging.disable(logging.INFO)  # the JIT build of FFCx forms logs every compiler call

rows = []
for label, spec, overrides in study.cases(args.scenes.split(",") if args.scenes else None,
                                          args.variants, args.full):
    row = study.measure(label, spec, overrides, comm)
    rows.append(row)
    if comm.rank == 0:
        print(f"{label:34s} {row['displacement_dofs']:6d} dofs  {row['forms']:2d} forms  "
              f"build {row['build_s']:.2f} s  run {row['run_s']:.2f} s", flush=True)

if comm.rank == 0:
    study.write_tables(rows, comm.size, args.full, args.table)
    print(f"wrote {args.table / 'model_economy.md'} and .csv")
