"""Mesh objectivity: the notched bar in tension, local against nonlocal Mazars damage.

Meshes h = l_c/2, l_c/4, ... l_c/2^levels in the band where damage localises, for each of
the local, gradient-enhanced and integral models. The local model's peak load and damage
band follow the mesh; the nonlocal models converge to a band of finite width. Measures the
peak force, the dissipated energy and the damage band's width (its full width at half
maximum along a line l_c above the notch tip), and compares the gradient and integral
profiles on one mesh. ``demos/objectivity.py`` is its command line (docs/nonlocal.md).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contactdamage import api
from contactdamage.post.tables import write_csv

SCENE = "notched_bar"
MODELS = ("local", "gradient", "integral")
# The displacement of the bar's end and the staggered loop's tolerance of every run.
LOADING = ["loading.value=2.4e-5", "solver.damage_tolerance=1e-5"]
STEPS = 48

# Options: the meshes h = l_c / 2 ... l_c / 2^levels.
DEFAULT = {"levels": 3}
QUICK = {"levels": 1}


def mesh_size(level: int) -> float:
    """h = l_c / 2^level, l_c the scene's."""
    return api.scene(SCENE).model.length / 2**level


def overrides(model: str, level: int, steps: int = STEPS) -> list[str]:
    """A model on the mesh of a level, loaded to the study's displacement in ``steps``."""
    return [f'model.regularisation="{model}"', f"geometry.mesh_size={mesh_size(level)}",
            LOADING[0], f"loading.steps={steps}", LOADING[1], 'solver.scheme="staggered"']


def profile_line() -> list[float]:
    """The line of the damage profile: across the band, l_c above the notch tip."""
    base = api.scene(SCENE)
    g, y = base.geometry, base.geometry.notch_depth + base.model.length
    return [0.5 * g.width - g.band_width, y, 0.5 * g.width + g.band_width, y]


def study_overrides(model: str, level: int) -> list[str]:
    """The overrides of the study's run: the profile, no fields; Newton with the damage
    tangent for the local model, which follows it past the sudden softening at the notch
    corner, where the staggered loop stalls."""
    return overrides(model, level) + [
        f"output.profile={profile_line()}", "output.fields=false", "output.plots=false"
    ] + (['solver.scheme="newton"'] if model == "local" else [])


def curve(results: api.Results) -> tuple[np.ndarray, np.ndarray]:
    """The force against the displacement from the unloaded start."""
    h = results.history
    return np.concatenate([[0.0], h["displacement"]]), np.concatenate([[0.0], h["force"]])


def dissipated_energy(u: np.ndarray, f: np.ndarray) -> float:
    """Dissipated energy (J) of a force-displacement curve: the external work less the
    elastic energy left (damage unloads to the origin)."""
    return np.trapz(f, u) - 0.5 * f[-1] * u[-1]


def band_width(s: np.ndarray, D: np.ndarray) -> float:
    """Width of the damage band along a profile (m): at half its maximum (FWHM), which needs
    no threshold on D itself; 0 without damage."""
    band = s[D >= 0.5 * D.max()]
    return band.max() - band.min() if D.max() > 0 else 0.0


def run(model: str, level: int, out: Path, comm=None) -> tuple[dict, tuple, tuple]:
    """One run: its row, its curve (u, f) and its damage profile across the band (s from
    the middle, D)."""
    results = api.run(SCENE, out, *study_overrides(model, level), comm=comm)
    summary = results.summary
    profile = np.genfromtxt(out / "profile.csv", delimiter=",", names=True)
    u, f = curve(results)
    row = {"model": model, "h": mesh_size(level), "h/l_c": 1 / 2**level,
           "dofs": summary["num_dofs"], "converged": summary["converged"], "u_reached": u[-1],
           "peak_force_N": summary["peak_force"], "dissipated_J": dissipated_energy(u, f),
           "band_width_m": band_width(profile["s"], profile["D"]),
           "D_line_max": profile["D"].max(),
           "D_max": summary["D_max"], "staggered_its": summary["staggered_iterations"],
           "wall_time_s": summary["wall_time_s"]}
    return row, (u, f), (profile["s"] - profile["s"][-1] / 2, profile["D"])


def write_tables(rows: list[dict], curves: dict, profiles: dict, models: list[str],
                 levels: int, folder: Path) -> list[str]:
    """``objectivity.{csv,md,png}`` (the force-displacement curves and the damage profiles);
    returns the markdown lines. Rank 0 only.

    Args:
        rows: The rows of :func:`run`.
        curves, profiles: (model, level) -> the curve and the profile of :func:`run`.
        models: The models, in the order of the figure's columns.
        levels: The number of meshes.
        folder: Where the tables go.
    """
    write_csv(rows, folder / "objectivity.csv")
    lines = ["| model | h/l_c | dofs | converged | u reached (µm) | peak force (N) | change "
             "| dissipated (mJ) | change | band FWHM (mm) | D max on line | its | time (s) |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for i, r in enumerate(rows):
        prev = rows[i - 1] if i and rows[i - 1]["model"] == r["model"] else None
        dp = f"{100 * (r['peak_force_N'] / prev['peak_force_N'] - 1):+.1f} %" if prev else ""
        de = f"{100 * (r['dissipated_J'] / prev['dissipated_J'] - 1):+.1f} %" if prev else ""
        lines.append(f"| {r['model']} | {r['h/l_c']:g} | {r['dofs']} | {r['converged']} "
                     f"| {1e6 * r['u_reached']:.1f} | {r['peak_force_N']:.0f} | {dp} "
                     f"| {1e3 * r['dissipated_J']:.3f} | {de} | {1e3 * r['band_width_m']:.1f} "
                     f"| {r['D_line_max']:.3f} | {r['staggered_its']} | {r['wall_time_s']:.1f} |")
    # Gradient against integral on the same mesh: the damage profiles across the band.
    if {"gradient", "integral"} <= set(models):
        lines += ["", "Gradient against integral, damage across the band l_c above the notch "
                  "(same mesh, same final displacement):", "",
                  "| h/l_c | max abs(D_grad - D_int) | L2 difference / L2 norm | "
                  "time integral / gradient |", "|---|---|---|---|"]
        for level in range(1, levels + 1):
            (_, dg), (_, di) = profiles["gradient", level], profiles["integral", level]
            tg, ti = (next(r["wall_time_s"] for r in rows if r["model"] == m
                           and r["h/l_c"] == 1 / 2**level) for m in ("gradient", "integral"))
            lines.append(f"| {1 / 2**level:g} | {np.max(np.abs(dg - di)):.3f} | "
                         f"{np.linalg.norm(dg - di) / np.linalg.norm(dg):.3f} | {ti / tg:.2f} |")
    (folder / "objectivity.md").write_text("\n".join(lines) + "\n")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(models), figsize=(4.2 * len(models), 6.5),
                             constrained_layout=True, squeeze=False)
    for j, model in enumerate(models):
        for level in range(1, levels + 1):
            u, f = curves[model, level]
            axes[0, j].plot(1e6 * u, f, "-", label=f"h = l_c/{2**level}")
            s, d = profiles[model, level]
            axes[1, j].plot(1e3 * s, d, "-", label=f"h = l_c/{2**level}")
        axes[0, j].set(title=model, xlabel="displacement (µm)", ylabel="force (N)")
        axes[1, j].set(xlabel="x - L/2 (mm)", ylabel="D, l_c above the notch tip")
        axes[0, j].legend()
    fig.savefig(folder / "objectivity.png", dpi=110)
    return lines
