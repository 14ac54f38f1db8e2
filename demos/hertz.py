"""Hertz contact: an elastic cylinder pressed on a rigid plane, against the closed form.

Runs the built-in scene ``hertz`` (a quarter disk in plane strain, refined at the contact,
a pressure on its flat top), writes the results contract (``fields.xdmf`` holds
``contact_pressure`` and ``contact_gap``) and compares the contact half-width and peak
pressure with Hertz: ``a = sqrt(4 P R / (pi E*))``, ``p0 = 2 P / (pi a)``
(``contactdamage.studies.hertz``). ``--refinement`` runs the refinement study of
docs/contact.md instead (``make studies``) and writes ``<--table>/hertz_refinement.md``.

    python demos/hertz.py --method nitsche --theta 1 --gamma 100
    mpirun -n 2 python demos/hertz.py --method penalty --fine-size 6e-5
    python demos/hertz.py --refinement --table docs/results   # a few minutes
"""

import argparse

from mpi4py import MPI

from contactdamage.post.tables import write_markdown
from contactdamage.studies import hertz as study
from contactdamage.studies.options import add_folders, add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--method", choices=("penalty", "nitsche"), help="contact method")
parser.add_argument("--gamma", type=float, help="penalty / Nitsche parameter")
parser.add_argument("--theta", type=int, choices=(1, 0, -1), help="Nitsche variant")
parser.add_argument("--fine-size", type=float, help="element size at the contact (m)")
parser.add_argument("--refinement", action="store_true",
                    help="the refinement study: h = a / each of --divisions, penalty and "
                         "Nitsche, and the penalty's gamma at a / --gamma-division")
parser.add_argument("--divisions", type=int, nargs="+", help="(10 20 40 80)")
parser.add_argument("--gamma-division", type=int, help="(40)")
add_quick(parser, study.QUICK)
add_folders(parser, "results/hertz", "hertz_refinement.md")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
comm = MPI.COMM_WORLD

if args.refinement:
    lines = study.refinement_table(vars(args), comm)
    if comm.rank == 0:
        write_markdown(["# Hertz, cylinder on a rigid plane: errors under refinement", "",
                        "Written by `demos/hertz.py --refinement` (docs/contact.md reads it): "
                        "errors against Hertz of penalty and Nitsche (theta = 1) at gamma = "
                        "100, then of the penalty's gamma at h = "
                        f"a/{args.gamma_division}; h is the element size at the contact.", "",
                        *lines],
                       args.table / "hertz_refinement.md")
else:
    # Mesh, problem, load steps, results: what ``contactdamage run hertz`` does, kept open
    # so that the nodal contact pressures can be read at the end.
    problem, result = study.run(vars(args), args.out, comm,
                                log=lambda line: comm.rank == 0 and print(line, flush=True))
    lines = study.report(problem)  # collective: on every rank
    if comm.rank == 0:
        print("\n".join(lines))
        print(f"results in {args.out}")
