"""Cattaneo-Mindlin: the stick zone of a cylinder pressed, then sheared, on a flat.

Default: the built-in ``mindlin`` scene, a concrete half disk on a block of the same
concrete (two bodies, where the formula is exact). ``--rigid``: the ``hertz`` half disk on a
rigid plane, which moves along +x (there the normal and tangential problems couple). In
both, the flat top is lowered by ``--approach`` over load factor 0 to 0.5 (the normal load
P, measured), then the top (or the plane) is shifted by ``--shift`` over 0.5 to 1 (the
tangential load Q, measured). Each step prints P, Q / (mu P), the contact half-width a
against Hertz and the stick ratio c / a against sqrt(1 - Q / (mu P)); ``--profile`` prints
the final tangential traction against the analytic one.

    .venv/bin/python demos/mindlin.py                      # a / 12, a few seconds
    .venv/bin/python demos/mindlin.py --fine-size 1.25e-4  # a / 48
    .venv/bin/python demos/mindlin.py --rigid              # on a rigid plane

See docs/contact.md (Cattaneo-Mindlin) for what the numbers show.
"""

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage.friction import STICK
from contactdamage.geometry import build_mesh
from contactdamage.post.hertz import cattaneo_traction, closed_form, fit_stick, stick_half_width
from contactdamage.post.tables import markdown, write_csv
from contactdamage.problem import DamageProblem
from contactdamage.scene import apply_overrides, read_scene_table, scene_from_dict
from contactdamage.stepping import run_steps


def scene_table(args) -> dict:
    """The scene of the run: ``mindlin`` (two bodies) or the ``hertz`` half disk (rigid)."""
    if not args.rigid:
        data, _ = read_scene_table("mindlin")
        overrides = [f"supports.0.value={args.shift}"]
    else:
        data, _ = read_scene_table("hertz")
        data["supports"] = [{"group": "top", "fix": ["x"], "value": args.shift,
                             "ramp": [0.5, 1.0]}]
        overrides = ["geometry.half_disk=true", 'loading.kind="displacement"',
                     'loading.component="y"', "loading.ramp_to=0.5"]
    return apply_overrides(data, overrides + [
        f"geometry.fine_size={args.fine_size}", f"loading.value={-args.approach}",
        f"loading.steps={args.steps}", f'contact.0.method="{args.method}"',
        f"contact.0.friction={args.mu}", "output.fields=false",
        f"contact.0.friction_from={0.5 if args.frictionless_normal_stage else 0.0}"] + args.set)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rigid", action="store_true", help="on a rigid plane, not a block")
    parser.add_argument("--frictionless-normal-stage", action="store_true",
                        help="friction only from load factor 0.5 on (contact.friction_from)")
    parser.add_argument("--method", default="penalty", choices=("penalty", "nitsche"))
    parser.add_argument("--mu", type=float, default=0.5)
    parser.add_argument("--approach", type=float, default=5.6e-4, help="top lowered by (m)")
    parser.add_argument("--shift", type=float, default=3.0e-4, help="tangential shift (m)")
    parser.add_argument("--fine-size", type=float, default=5e-4)
    parser.add_argument("--steps", type=int, default=8)
    parser.add_argument("--quick", action="store_true", help="element size 1e-3 m, 4 steps")
    parser.add_argument("--set", action="append", default=[], help="more KEY=VALUE overrides")
    parser.add_argument("--profile", action="store_true",
                        help="print x, p, t_T and the analytic traction at the contact nodes")
    parser.add_argument("--table", type=Path, default=Path("results/mindlin"),
                        help="write the steps as <TABLE>.csv, .md and the profile as .png "
                             "(make demos: docs/results/mindlin)")
    args = parser.parse_args()
    if args.quick:
        args.fine_size, args.steps = 1e-3, 4

    scene = scene_from_dict(scene_table(args))
    problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=2))
    contact = problem.contact if args.rigid else problem.pairing
    body, R = scene.materials["cylinder"], scene.geometry.radius
    block = None if args.rigid else scene.materials["block"]

    def hertz(P: float) -> tuple[float, float]:
        return closed_form(P, R, body.E, body.nu, *((block.E, block.nu) if block else ()))

    rank0 = problem.comm.rank == 0
    rows = []

    def on_step(record) -> None:
        P, Q = contact.force(), contact.friction.force()
        width, stick = contact.width(), contact.friction.stick_width()
        a = hertz(P)[0]
        nodes = contact.friction.gathered()
        sticking = nodes["status"] == STICK
        c_fit = math.nan
        if Q > 1e-3 * args.mu * P and sticking.sum() >= 3:
            slack = args.mu * nodes["pressure"] - np.abs(nodes["tangential_traction"])
            c_fit = fit_stick(nodes["x"][sticking], slack[sticking])[0]
        formula = stick_half_width(1.0, P, Q, args.mu)
        rows.append({"load_factor": record.load_factor, "P": P, "Q_over_muP": Q / (args.mu * P),
                     "a_over_a_hertz": width / 2 / a, "c_over_a_width": stick / width,
                     "c_fit_over_a": c_fit / a, "formula": formula,
                     "error_pct": 100 * (c_fit / a / formula - 1)})
        if rank0:
            print(f"load {record.load_factor:.4f}  P {P:.4e}  Q/(mu P) {Q / (args.mu * P):.4f}"
                  f"  a/a_Hertz {width / 2 / a:.4f}  c/a {stick / width:.4f}  "
                  f"c_fit/a_Hertz {c_fit / a:.4f}  formula {formula:.4f}", flush=True)

    result = run_steps(problem, on_step, log=lambda line: None)
    if rank0:
        print(result.reason, f"({problem.num_dofs()} dofs)")
    if args.table and rank0:
        write_csv(rows, args.table.with_suffix(".csv"))
        lines = [f"`demos/mindlin.py {' '.join(sys.argv[1:])}` ({problem.num_dofs()} dofs):", ""]
        lines += markdown([r for r in rows if r["Q_over_muP"] > 1e-3], {
            "load_factor": ("load factor", ".4f"), "Q_over_muP": ("Q/(μP)", ".4f"),
            "a_over_a_hertz": ("a / a_Hertz (width)", ".4f"),
            "c_fit_over_a": ("c / a (fit)", ".4f"), "formula": ("sqrt(1 − Q/(μP))", ".4f"),
            "error_pct": ("difference (%)", "+.2f"),
            "c_over_a_width": ("c / a (stick width)", ".4f")})
        args.table.with_suffix(".md").write_text("\n".join(lines) + "\n")
    nodes = contact.friction.gathered()
    x, p, t = nodes["x"], nodes["pressure"], nodes["tangential_traction"]
    P, Q = contact.force(), contact.friction.force()
    a, p0 = hertz(P)
    exact = cattaneo_traction(x, a, p0, args.mu, stick_half_width(a, P, Q, args.mu))
    order = np.argsort(x)
    if args.profile and rank0:
        for i in order:
            if p[i] > 0:
                print(f"{x[i]: .4e}  p {p[i]:.4e}  |t| {abs(t[i]):.4e}  "
                      f"Cattaneo-Mindlin {exact[i]:.4e}")
    if args.table and rank0:  # the final traction profile against the closed form
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5.5, 3.6), constrained_layout=True)
        xs = np.linspace(-a, a, 401)
        c = stick_half_width(a, P, Q, args.mu)
        ax.plot(1e3 * xs, cattaneo_traction(xs, a, p0, args.mu, c) / (args.mu * p0), "k-",
                label="Cattaneo–Mindlin")
        ax.plot(1e3 * x[order], np.abs(t[order]) / (args.mu * p0), "o", ms=3, label="|t|, FE")
        ax.plot(1e3 * x[order], p[order] / p0, "-", lw=0.8, label="p / p0, FE")
        ax.set(xlabel="x (mm)", ylabel="traction / (μ p0)", xlim=(-1.2e3 * a, 1.2e3 * a),
               title=f"Q/(μP) = {Q / (args.mu * P):.2f}, c/a = {c / a:.3f}")
        ax.legend(fontsize=8)
        fig.savefig(args.table.with_suffix(".png"), dpi=110)


if __name__ == "__main__":
    main()
