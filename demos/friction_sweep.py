"""Thesis scene 2: two eccentric concrete blocks in Coulomb contact, a friction sweep.

Runs the built-in scene ``eccentric_blocks`` (the upper block eccentric on the lower one,
a uniform pressure on top, Coulomb friction mu between the blocks and on the rigid base)
for every friction coefficient and model, each into its own results folder (fields.xdmf
for ParaView, history.csv, summary.json, contact_nodes.csv, damage.png). Writes the tables
of the thesis's VI.1 (local) and VI.2 (nonlocal) with the sliding zones, and the
interface tractions against the Coulomb limit (the thesis's fig. VI.9); the study is
``contactdamage.studies.friction_sweep``.

    python demos/friction_sweep.py                     # 8 runs, about a minute
    python demos/friction_sweep.py --quick             # coarse mesh, seconds
    mpirun -n 2 python demos/friction_sweep.py --mu 0.1
"""

import argparse
from pathlib import Path

from mpi4py import MPI

from contactdamage.studies import friction_sweep as study
from contactdamage.studies.options import add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--mu", type=float, nargs="+", default=list(study.MUS))
parser.add_argument("--models", nargs="+", default=list(study.MODELS),
                    choices=("local", "gradient", "integral"))
parser.add_argument("--mesh-size", type=float, help="element size (m; the scene's 0.025)")
parser.add_argument("--steps", type=int, help="number of load steps (the scene's)")
add_quick(parser, study.QUICK)
parser.add_argument("--out", type=Path, default=Path("results/friction_sweep"))
parser.add_argument("--table", type=Path,
                    help="folder of friction_sweep.{csv,md,png} (default: --out; make demos "
                         "gives docs/results)")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
rank0 = MPI.COMM_WORLD.rank == 0

rows, interfaces = [], {}
for model in args.models:
    for mu in args.mu:
        row, interfaces[model, mu] = study.run(model, mu, args.out / f"{model}_mu{mu:g}",
                                               vars(args))
        rows.append(row)
        if rank0:
            print(study.progress(row), flush=True)

if rank0:
    table = args.table or args.out
    print("\n".join(study.write_tables(rows, interfaces, table)))
    print(f"tables and figure in {table.resolve()}; runs in {args.out.resolve()}")
