"""Benchmark: Hertz against Akantu 5.0.7 on Akantu's own meshes, the codes alternating.

Akantu's 2D Hertz case (``peers/akantu/hertz/hertz.geo``: a quarter cylinder, R = 0.1 m,
E = 31 GPa, nu = 0.2, plane strain, pressed 1e-4 m onto a rigid flat in 10 steps) at its
element sizes ``hc``. Akantu runs its own script (``peers/compare/akantu_hertz.py``:
node-to-segment penalty, eps_n = 1e15 Pa/m, Eigen's SparseLU) in its own interpreter
(``--peer-python``, a venv that holds the ``akantu`` wheel: ``make peer-venv``); never a
dependency of contactdamage. contactdamage runs the same cylinder (Akantu's rigid flat
replaced by the plane y = 0, ``peers/compare/convert_hertz.py``) with its defaults, penalty
gamma = 100 and Nitsche, in this process. Each round runs Akantu, then our penalty, then
our Nitsche, so that the load of this shared machine falls on all three alike; the tables
give medians over the rounds and the ratio of the medians.

Both codes' accuracy is the one measure of ``peers/compare/hertz_measures.py``: the
least-squares Hertz fit (a, p0) of the nodal contact forces per reference nodal length,
against Hertz at each code's own line load. Times: the load steps alone (Akantu: the sum of
its ``solveStep`` calls; ours: the stepping, forms compiled and mesh built before).

Writes ``benchmarks/results/peer_hertz.{md,json,png}``; the JSON also serves
``pareto_hertz.py --peer-json``. Not a test.

    python benchmarks/peer_hertz.py [--rounds 3] [--hc 2e-4 1e-4 5e-5] [--peers DIR]
                                    [--peer-python PY]
"""

import argparse
import importlib.util
import json
import logging
import os
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

from timed_steps import timed_steps  # benchmarks/timed_steps.py: the load steps on the clock

from mpi4py import MPI

from contactdamage.scene import load_scene
from contactdamage.studies import hertz as hertz_study

ROOT = Path(__file__).resolve().parent.parent
METHODS = {"cd_penalty": ("contactdamage penalty γ=100", 'contact.0.method="penalty"'),
           "cd_nitsche": ("contactdamage Nitsche θ=1, γ0=100", 'contact.0.method="nitsche"')}
AKANTU = "Akantu 5.0.7 penalty εn=1e15 (its default)"
NEEDED = ("akantu/hertz/hertz.geo", "compare/akantu_hertz.py", "compare/convert_hertz.py",
          "compare/hertz_measures.py", "compare/scenes/hertz_akantu_mesh.toml")

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--rounds", type=int, default=3, help="alternating rounds per mesh")
parser.add_argument("--hc", type=float, nargs="+", default=[2e-4, 1e-4, 5e-5],
                    help="Akantu's element sizes at the contact (m)")
parser.add_argument("--peers", type=Path,
                    default=Path(os.environ.get("CD_PEERS", ROOT.parent / "shared" / "peers")),
                    help="the peers' scripts (default $CD_PEERS or ../shared/peers)")
default_python = Path(os.environ["PEER_VENV"]) / "bin" / "python" \
    if os.environ.get("PEER_VENV") else ROOT / ".peer-venv" / "bin" / "python"
parser.add_argument("--peer-python", type=Path, default=default_python,
                    help="an interpreter with akantu (default $PEER_VENV or .peer-venv)")
parser.add_argument("--out", type=Path, default=ROOT / "results" / "peer_hertz",
                    help="where the runs go")
args = parser.parse_args()
comm = MPI.COMM_WORLD
if comm.size > 1:
    sys.exit("peer_hertz: serial only (Akantu's script is serial)")
missing = [name for name in NEEDED if not (args.peers / name).is_file()]
if missing:
    sys.exit(f"peer_hertz: --peers {args.peers}: no {missing[0]} there (the peers' scripts)")
if not args.peer_python.exists() or subprocess.run(
        [str(args.peer_python), "-c", "import akantu"], capture_output=True).returncode:
    sys.exit(f"peer_hertz: --peer-python {args.peer_python}: cannot import akantu "
             "(make peer-venv)")
if shutil.which("gmsh") is None:
    sys.exit("peer_hertz: the gmsh command is needed to mesh Akantu's hertz.geo")
spec = importlib.util.spec_from_file_location("hertz_measures",
                                              args.peers / "compare" / "hertz_measures.py")
hertz_measures = importlib.util.module_from_spec(spec)
spec.loader.exec_module(hertz_measures)
logging.disable(logging.INFO)
scene_file = args.peers / "compare" / "scenes" / "hertz_akantu_mesh.toml"
meshes = args.out / "meshes"
meshes.mkdir(parents=True, exist_ok=True)


def mesh(hc: float) -> tuple[Path, Path]:
    """Akantu's mesh at ``hc`` (gmsh, MSH 2.2) and its cylinder alone, for contactdamage."""
    akantu_mesh, ours = meshes / f"hertz_hc{hc:g}.msh", meshes / f"cd_hertz_hc{hc:g}.msh"
    subprocess.run(["gmsh", "-2", "-format", "msh22", "-setnumber", "hc", f"{hc:g}",
                    str(args.peers / "akantu" / "hertz" / "hertz.geo"), "-o", str(akantu_mesh)],
                   check=True, capture_output=True)
    subprocess.run([sys.executable, str(args.peers / "compare" / "convert_hertz.py"),
                    str(akantu_mesh), str(ours)], check=True, capture_output=True)
    return akantu_mesh, ours


def run_akantu(akantu_mesh: Path, name: str) -> dict:
    """One Akantu run in its own interpreter: its solve times, Newton count and accuracy."""
    prefix = args.out / name
    subprocess.run([str(args.peer_python), str(args.peers / "compare" / "akantu_hertz.py"),
                    "--mesh", str(akantu_mesh), "--out", str(prefix)], check=True,
                   capture_output=True)
    run = json.loads(Path(f"{prefix}.json").read_text())
    if run["steps_done"] != run["steps"]:
        raise RuntimeError(f"Akantu stopped at step {run['steps_done']}: {run['failed']}")
    return {"dofs": 2 * run["n_nodes"], "its": run["newton_per_step"],
            "t_solve": run["t_solve"], "cpu_solve": run["t_solve_cpu"],
            **hertz_measures.akantu(str(prefix))}


def run_ours(ours: Path, method: str) -> dict:
    """One contactdamage run in this process: the stepping timed, the same accuracy measure."""
    run = timed_steps(load_scene(str(scene_file), [f'geometry.path="{ours}"', method]), comm)
    records = run.result.history
    if not run.result.converged:
        raise RuntimeError(f"contactdamage did not converge on {ours}: {run.result.reason}")
    x, p = hertz_study.contact_pressures(run.problem)
    row = {"dofs": run.problem.num_dofs(), "its": [r.snes_iterations for r in records],
           "t_solve": run.wall, "cpu_solve": run.cpu,
           **hertz_measures.measures(x, p, 2 * abs(records[-1].force))}
    run.problem.destroy()
    return row


def median_case(code: str, label: str, hc: float, runs: list[dict]) -> dict:
    """The medians of the rounds' times; the accuracy and counts of the first round."""
    times = [r["t_solve"] for r in runs]
    return {"code": code, "label": label, "hc": hc, "dofs": runs[0]["dofs"],
            "its": runs[0]["its"], "t_solve": statistics.median(times),
            "cpu_solve": statistics.median(r["cpu_solve"] for r in runs),
            "spread": max(times) / min(times) - 1, "rounds": len(runs),
            **{k: runs[0][k] for k in ("P", "err_a", "err_p0", "err_pmax", "prof")}}


warm_akantu, warm_ours = mesh(4e-4)  # imports, FFCx forms, file caches: not timed
run_akantu(warm_akantu, "warm_akantu")
for _, method in METHODS.values():
    run_ours(warm_ours, method)
cases = []
for hc in args.hc:
    akantu_mesh, ours = mesh(hc)
    runs = {"ak": [], **{code: [] for code in METHODS}}
    for r in range(args.rounds):
        print(f"hc {hc:g}, round {r + 1}: load {os.getloadavg()[0]:.1f}", flush=True)
        runs["ak"].append(run_akantu(akantu_mesh, f"akantu_hc{hc:g}_r{r}"))
        for code, (_, method) in METHODS.items():
            runs[code].append(run_ours(ours, method))
    for code, rows in runs.items():
        case = median_case(code, AKANTU if code == "ak" else METHODS[code][0], hc, rows)
        cases.append(case)
        print(f"  {case['label']:40s} {case['dofs']:6d} dofs, {sum(case['its']):3d} Newton, "
              f"{case['t_solve']:7.2f} s, a {100 * case['err_a']:+.2f} %, "
              f"p0 {100 * case['err_p0']:+.2f} %", flush=True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

folder = ROOT / "benchmarks" / "results"
folder.mkdir(exist_ok=True)
(folder / "peer_hertz.json").write_text(json.dumps({"cases": cases}, indent=1) + "\n")
fig, axes = plt.subplots(1, 2, figsize=(12, 5), constrained_layout=True)
for ax, (key, name) in zip(axes, (("err_a", "a"), ("err_p0", "p0")), strict=True):
    for code in dict.fromkeys(c["code"] for c in cases):
        mine = [c for c in cases if c["code"] == code]
        ax.loglog([c["t_solve"] for c in mine], [max(abs(c[key]), 1e-6) for c in mine],
                  marker="s" if code == "ak" else "o", label=mine[0]["label"])
        for c in mine:
            ax.annotate(f"{c['dofs']}", (c["t_solve"], max(abs(c[key]), 1e-6)), fontsize=7,
                        textcoords="offset points", xytext=(4, 4))
    ax.set_xlabel("solve wall time (s), 1 rank, median of the rounds")
    ax.set_ylabel(f"|error of {name}| (Hertz fit of the nodal forces)")
    ax.grid(True, which="both", alpha=0.3)
axes[0].legend(fontsize=8)
fig.suptitle("Hertz on Akantu's meshes (labels: dofs): Akantu 5.0.7 against contactdamage, "
             "alternating runs")
fig.savefig(folder / "peer_hertz.png", dpi=110)

lines = ["# Hertz against Akantu 5.0.7, on Akantu's meshes", "",
         f"`benchmarks/peer_hertz.py`, 1 rank, {args.rounds} alternating rounds per mesh "
         "(Akantu, our penalty, our Nitsche); times are medians of the load steps alone, "
         "spread = max/min − 1 of the rounds. Accuracy: `hertz_measures.py` of the peers, "
         "one measure for both codes. Chart: `peer_hertz.png`.", "",
         "| hc (m) | code | dofs | Newton per step (total) | solve wall (s) | solve CPU (s) | "
         "spread | a error | p0 error | profile / p0 |",
         "|---|---|---|---|---|---|---|---|---|---|"]
for c in cases:
    lines.append(f"| {c['hc']:g} | {c['label']} | {c['dofs']} | "
                 f"{','.join(map(str, c['its']))} ({sum(c['its'])}) | {c['t_solve']:.2f} | "
                 f"{c['cpu_solve']:.2f} | {100 * c['spread']:.0f} % | {100 * c['err_a']:+.2f} % | "
                 f"{100 * c['err_p0']:+.2f} % | {c['prof']:.4f} |")
lines += ["", "Akantu / contactdamage, the medians' ratio (> 1: contactdamage is faster):", "",
          "| hc (m) | against | solve wall | solve CPU | a error, Akantu vs ours | "
          "p0 error, Akantu vs ours |", "|---|---|---|---|---|---|"]
for hc in args.hc:
    ak = next(c for c in cases if c["hc"] == hc and c["code"] == "ak")
    for c in (c for c in cases if c["hc"] == hc and c["code"] != "ak"):
        lines.append(f"| {hc:g} | {c['label']} | {ak['t_solve'] / c['t_solve']:.1f} | "
                     f"{ak['cpu_solve'] / c['cpu_solve']:.1f} | {100 * abs(ak['err_a']):.2f} % "
                     f"vs {100 * abs(c['err_a']):.2f} % | {100 * abs(ak['err_p0']):.2f} % vs "
                     f"{100 * abs(c['err_p0']):.2f} % |")
(folder / "peer_hertz.md").write_text("\n".join(lines) + "\n")
print(f"written {folder / 'peer_hertz.md'}")
