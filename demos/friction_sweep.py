"""Thesis scene 2: two eccentric concrete blocks in Coulomb contact, a friction sweep.

Runs the built-in scene ``eccentric_blocks`` (the upper block eccentric on the lower one,
a uniform pressure on top, Coulomb friction mu between the blocks and on the rigid base)
for every friction coefficient and model, each into its own results folder (fields.xdmf
for ParaView, history.csv, summary.json, contact_nodes.csv, damage.png). Writes the tables
of the thesis's VI.1 (local) and VI.2 (nonlocal) with the sliding zones, and the
interface tractions against the Coulomb limit (the thesis's fig. VI.9).

    python demos/friction_sweep.py                     # 8 runs, about a minute
    python demos/friction_sweep.py --quick             # coarse mesh, seconds
    mpirun -n 2 python demos/friction_sweep.py --mu 0.1
"""

import argparse
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.post.tables import markdown, write_csv
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

# Tables VI.1 and VI.2 (Cast3M): (converged at iteration, D_max, sigma_11, sigma_22, von Mises).
THESIS = {("local", 0.1): None, ("local", 0.25): (3, 0.39, 14, 33, 32),
          ("local", 0.3): (3, 0.35, 12, 33, 32), ("local", 0.5): (2, 0.36, 8, 36, 34),
          ("gradient", 0.1): None, ("gradient", 0.25): (6, 0.41, 15, 33, 32),
          ("gradient", 0.3): (5, 0.40, 13, 33, 32), ("gradient", 0.5): (4, 0.41, 8.7, 36, 34)}

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--mu", type=float, nargs="+", default=[0.1, 0.25, 0.3, 0.5])
parser.add_argument("--models", nargs="+", default=["local", "gradient"],
                    choices=("local", "gradient", "integral"))
parser.add_argument("--mesh-size", type=float, help="element size (m; the scene's 0.025)")
parser.add_argument("--quick", action="store_true", help="mesh size 0.05 m, 5 steps")
parser.add_argument("--out", type=Path, default=Path("results/friction_sweep"))
parser.add_argument("--table", type=Path,
                    help="folder of friction_sweep.{csv,md,png} (default: --out; make demos "
                         "gives docs/results)")
args = parser.parse_args()
args.table = args.table or args.out
comm = MPI.COMM_WORLD

overrides = []
if args.quick:
    overrides += ["geometry.mesh_size=0.05", "loading.steps=5"]
if args.mesh_size:
    overrides.append(f"geometry.mesh_size={args.mesh_size}")

rows, interfaces = [], {}
for model in args.models:
    for mu in args.mu:
        scene = load_scene("eccentric_blocks", overrides + [
            f'model.regularisation="{model}"', f"contact.0.friction={mu}",
            f"contact.1.friction={mu}"])
        out = args.out / f"{model}_mu{mu:g}"
        summary = run_scene(scene, out, comm, quiet=True)
        nodes = np.genfromtxt(out / "contact_nodes.csv", delimiter=",", names=True)
        interface = nodes[nodes["interface"] == 1]
        interfaces[model, mu] = interface
        slipping = interface["x"][interface["status"] == 2]
        centre = scene.geometry.upper_offset + 0.5 * scene.geometry.upper_width
        thesis = THESIS.get((model, mu))
        rows.append({
            "model": model, "mu": mu, "converged": summary["converged"],
            "steps": summary["steps"], "step_cuts": summary["step_cuts"],
            "staggered_its": summary["staggered_iterations"],
            "snes_its": summary["snes_iterations"], "D_max": summary["D_max"],
            "sigma11_MPa": summary["sigma_xx_max_abs"] / 1e6,
            "sigma22_MPa": summary["sigma_yy_max_abs"] / 1e6,
            "von_mises_MPa": summary["von_mises_max"] / 1e6,
            # Sliding zone: the interface length in slip, and how far in from each edge.
            "interface_slip_m": summary["interface_width"] - summary["interface_stick_width"],
            "slip_left_to_m": max(slipping[slipping < centre], default=None),
            "slip_right_from_m": min(slipping[slipping > centre], default=None),
            "base_slip_m": summary["contact_width"] - summary["stick_width"],
            "wall_time_s": summary["wall_time_s"],
            "thesis_converged": "no" if thesis is None else f"iteration {thesis[0]}",
            "thesis_D_max": None if thesis is None else thesis[1],
        })
        if comm.rank == 0:
            r = rows[-1]
            status = (f"converged in {r['steps']} steps" if r["converged"]
                      else f"stopped after {r['steps']} steps")
            print(f"{model:>8} mu = {mu:<5g} {status}, {r['staggered_its']} staggered "
                  f"iterations; D_max {r['D_max']:.3f}, von Mises max "
                  f"{r['von_mises_MPa']:.1f} MPa, interface slip {r['interface_slip_m']:.3f} m; "
                  f"{r['wall_time_s']:.1f} s" + ("" if thesis is None else
                                                 f" (thesis: {r['thesis_converged']}, D_max "
                                                 f"{r['thesis_D_max']:g})"), flush=True)

if comm.rank == 0:
    write_csv(rows, args.table / "friction_sweep.csv")
    columns = {"model": ("model", ""), "mu": ("μ", "g"), "converged": ("converged", ""),
               "staggered_its": ("staggered its", "d"), "D_max": ("D_max", ".3f"),
               "sigma11_MPa": ("σ11 max (MPa)", ".1f"), "sigma22_MPa": ("σ22 max (MPa)", ".1f"),
               "von_mises_MPa": ("von Mises max (MPa)", ".1f"),
               "interface_slip_m": ("interface slip (m)", ".3f"),
               "slip_left_to_m": ("slips left of x (m)", ".3f"),
               "slip_right_from_m": ("slips right of x (m)", ".3f"),
               "base_slip_m": ("base slip (m)", ".3f"),
               "thesis_converged": ("thesis: converged", ""), "thesis_D_max": ("thesis D_max", "g")}
    lines = markdown(rows, columns)
    (args.table / "friction_sweep.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(args.models), len(args.mu), sharex=True, sharey=True,
                             figsize=(3.2 * len(args.mu), 2.8 * len(args.models)),
                             constrained_layout=True, squeeze=False)
    for i, model in enumerate(args.models):
        for j, mu in enumerate(args.mu):
            nodes, ax = interfaces[model, mu], axes[i, j]
            ax.plot(nodes["x"], nodes["pressure"] / 1e6, "k-", label="normal p")
            ax.plot(nodes["x"], np.abs(nodes["tangential_traction"]) / 1e6, "o-", ms=2.5,
                    label="tangential |t|")
            ax.plot(nodes["x"], nodes["mu_p"] / 1e6, "--", label="Coulomb limit μp")
            ax.set_title(f"{model}, μ = {mu:g}", fontsize=9)
            ax.set_xlabel("x (m)")
        axes[i, 0].set_ylabel("traction (MPa)")
    axes[0, 0].legend(fontsize=7)
    fig.savefig(args.table / "friction_sweep.png", dpi=110)
    print(f"tables and figure in {args.table.resolve()}; runs in {args.out.resolve()}")
