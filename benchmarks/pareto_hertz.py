"""Benchmark: Hertz accuracy against solve time, per contact method, over mesh refinement.

The built-in ``hertz`` scene (an elastic cylinder on a rigid plane, plane strain) at four
element sizes at the contact, for penalty (gamma 10, 100, 1000), Nitsche (theta = 1 and -1,
gamma0 = 100; theta = 0 lies between them) and P2 penalty (on coarser meshes). With
``--scene hertz_block`` the same cylinder on an elastic block of the same concrete (two-body
contact through the mortar projection P; Hertz with E* = E / (2 (1 - nu^2))) at three sizes,
for penalty (gamma 10, 100, 1000), Nitsche (theta = 1, -1) and penalty on the lumped mortar
projection. Each point:
the errors of the half-width ``a`` and the peak pressure ``p0`` (least-squares fit of the
nodal pressures, ``contactdamage.post.hertz.fit``), the profile error ``max |p - p_H| / p0`` over
``x < 1.5 a``, against the wall time of the load steps (the forms compiled before, the mesh
built before). The points no other point beats in both time and error form the Pareto
front; the markdown says which method reaches a
given accuracy first.

With ``--peer-json`` (``benchmarks/results/peer_hertz.json`` of ``peer_hertz.py``, run in
the same session: ``make peers`` runs both) Akantu's points and ours on Akantu's meshes
join the charts.

Writes ``benchmarks/results/pareto_<scene>.{csv,md,png}``; not a test.

    python benchmarks/pareto_hertz.py [--scene hertz|hertz_block] [--quick] [--peer-json FILE]
"""

import argparse
import json
import logging
from pathlib import Path

import numpy as np
import pareto_chart  # benchmarks/pareto_chart.py: the panels the Pareto charts share
from timed_steps import timed_steps  # benchmarks/timed_steps.py: the load steps on the clock

from mpi4py import MPI

from contactdamage.post import hertz
from contactdamage.post.tables import pareto, which_to_pick, write_csv
from contactdamage.scene import load_scene
from contactdamage.studies import hertz as hertz_study

METHODS = {
    "penalty γ=10": ['contact.0.method="penalty"', "contact.0.gamma=10"],
    "penalty γ=100": ['contact.0.method="penalty"', "contact.0.gamma=100"],
    "penalty γ=1000": ['contact.0.method="penalty"', "contact.0.gamma=1000"],
    "Nitsche θ=1": ['contact.0.method="nitsche"', "contact.0.theta=1", "contact.0.gamma=100"],
    "Nitsche θ=-1": ['contact.0.method="nitsche"', "contact.0.theta=-1", "contact.0.gamma=100"],
    "P2 penalty γ=100": ['contact.0.method="penalty"', "contact.0.gamma=100", "model.degree=2"],
}
SIZES = (2.5e-4, 1.25e-4, 6.25e-5, 3.125e-5)  # element size at the contact (m); a = 4.86 mm
# P2 has 4 times the dofs of P1 on a mesh: it gets the coarser meshes.
P2_SIZES = (5e-4, 2.5e-4, 1.25e-4)
TARGETS = (1e-2, 1e-3, 3e-4)
# The elastic block (a = 4.86 mm): two bodies meshed and a two-body coupling per Jacobian,
# so three sizes (6.25e-5 m: 9.8e4 dofs); no P2 (the pairing's nodal quadrature is P1's).
BLOCK_METHODS = {
    **{name: METHODS[name] for name in ("penalty γ=10", "penalty γ=100", "penalty γ=1000",
                                        "Nitsche θ=1", "Nitsche θ=-1")},
    "penalty γ=100, lumped mortar": ['contact.0.method="penalty"', "contact.0.gamma=100",
                                     'contact.0.projection="lumped_mortar"'],
}
BLOCK_SIZES = (2.5e-4, 1.25e-4, 6.25e-5)
SURFACE = {"hertz": "cylinder on a rigid plane", "hertz_block": "cylinder on an elastic block"}

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--scene", choices=tuple(SURFACE), default="hertz",
                    help="the rigid plane (hertz) or the elastic block (hertz_block)")
parser.add_argument("--quick", action="store_true", help="the two coarsest sizes only")
parser.add_argument("--peer-json", type=Path, help="peer_hertz.py's peer_hertz.json")
parser.add_argument("--table", type=Path, default=Path(__file__).parent / "results")
args = parser.parse_args()
comm = MPI.COMM_WORLD
if args.peer_json and args.scene != "hertz":
    parser.error("--peer-json: Akantu's runs are on the rigid plane (--scene hertz)")
logging.disable(logging.INFO)  # the JIT build of FFCx forms logs every compiler call
if args.scene == "hertz_block":
    METHODS, SIZES = BLOCK_METHODS, BLOCK_SIZES
sizes = SIZES[:2] if args.quick else SIZES
p2_sizes = P2_SIZES[:2] if args.quick else P2_SIZES


def measure(overrides: list[str]) -> dict:
    """One run: its dofs, Newton iterations, solve time and Hertz errors."""
    scene = load_scene(args.scene, overrides + ["output.fields=false", "output.plots=false"])
    run = timed_steps(scene, comm)
    problem, result = run.problem, run.result
    a, p0 = hertz_study.closed_form(scene)
    x, p = hertz_study.contact_pressures(problem)
    a_fit, p0_fit = hertz.fit(x, p)
    near = x < 1.5 * a
    exact = p0 * np.sqrt(np.clip(1 - (x[near] / a) ** 2, 0, None))
    row = {"dofs": problem.num_dofs(), "converged": result.converged,
           "newton": sum(r.snes_iterations for r in result.history), "solve_s": run.wall,
           "err_a": a_fit / a - 1, "err_p0": p0_fit / p0 - 1,
           "profile": float(np.max(np.abs(p[near] - exact)) / p0)}
    problem.destroy()
    return row


rows = []
for method, overrides in METHODS.items():
    levels = p2_sizes if "model.degree=2" in overrides else sizes
    measure(overrides + [f"geometry.fine_size={levels[0]}"])  # JIT-compile its forms
    for h in levels:
        row = {"method": method, "fine_size": h, **measure(overrides + [f"geometry.fine_size={h}"])}
        rows.append(row)
        if comm.rank == 0:
            print(f"{method:18s} h {h:.3g}: {row['dofs']:7d} dofs, {row['newton']:3d} Newton, "
                  f"{row['solve_s']:7.2f} s, a {100 * row['err_a']:+.3f} %, "
                  f"p0 {100 * row['err_p0']:+.3f} %, profile {row['profile']:.4f}", flush=True)

peers = []
if args.peer_json:
    names = {"ak": "Akantu 5.0.7 penalty (its mesh)", "cd_penalty": "penalty γ=100 (Akantu's mesh)",
             "cd_nitsche": "Nitsche θ=1 (Akantu's mesh)"}
    for case in json.loads(args.peer_json.read_text())["cases"]:
        if case["code"] in names:
            peers.append({"method": names[case["code"]], "fine_size": float(case["hc"]),
                          "dofs": case["dofs"], "converged": True, "newton": sum(case["its"]),
                          "solve_s": case["t_solve"], "err_a": case["err_a"],
                          "err_p0": case["err_p0"], "profile": case["prof"]})


def error(row: dict) -> float:
    return max(abs(row["err_a"]), abs(row["err_p0"]))


if comm.rank == 0:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = args.table
    folder.mkdir(parents=True, exist_ok=True)
    everything = rows + peers
    stem = f"pareto_{args.scene}"
    write_csv(everything, folder / f"{stem}.csv")

    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2), constrained_layout=True)
    measures = (("err_a", "|error of a|"), ("err_p0", "|error of p0|"),
                ("profile", "max |p - p_H| / p0 (x < 1.5 a)"))
    front = pareto([r for r in rows if r["converged"]], error)
    for ax, (key, label) in zip(axes, measures, strict=True):
        for method in dict.fromkeys(r["method"] for r in everything):
            style = dict(marker="s", ls=":", ms=7) if method.startswith("Akantu") else \
                dict(marker="^", ls=":", mfc="none") if "mesh)" in method else {}
            pareto_chart.series(ax, everything, key, method, **style)
        if key != "profile":
            pareto_chart.front(ax, front, key, "Pareto front (max of a, p0)")
        pareto_chart.finish(ax, label, comm.size)
    axes[0].legend(fontsize=7)
    coarsest = max(r["fine_size"] for r in rows)
    a = hertz_study.closed_form(load_scene(args.scene))[0]
    fig.suptitle(f"Hertz line contact ({SURFACE[args.scene]}, plane strain): accuracy "
                 "against time over refinement (element size at the contact "
                 f"{coarsest:.3g} → {sizes[-1]:.3g} m, a = {1e3 * a:.2f} mm)")
    fig.savefig(folder / f"{stem}.png", dpi=110)

    lines = [f"# Hertz ({SURFACE[args.scene]}): accuracy against solve time (Pareto)", "",
             f"`benchmarks/pareto_hertz.py --scene {args.scene}`, {comm.size} rank(s). Errors: "
             "the Hertz fit of the "
             "nodal pressures (a, p0) and the profile error over x < 1.5 a; time: the load "
             f"steps alone (forms compiled, mesh built). Chart: `{stem}.png`.", "",
             "| method | element size (m) | dofs | Newton | solve (s) | a error | p0 error | "
             "profile |", "|---|---|---|---|---|---|---|---|"]
    for r in everything:
        ok = "" if r["converged"] else " (not converged)"
        lines.append(f"| {r['method']}{ok} | {r['fine_size']:.3g} | {r['dofs']} | {r['newton']} "
                     f"| {r['solve_s']:.2f} | {100 * r['err_a']:+.3f} % | "
                     f"{100 * r['err_p0']:+.3f} % | {r['profile']:.4f} |")
    lines += ["", *which_to_pick(rows, error, TARGETS, "a and p0 errors are both")]
    (folder / f"{stem}.md").write_text("\n".join(lines) + "\n")
    print(f"written {folder / f'{stem}.md'}")
