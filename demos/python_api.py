"""The Python API: a punch of your own, changed by key, run with a live line per step, and
its punch force against the indentation plotted from the arrays the run returns.

    .venv/bin/python demos/python_api.py                  # R = 50 mm, about 30 s
    .venv/bin/python demos/python_api.py --quick          # a 12.5 mm mesh, about 15 s
    .venv/bin/python demos/python_api.py --set contact.1.radius=0.08

See docs/api.md.
"""

import argparse
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage import api
from contactdamage.studies.options import add_quick, scene_overrides, settle

QUICK = {"mesh_size": 0.0125}
parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--mesh-size", type=float, help="element size (m; the scene's)")
add_quick(parser, QUICK)
parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scene override, as for contactdamage run")
parser.add_argument("--out", type=Path, default=Path("results/python_api"))
args = settle(parser.parse_args(), {"mesh_size": None}, QUICK)

# A scene: the built-in punch, changed with the dotted keys of --set.
overrides = ["output.plots=false", *scene_overrides(vars(args))]
scene = api.scene("punch", *overrides, *args.set)


def live(record) -> None:
    """Called after each converged step: a console line (a live plot would go here)."""
    if MPI.COMM_WORLD.rank == 0 and record.step % 10 == 0:
        print(f"step {record.step:3d}  indentation {1e3 * abs(record.displacement):6.3f} mm  "
              f"force {record.force / 1e3:8.1f} kN/m  D_max {record.D_max:.3f}")


results = api.run(scene, args.out, on_step=live)
h = results.history
print(f"{'converged' if results.converged else 'stopped'}: {results.summary['reason']}")
print(f"peak force {results.summary['peak_force'] / 1e3:.1f} kN/m, "
      f"final damage field on {len(results.fields()['D'])} cells")

if MPI.COMM_WORLD.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    # from the unloaded start (step 0, not a row of the history)
    ax.plot(1e3 * np.r_[0.0, abs(h["displacement"])], np.r_[0.0, h["force"]] / 1e3, ".-")
    ax.set(xlabel="indentation (mm)", ylabel="punch force (kN/m)",
           title=f"punch, R = {1e3 * scene.contacts[1].radius:g} mm")
    fig.tight_layout()
    fig.savefig(args.out / "punch_force.png", dpi=120)
    print(f"plot: {args.out / 'punch_force.png'}")
