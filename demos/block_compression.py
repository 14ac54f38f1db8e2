"""Thesis scene 1: a 1 m concrete block in plane stress, compressed or pulled on a rigid base.

Runs the built-in scenes ``block_compression`` and ``block_tension`` (on rollers) and
``block_compression_friction`` (on a frictional rigid plane, mu = 0.5), each into its own
results folder (``fields.xdmf`` for ParaView, ``history.csv``, ``summary.json``, plots), and
compares the peak stress with the Mazars threshold and D_max with the thesis's
(``contactdamage.studies.block``). Writes ``<--table>/block.{csv,md}``.

    python demos/block_compression.py                        # the three scenes, ~30 s
    python demos/block_compression.py --scenes block_tension
    mpirun -n 2 python demos/block_compression.py --mesh-size 0.05
"""

import argparse

from mpi4py import MPI

from contactdamage.studies import block
from contactdamage.studies.options import add_folders, add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--scenes", nargs="+", default=list(block.SCENES), choices=block.SCENES)
parser.add_argument("--mesh-size", type=float, help="element size (m; the scene's)")
parser.add_argument("--steps", type=int, help="number of load steps (the scene's)")
add_quick(parser, block.QUICK)
add_folders(parser, "results", "block.{csv,md}")
args = settle(parser.parse_args(), block.DEFAULT, block.QUICK)

# The scene files hold everything; the command-line options only override them.
rows = [block.run(name, args.out / name, vars(args), quiet=False) for name in args.scenes]

if MPI.COMM_WORLD.rank == 0:
    print("\n".join(block.write_tables(rows, args.table, args.out)))
    print(f"results: {args.out.resolve()}/<scene> (open fields.xdmf in ParaView)")
