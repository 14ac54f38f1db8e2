"""Hertz contact: an elastic cylinder pressed on a rigid plane, against the closed form.

Runs the built-in scene ``hertz`` (a quarter disk in plane strain, refined at the contact,
a pressure on its flat top), writes the results contract (``fields.xdmf`` holds
``contact_pressure`` and ``contact_gap``) and compares the contact half-width and peak
pressure with Hertz: ``a = sqrt(4 P R / (pi E*))``, ``p0 = 2 P / (pi a)``.

    python demos/hertz.py --method nitsche --theta 1 --gamma 100
    mpirun -n 2 python demos/hertz.py --method penalty --fine-size 6e-5
"""

import argparse
import time
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.geometry import build_mesh
from contactdamage.output import ResultsWriter
from contactdamage.post import hertz
from contactdamage.problem import DamageProblem
from contactdamage.scene import load_scene
from contactdamage.stepping import run_steps

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--method", choices=("penalty", "nitsche"), help="contact method")
parser.add_argument("--gamma", type=float, help="penalty / Nitsche parameter")
parser.add_argument("--theta", type=int, choices=(1, 0, -1), help="Nitsche variant")
parser.add_argument("--fine-size", type=float, help="element size at the contact (m)")
parser.add_argument("--quick", action="store_true", help="element size 5e-4 m at the contact")
parser.add_argument("--out", type=Path, default=Path("results/hertz"), help="results folder")
args = parser.parse_args()

# The scene file holds everything; the flags only override it.
overrides = []
if args.method:
    overrides.append(f'contact.0.method="{args.method}"')
if args.gamma:
    overrides.append(f"contact.0.gamma={args.gamma}")
if args.theta is not None:
    overrides.append(f"contact.0.theta={args.theta}")
if args.fine_size or args.quick:
    overrides.append(f"geometry.fine_size={args.fine_size or 5e-4}")
scene = load_scene("hertz", overrides)
comm = MPI.COMM_WORLD

# Mesh, problem, load steps, results: what ``contactdamage run hertz`` does, kept open here
# so that the nodal contact pressures can be read at the end.
start = time.perf_counter()
problem = DamageProblem(scene, build_mesh(scene.geometry, comm))
writer = ResultsWriter(args.out, problem)
result = run_steps(problem, writer.write_step,
                        log=lambda line: comm.rank == 0 and print(line, flush=True))
writer.finish(result, time.perf_counter() - start)

# The quarter disk stands for the full cylinder: its top pressure q is a line load 2 R q.
R, body = scene.geometry.radius, scene.materials["cylinder"]
P = 2 * R * scene.loading.value
a, p0 = hertz.closed_form(P, R, body.E, body.nu)
nodes = problem.contact.nodal()
x = np.concatenate(comm.allgather(nodes["x"][:, 0]))
p = np.concatenate(comm.allgather(nodes["pressure"]))
a_fit, p0_fit = hertz.fit(x, p)
a_edge = hertz.edge(x, p)
force = problem.contact.force()  # collective: on every rank
if comm.rank == 0:
    c = scene.contacts[0]
    print(f"\n{c.method} (gamma {c.gamma:g}{f', theta {c.theta}' if c.method == 'nitsche' else ''})"
          f", element size at the contact a/{a / scene.geometry.fine_size:.0f}, a/R = {a / R:.4f}")
    print(f"{'':22s}{'Hertz':>12s}{'computed':>12s}{'error':>10s}")
    rows = (("half-width a (fit)", a, a_fit), ("half-width a (edge)", a, a_edge),
            ("p0 (fit)", p0, p0_fit), ("p0 (max nodal)", p0, p.max()))
    for label, exact, value in rows:
        print(f"{label:22s}{exact:12.5e}{value:12.5e}{100 * (value / exact - 1):+9.3f} %")
    print(f"contact force {force:.6e} N (half of P = {P / 2:.6e} N)")
    print(f"results in {args.out}")
