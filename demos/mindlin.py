"""Cattaneo-Mindlin: the stick zone of a cylinder pressed, then sheared, on a flat.

Default: the built-in ``mindlin`` scene, a concrete half disk on a block of the same
concrete (two bodies, where the formula is exact). ``--rigid``: the ``hertz`` half disk on a
rigid plane, which moves along +x (there the normal and tangential problems couple). In
both, the flat top is lowered by ``--approach`` over load factor 0 to 0.5 (the normal load
P, measured), then the top (or the plane) is shifted by ``--shift`` over 0.5 to 1 (the
tangential load Q, measured). Each step prints P, Q / (mu P), the contact half-width a
against Hertz and the stick ratio c / a against sqrt(1 - Q / (mu P)); ``--profile`` prints
the final tangential traction against the analytic one (``contactdamage.studies.mindlin``).

    .venv/bin/python demos/mindlin.py                      # a / 12, a few seconds
    .venv/bin/python demos/mindlin.py --fine-size 1.25e-4  # a / 48
    .venv/bin/python demos/mindlin.py --rigid              # on a rigid plane

See docs/contact.md (Cattaneo-Mindlin) for what the numbers show.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.studies import mindlin as study
from contactdamage.studies.options import add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--rigid", action="store_true", default=None,
                    help="on a rigid plane, not a block")
parser.add_argument("--frictionless-normal-stage", action="store_true", default=None,
                    help="friction only from load factor 0.5 on (contact.friction_from)")
parser.add_argument("--method", choices=("penalty", "nitsche"), help="(penalty)")
parser.add_argument("--mu", type=float, help="(0.5)")
parser.add_argument("--approach", type=float, help="top lowered by (m; 5.6e-4)")
parser.add_argument("--shift", type=float, help="tangential shift (m; 3e-4)")
parser.add_argument("--fine-size", type=float, help="element size at the contact (m; 5e-4)")
parser.add_argument("--steps", type=int, help="(8)")
add_quick(parser, study.QUICK)
parser.add_argument("--set", action="append", default=[], help="more KEY=VALUE overrides")
parser.add_argument("--profile", action="store_true",
                    help="print x, p, t_T and the analytic traction at the contact nodes")
parser.add_argument("--table", type=Path, default=Path("results/mindlin"),
                    help="write the steps as <TABLE>.csv, .md and the profile as .png "
                         "(make demos: docs/results/mindlin)")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
rank0 = MPI.COMM_WORLD.rank == 0

problem, result, rows = study.run(
    vars(args), *args.set, on_row=lambda row, _: rank0 and print(study.progress(row), flush=True))
if rank0:
    print(result.reason, f"({problem.num_dofs()} dofs)")

profile = study.final_profile(problem, args.mu)
if args.profile and rank0:
    for i in np.argsort(profile["x"]):
        if profile["p"][i] > 0:
            print(f"{profile['x'][i]: .4e}  p {profile['p'][i]:.4e}  |t| "
                  f"{abs(profile['t'][i]):.4e}  Cattaneo-Mindlin {profile['exact'][i]:.4e}")
if args.table and rank0:
    study.write_tables(rows, profile, args.mu, problem.num_dofs(),
                       f"demos/mindlin.py {' '.join(sys.argv[1:])}", args.table)
