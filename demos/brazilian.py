"""Thesis scene 5: the Brazilian splitting test (NF P 18-408), local against nonlocal.

Runs the built-in scene ``brazilian`` (a quarter of the cylinder's section on a bearing
strip, plane strain): once elastic, to check the tensile stress at the centre against
2P/(pi D L); then with Mazars damage for each model, to see where it fails: under the
load (crushing, the local model) or along the loaded diameter (splitting, the nonlocal
one). Reports the peak load, the splitting tensile strength 2 P_peak / (pi D L) against the
material's tensile strength E kappa0, and where D_t > 0.9 lies along the loaded diameter
(``contactdamage.studies.brazilian``).

    python demos/brazilian.py                      # a few minutes
    python demos/brazilian.py --models gradient
    python demos/brazilian.py --quick              # the tests' coarser mesh
"""

import argparse

from mpi4py import MPI

from contactdamage import api
from contactdamage.studies import brazilian as study
from contactdamage.studies.options import add_folders, add_quick, scene_overrides, settle

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--models", nargs="+", default=list(study.MODELS),
                    choices=("local", "gradient", "integral"))
parser.add_argument("--mesh-size", type=float, help="element size (m; the scene's 4 mm)")
parser.add_argument("--fine-size", type=float, help="element size at the strip (m)")
parser.add_argument("--steps", type=int, help="number of load steps (the scene's 30)")
parser.add_argument("--set", action="append", default=[], help="more KEY=VALUE overrides")
add_quick(parser, study.QUICK)
add_folders(parser, "results/brazilian", "brazilian.{csv,md,png}")
args = settle(parser.parse_args(), study.DEFAULT, study.QUICK)
comm = MPI.COMM_WORLD

# Elastic: the stress along the loaded diameter (x = 0), over its central quarter.
scene = study.elastic_scene(*scene_overrides(vars(args)), *args.set)
ratio = study.centre_stress_ratio(scene, api.run(scene, args.out / "elastic"))
if comm.rank == 0:
    print(f"elastic: sigma_xx at the centre / (2P / (pi D L)) = {ratio.min():.4f} to "
          f"{ratio.max():.4f} over the central quarter of the loaded diameter", flush=True)

# With damage, each model: where does it fail?
rows, maps = [], {}
for model in args.models:
    scene, summary, maps[model] = study.run(model, args.out / model, vars(args), *args.set)
    rows.append(study.row(model, scene, summary, maps[model]))
    if comm.rank == 0:
        print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()},
              flush=True)

if comm.rank == 0:
    print("\n".join(study.write_tables(ratio, rows, maps, scene.geometry.radius, args.table)))
