"""Mesh alignment, measured: a symmetric two-block scene on left and right diagonal meshes.

A narrower block (0.5 m x 0.5 m) pressed centrally on a 1 m x 1 m block, both concrete
(compression set, plane stress), frictionless penalty contact on a matched interface,
imposed shortening of the top. The scene is symmetric about x = 0.5, so any left-right
asymmetry of the damage is the mesh's doing. For the local and the gradient model, on the
``diagonal = "left"`` and ``"right"`` meshes, it reports D_max, the asymmetry of D about
x = 0.5, the orientation of the damaged zone in each half (D > 0.3), and the left field
against the mirrored right one (``contactdamage.studies.alignment_probe``). Writes
``<--table>/alignment_probe.md``.

    python demos/alignment_probe.py                  # mesh_size 0.05 (about a minute)
    python demos/alignment_probe.py --mesh-size 0.025
"""

import argparse

from mpi4py import MPI

from contactdamage.studies import alignment_probe as study
from contactdamage.studies.options import add_folders, add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--mesh-size", type=float, help="element size (m; 0.05)")
parser.add_argument("--value", type=float, help="final top displacement (m; -8e-4)")
parser.add_argument("--steps", type=int, help="(16)")
parser.add_argument("--threshold", type=float, help="damaged zone: D above it (0.3)")
add_quick(parser, study.QUICK)
add_folders(parser, "results/alignment_probe", "alignment_probe.md")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)

summaries, fields = {}, {}
for model in study.MODELS:
    for diagonal in study.DIAGONALS:
        summaries[model, diagonal], fields[model, diagonal] = study.run(
            model, diagonal, args.out / f"{model}_{diagonal}", vars(args))

if MPI.COMM_WORLD.rank == 0:
    study.write_table(study.rows(summaries, fields, study.MODELS, args.threshold), vars(args),
                      args.table)
