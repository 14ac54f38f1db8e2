"""The stability map: where each method fails, and which one passes there (``make stability``).

Every cell is one run of a built-in scene with a few overrides, bounded by
``solver.max_wall_time``; it records whether the run reached its end, how far it got (the
final load factor), its steps, cuts, Newton and staggered iterations, its wall time and, if
it stopped, why. On Hertz the contact half-width and peak pressure are compared with the
closed form. Writes ``docs/results/stability.{csv,md,png}``.

    python benchmarks/stability.py            # the whole map (about 20 minutes)
    python benchmarks/stability.py --only hertz   # these studies' rows replaced, the rest kept
"""

import argparse
import csv
import time
from pathlib import Path

from mpi4py import MPI

from contactdamage.geometry import build_mesh
from contactdamage.problem import DamageProblem
from contactdamage.scene import load_scene
from contactdamage.stepping import run_steps
from contactdamage.studies import hertz as hertz_study

OUT = Path(__file__).resolve().parents[1] / "docs" / "results"
COLUMNS = ["study", "scene", "method", "converged", "load_factor", "steps", "cuts",
           "newton_iterations", "staggered_iterations", "time_s", "balance_error", "error_a",
           "error_p0", "reason"]


def run(study: str, scene_name: str, method: str, overrides: list[str], wall: float,
        measure=None) -> dict:
    """One cell of the map: run the scene, return its row."""
    scene = load_scene(scene_name, [*overrides, f"solver.max_wall_time={wall}",
                                    "output.fields=false", "output.plots=false"])
    start = time.perf_counter()
    problem = DamageProblem(scene, build_mesh(scene.geometry, MPI.COMM_WORLD, gdim=scene.dim))
    result = run_steps(problem, lambda record: None, log=lambda line: None)
    history = result.history
    row = {"study": study, "scene": scene_name, "method": method,
           "converged": result.converged,
           "load_factor": history[-1].load_factor if history else 0.0,
           "steps": len(history), "cuts": result.cuts,
           "newton_iterations": sum(r.snes_iterations for r in history),
           "staggered_iterations": sum(r.staggered_iterations for r in history),
           "time_s": time.perf_counter() - start, "balance_error": _balance_error(history),
           "error_a": "", "error_p0": "",
           "reason": "" if result.converged else result.reason}
    if measure is not None and result.converged:
        row.update(measure(scene, problem))
    problem.destroy()
    return row


def _balance_error(history) -> float:
    """Largest |W - Psi - Psi_c - Phi_d - Phi_f| / W over the steps (the history's
    energy_error): small on a path, O(1) after a jump."""
    return max((r.energy_error for r in history), default=0.0)


def hertz_errors(scene, problem) -> dict:
    """Relative errors of the fitted half-width and peak pressure against Hertz."""
    errors = hertz_study.errors(problem)
    return {"error_a": errors["a_fit"], "error_p0": errors["p0_fit"]}


def hertz_cells() -> list[tuple]:
    cells = [("hertz", "hertz", f"penalty gamma={g:g}",
              ['contact.0.method="penalty"', f"contact.0.gamma={g}"], 120, hertz_errors)
             for g in (1, 10, 100, 1e3, 1e4, 1e5)]
    cells += [("hertz", "hertz", f"nitsche theta={t} gamma0={g:g}",
               ['contact.0.method="nitsche"', f"contact.0.theta={t}", f"contact.0.gamma={g}"],
               120, hertz_errors)
              for t in (1, 0, -1) for g in (1, 10, 100, 1000)]
    return cells


def friction_cells() -> list[tuple]:
    # At mu = 0.02 the blocks reach the limit of the pressure before its end: the staggered
    # loop stops there (after about 150 s), Newton's dissipation control goes past it.
    cells = [("friction", "eccentric_blocks", f"{model} mu={mu:g}",
              [f'model.regularisation="{model}"', f"contact.0.friction={mu}",
               f"contact.1.friction={mu}"], 240 if mu < 0.1 else 120, None)
             for model in ("local", "gradient") for mu in (0.02, 0.1, 0.3, 0.5, 1.0)]
    cells += [("friction", "eccentric_blocks", f"{model} newton mu=0.02",
               [f'model.regularisation="{model}"', "contact.0.friction=0.02",
                "contact.1.friction=0.02", 'solver.scheme="newton"'], 240, None)
              for model in ("local", "gradient")]
    return cells


SCHEMES = {
    "staggered plain": ['solver.scheme="staggered"', 'solver.damage_acceleration="none"'],
    "staggered Anderson": ['solver.scheme="staggered"'],
    "newton, load control": ['solver.scheme="newton"', 'solver.path="load"'],
    "newton, dissipation control": ['solver.scheme="newton"'],
    "implex": ['solver.scheme="implex"'],
}


def scheme_cells() -> list[tuple]:
    cells = []
    for steps in (10, 40):
        for label, extra in SCHEMES.items():
            cells.append(("notched bar", "notched_bar", f"{label}, {steps} steps",
                          ["geometry.mesh_size=0.01", "loading.value=4e-5",
                           f"loading.steps={steps}", *extra], 120, None))
    for model in ("local", "gradient"):
        for label, extra in SCHEMES.items():
            if model == "local" or label != "staggered plain":
                cells.append(("punch", "punch", f"{model}, {label}",
                              [f'model.regularisation="{model}"', "geometry.mesh_size=0.01",
                               'solver.scheme="staggered"', *extra], 150, None))
    for label in ("staggered Anderson", "newton, dissipation control", "implex"):
        cells.append(("brazilian", "brazilian", f"gradient, {label}",
                      ['model.regularisation="gradient"', "geometry.mesh_size=0.008",
                       "geometry.fine_size=5e-4", "loading.steps=15", *SCHEMES[label]],
                      150, None))
    cells += [("regularisation", "notched_bar", f"{model}, staggered Anderson",
               [f'model.regularisation="{model}"', "geometry.mesh_size=0.01",
                "loading.value=4e-5", "loading.steps=20", 'solver.scheme="staggered"'], 120, None)
              for model in ("local", "gradient", "integral")]
    return cells


# The local punch where the staggered loop stops (docs/stability.md, 15), and the scenes
# where IMPL-EX has to pass a limit point or a snap-back.
PUNCH_VARIANTS = {
    "10 mm mesh": [],
    "12.5 mm mesh": ["geometry.mesh_size=0.0125"],
    "base friction 0.3": ["contact.0.friction=0.3"],
    "1.5 mm deep": ["contact.1.motion=[0.0, -1.5e-3]"],
}


def implex_cells() -> list[tuple]:
    cells = [("implex", "punch", f"local, {variant}, {label}",
              ['model.regularisation="local"', *extra, *SCHEMES[label]], 150, None)
             for variant, extra in PUNCH_VARIANTS.items()
             for label in ("staggered Anderson", "implex")]
    cells += [("implex", "eccentric_blocks", f"{model} implex mu=0.02",
               [f'model.regularisation="{model}"', "contact.0.friction=0.02",
                "contact.1.friction=0.02", 'solver.scheme="implex"'], 120, None)
              for model in ("local", "gradient")]
    cells += [("implex", "block_compression_friction", f"local, {label}", extra, 120, None)
              for label, extra in (("newton, dissipation control", []),
                                   ("implex", ['solver.scheme="implex"']),
                                   ("implex, energy_tolerance 0", ['solver.scheme="implex"',
                                                                   "solver.energy_tolerance=0"]))]
    return cells


STUDIES = {"hertz": hertz_cells, "friction": friction_cells, "schemes": scheme_cells,
           "implex": implex_cells}


def markdown(rows: list[dict]) -> str:
    lines = ["# Stability map", "",
             "Made by `make stability` (`benchmarks/stability.py`): one run per cell, each",
             "bounded by `solver.max_wall_time`. `λ` is how far the run got (1: the end).",
             "`balance` is the largest relative error of the energy balance",
             "W = Ψ + Ψ_c + Φ_d + Φ_f (history.csv's energy_error) over the steps:",
             "small along a path, O(1) where a step jumped across a",
             "snap-back (a run can reach λ = 1 that way). Hertz errors are those of the",
             "fitted half-width and peak pressure.", ""]
    for study in dict.fromkeys(r["study"] for r in rows):
        lines += [f"## {study}", "",
                  "| scene | method | end reached | λ | steps | cuts | Newton its | "
                  "staggered its | time (s) | balance | error a | error p0 | why it stopped |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for r in (r for r in rows if r["study"] == study):
            err = [f"{100 * r[k]:+.3f} %" if r[k] != "" else "" for k in ("error_a", "error_p0")]
            reason = r["reason"]
            if len(reason) > 300:  # its start (what failed) and its end (the hint)
                reason = f"{reason[:100]} … {reason[-200:]}"
            lines.append(f"| {r['scene']} | {r['method']} | {'yes' if r['converged'] else 'no'} "
                         f"| {r['load_factor']:.3f} | {r['steps']} | {r['cuts']} | "
                         f"{r['newton_iterations']} | {r['staggered_iterations']} | "
                         f"{r['time_s']:.1f} | {r['balance_error']:.1e} | {err[0]} | {err[1]} "
                         f"| {reason} |")
        lines.append("")
    return "\n".join(lines)


def chart(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hertz_rows = [r for r in rows if r["study"] == "hertz" and r["error_a"] != ""]
    if not hertz_rows:
        return
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    families = dict.fromkeys(r["method"].rsplit(" gamma", 1)[0] for r in hertz_rows)
    for family in families:
        own = [r for r in hertz_rows if r["method"].rsplit(" gamma", 1)[0] == family]
        gammas = [float(r["method"].rsplit("=", 1)[1]) for r in own]
        axes[0].loglog(gammas, [abs(r["error_p0"]) for r in own], "o-", label=family)
        axes[1].semilogx(gammas, [r["newton_iterations"] for r in own], "o-", label=family)
    axes[0].set(xlabel="γ (penalty) or γ0 (Nitsche)", ylabel="|error of p0|",
                title="Hertz: accuracy")
    axes[1].set(xlabel="γ (penalty) or γ0 (Nitsche)", ylabel="Newton iterations (4 steps)",
                title="Hertz: cost")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _read(path: Path) -> list[dict]:
    """The rows of a map written before, with their types back."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        row["converged"] = row["converged"] == "True"
        for key in ("load_factor", "time_s", "balance_error"):
            row[key] = float(row[key])
        for key in ("steps", "cuts", "newton_iterations", "staggered_iterations"):
            row[key] = int(row[key])
        for key in ("error_a", "error_p0"):
            row[key] = float(row[key]) if row[key] else ""
    return rows


def _merged(old: list[dict], new: list[dict]) -> list[dict]:
    """The old map with the studies run again replaced, in the old map's order."""
    redone = {r["study"] for r in new}
    out, placed = [], set()
    for row in old:
        if row["study"] not in redone:
            out.append(row)
        elif row["study"] not in placed:
            out += [r for r in new if r["study"] == row["study"]]
            placed.add(row["study"])
    return out + [r for r in new if r["study"] not in placed]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=sorted(STUDIES), action="append",
                        help="run only these studies (default: all)")
    args = parser.parse_args()
    rows = []
    for name in args.only or STUDIES:
        for study, scene, method, overrides, wall, measure in STUDIES[name]():
            row = run(study, scene, method, overrides, wall, measure)
            rows.append(row)
            if MPI.COMM_WORLD.rank == 0:
                print(f"{study:14s} {method:40s} {'ok ' if row['converged'] else 'NO '}"
                      f" λ {row['load_factor']:.3f} {row['time_s']:6.1f} s", flush=True)
    if MPI.COMM_WORLD.rank == 0:
        OUT.mkdir(parents=True, exist_ok=True)
        if args.only and (OUT / "stability.csv").exists():
            rows = _merged(_read(OUT / "stability.csv"), rows)
        with open(OUT / "stability.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        (OUT / "stability.md").write_text(markdown(rows) + "\n")
        chart(rows, OUT / "stability.png")


if __name__ == "__main__":
    main()
