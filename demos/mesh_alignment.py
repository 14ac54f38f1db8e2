"""Thesis scene 3: mesh alignment, the eccentric blocks on left and right diagonal meshes.

Runs the built-in scene ``eccentric_blocks`` (the upper block eccentric on the lower one,
a uniform pressure on top, Coulomb friction mu = 0.5 between the blocks and on the rigid
base) on two structured triangle meshes of the same vertices whose diagonals all lean
left (``\\``) or right (``/``), for the local and the gradient model. Writes the thesis's
tables VI.3 and VI.4 (converged, staggered iterations, D_max, stress maxima) with, for
each mesh, the direction of its main damage band, and for each model the difference of
its left and right damage fields on a common grid: the mesh's share of the result, which
a nonlocal model should shrink (``contactdamage.studies.mesh_alignment``). Tables and the
four damage maps go to ``<--table>/mesh_alignment.{csv,md,png}``.

    python demos/mesh_alignment.py            # 4 runs, about 20 s
    python demos/mesh_alignment.py --quick    # mesh size 0.05 m, 5 steps: what the tests pin
    mpirun -n 2 python demos/mesh_alignment.py
"""

import argparse

from mpi4py import MPI

from contactdamage.studies import mesh_alignment as study
from contactdamage.studies.options import add_folders, add_quick, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--models", nargs="+", default=list(study.MODELS),
                    choices=("local", "gradient", "integral"))
parser.add_argument("--value", type=float, help="pressure on top (Pa; 20e6)")
parser.add_argument("--mesh-size", type=float, help="element size (m; the scene's 0.025)")
parser.add_argument("--steps", type=int, help="number of load steps (the scene's)")
add_quick(parser, study.QUICK)
parser.add_argument("--band", type=float,
                    help="main band: the cells above this fraction of the mesh's D_max (0.25)")
parser.add_argument("--grid", type=int, help="grid nodes along the width (201)")
add_folders(parser, "results/mesh_alignment", "mesh_alignment.{csv,md,png}")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
rank0 = MPI.COMM_WORLD.rank == 0

rows, fields, bands = [], {}, {}
for model in args.models:
    for diagonal in study.DIAGONALS:
        scene, summary, field = study.run(model, diagonal, args.out / f"{model}_{diagonal}",
                                          vars(args))
        main, band = study.main_band(field, args.band)
        fields[model, diagonal], bands[model, diagonal] = field, band
        rows.append(study.row(model, diagonal, summary, field, main, band))
        if rank0:
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()},
                  flush=True)

if rank0:
    differences = study.differences(fields, bands, args.models, args.grid)
    # The last scene's mesh size: all four have the same.
    study.write_tables(rows, differences, fields, bands, vars(args), scene.geometry.mesh_size,
                       args.table)
    print(f"tables and figure in {args.table.resolve()}; runs in {args.out.resolve()}")
