"""Hertz contact: an elastic cylinder pressed on a rigid plane, against the closed form.

Runs the built-in scene ``hertz`` (a quarter disk in plane strain, refined at the contact,
a pressure on its flat top), writes the results contract (``fields.xdmf`` holds
``contact_pressure`` and ``contact_gap``) and compares the contact half-width and peak
pressure with Hertz: ``a = sqrt(4 P R / (pi E*))``, ``p0 = 2 P / (pi a)``
(``contactdamage.studies.hertz``).

    python demos/hertz.py --method nitsche --theta 1 --gamma 100
    mpirun -n 2 python demos/hertz.py --method penalty --fine-size 6e-5
"""

import argparse
from pathlib import Path

from mpi4py import MPI

from contactdamage.studies import hertz as study
from contactdamage.studies.options import add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--method", choices=("penalty", "nitsche"), help="contact method")
parser.add_argument("--gamma", type=float, help="penalty / Nitsche parameter")
parser.add_argument("--theta", type=int, choices=(1, 0, -1), help="Nitsche variant")
parser.add_argument("--fine-size", type=float, help="element size at the contact (m)")
add_quick(parser, study.QUICK)
parser.add_argument("--out", type=Path, default=Path("results/hertz"), help="results folder")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
comm = MPI.COMM_WORLD

# Mesh, problem, load steps, results: what ``contactdamage run hertz`` does, kept open so
# that the nodal contact pressures can be read at the end.
problem, result = study.run(vars(args), args.out, comm,
                            log=lambda line: comm.rank == 0 and print(line, flush=True))
lines = study.report(problem)  # collective: on every rank
if comm.rank == 0:
    print("\n".join(lines))
    print(f"results in {args.out}")
