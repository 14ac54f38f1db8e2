"""Thesis scene 5: the Brazilian splitting test (NF P 18-408), local against nonlocal.

The built-in scene ``brazilian`` (a quarter of the cylinder's section on a bearing strip,
plane strain): once elastic, to check the tensile stress at the centre against
``2P/(pi D L)``; then with Mazars damage for each model, to see where it fails: under the
load (crushing, the local model) or along the loaded diameter (splitting, the nonlocal
one). Measures the peak load, the splitting tensile strength ``2 P_peak / (pi D L)`` against
the material's tensile strength ``E kappa0``, and where ``D_t > 0.9`` lies along the loaded
diameter. ``demos/brazilian.py`` is its command line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contactdamage import api
from contactdamage.post.alignment import read_cell_field
from contactdamage.post.tables import markdown, write_csv
from contactdamage.studies.options import scene_overrides

SCENE = "brazilian"
MODELS = ("local", "gradient")
# Fig. VI.19 (local: crushing under the load) and VI.20 (nonlocal: split along the loaded
# diameter), Cast3M: the damage maxima the thesis reports.
THESIS = {"local": {"D_c_max": 0.70}, "gradient": {"D_t_max": 0.98, "D_c_max": 0.42}}

# Options: None keeps the scene file's value (4 mm, 30 steps). The quick mesh is the tests'.
DEFAULT = {"mesh_size": None, "fine_size": None, "steps": None}
QUICK = {"mesh_size": 0.008, "fine_size": 5e-4, "steps": 15}

# The elastic check: one step, the stress sampled along the loaded diameter (x = 0).
ELASTIC = ["materials.cylinder.elastic=true", "loading.steps=1", "output.plots=false",
           "output.profile=[1e-5, 0.0, 1e-5, 0.08]", "output.profile_points=161"]
# Past the peak the staggered loop stalls (docs/thesis_scenes.md): 3 cuts, not 6.
DAMAGE = ["solver.max_step_cuts=3"]
CRACKED = 0.9  # D_t above it: the cell is split

COLUMNS = {
    "model": ("model", ""), "converged": ("converged", ""), "steps": ("steps", "d"),
    "peak_load_kN": ("peak load P (kN)", ".1f"),
    "splitting_strength_MPa": ("2P/(πDL) (MPa)", ".2f"),
    "tensile_strength_MPa": ("f_t = E κ0 (MPa)", ".2f"), "D_t_max": ("D_t max", ".3f"),
    "D_c_max": ("D_c max", ".3f"), "D_t>0.9_from_y_mm": ("D_t > 0.9 from y (mm)", ".1f"),
    "D_t>0.9_to_y_mm": ("to y (mm)", ".1f"), "D_t>0.9_max_x_mm": ("within x (mm)", ".1f"),
    "D_c_max_at_y_mm": ("D_c max at y (mm)", ".1f"),
    "thesis_D_t_max": ("thesis D_t max", "g"), "thesis_D_c_max": ("thesis D_c max", "g")}


def splitting_stress(load: float, scene) -> float:
    """``2P/(pi D L)`` (Pa) of a line load ``load`` on the whole cylinder (N): the tensile
    stress at the centre of an elastic disk (Timoshenko & Goodier)."""
    return 2 * load / (np.pi * 2 * scene.geometry.radius * scene.model.thickness)


def cylinder_load(summary: dict) -> float:
    """The whole cylinder's load (N) from the quarter model's peak reaction: 2 x it."""
    return 2 * summary["peak_force"]


def elastic_scene(*extra: str):
    """The elastic check's scene: the built-in one (changed by ``extra``), elastic."""
    return api.scene(SCENE, *extra, *ELASTIC)


def centre_stress_ratio(scene, results: api.Results) -> np.ndarray:
    """sigma_xx / (2P/(pi D L)) of an elastic run over the central quarter of the loaded
    diameter (y from 0.75 R to R; y is the distance from the load point), the DG0 cell means
    of ``profile.csv``."""
    profile = np.genfromtxt(results.folder / "profile.csv", delimiter=",", names=True)
    R = scene.geometry.radius
    middle = (profile["y"] > 0.75 * R) & (profile["y"] < 0.999 * R)
    return profile["sigma_xx"][middle] / splitting_stress(cylinder_load(results.summary), scene)


def damage_overrides(model: str, settings: dict, *extra: str) -> list[str]:
    """The scene overrides of a run with damage."""
    return DAMAGE + scene_overrides(settings) + list(extra) + [f'model.regularisation="{model}"']


def cylinder_fields(folder: Path) -> dict:
    """The cylinder's cells of a run (the strip, below y = 0, is elastic): ``x``, ``y`` of
    their centroids, ``polygons`` and the cell means of ``D``, ``D_t``, ``D_c``."""
    cylinder = {}
    for name in ("D", "D_t", "D_c"):
        field = read_cell_field(folder, name)
        inside = field.centroids[:, 1] > 0
        cylinder[name] = field.values[inside]
        cylinder["x"], cylinder["y"] = field.centroids[inside, 0], field.centroids[inside, 1]
        cylinder["polygons"] = field.polygons[inside]
    return cylinder


def crack(cylinder: dict) -> dict:
    """Where the cells with D_t > 0.9 lie (m; NaN where there are none): ``from_y``,
    ``to_y`` (y is the distance from the load point along the loaded diameter, R its
    centre), ``max_x`` (their largest distance from it)."""
    cracked = cylinder["D_t"] > CRACKED
    y = cylinder["y"][cracked]
    return {"from_y": min(y, default=np.nan), "to_y": max(y, default=np.nan),
            "max_x": max(cylinder["x"][cracked], default=np.nan)}


def diameter_share(cylinder: dict, R: float) -> float:
    """The share of the loaded diameter that is split: of the cells within 5 mm of x = 0 and
    0.05 R < y < 0.95 R, those with D_t > 0.9."""
    x, y = cylinder["x"], cylinder["y"]
    diameter = (x < 0.005) & (y > 0.05 * R) & (y < 0.95 * R)
    return float(np.mean(cylinder["D_t"][diameter] > CRACKED))


def run(model: str, out: Path, settings: dict, *extra: str, comm=None) -> tuple:
    """One run with damage: its scene, summary and cylinder fields (:func:`cylinder_fields`).

    Args:
        model: ``local``, ``gradient`` or ``integral``.
        out: The results folder.
        settings: The options (``DEFAULT``, ``QUICK`` or a mix).
        extra: More overrides (``--set``), before the model.
        comm: The communicator (``MPI.COMM_WORLD`` by default).
    """
    scene = api.scene(SCENE, *damage_overrides(model, settings, *extra))
    summary = api.run(scene, out, comm=comm).summary
    return scene, summary, cylinder_fields(out)


def row(model: str, scene, summary: dict, cylinder: dict) -> dict:
    """The row of one run with damage."""
    params = scene.materials["cylinder"]
    P_peak = cylinder_load(summary)
    where = crack(cylinder)
    return {
        "model": model, "converged": summary["converged"], "reason": summary["reason"],
        "steps": summary["steps"], "dofs": summary["num_dofs"],
        "peak_load_kN": P_peak / 1e3,
        "splitting_strength_MPa": splitting_stress(P_peak, scene) / 1e6,
        "tensile_strength_MPa": params.E * params.kappa0 / 1e6,
        "D_max": summary["D_max"], "D_t_max": summary["D_t_max"], "D_c_max": summary["D_c_max"],
        "D_t>0.9_from_y_mm": 1e3 * where["from_y"],
        "D_t>0.9_to_y_mm": 1e3 * where["to_y"],
        "D_t>0.9_max_x_mm": 1e3 * where["max_x"],
        "D_c_max_at_y_mm": 1e3 * cylinder["y"][np.argmax(cylinder["D_c"])],
        "wall_time_s": summary["wall_time_s"],
        "thesis_D_t_max": THESIS.get(model, {}).get("D_t_max"),
        "thesis_D_c_max": THESIS.get(model, {}).get("D_c_max"),
    }


def write_tables(ratio: np.ndarray, rows: list[dict], maps: dict, R: float,
                 folder: Path) -> list[str]:
    """``brazilian.{csv,md}`` and the damage maps ``brazilian.png``; returns the markdown.
    Rank 0 only.

    Args:
        ratio: The elastic check's :func:`centre_stress_ratio`.
        rows: The rows of the runs with damage.
        maps: model -> its :func:`cylinder_fields`.
        R: The cylinder's radius (m).
        folder: Where the tables go.
    """
    write_csv(rows, folder / "brazilian.csv")
    lines = [f"Elastic: σ_xx at the centre / (2P/(πDL)) = {ratio.min():.4f} to "
             f"{ratio.max():.4f} over the central quarter of the loaded diameter.", ""]
    lines += markdown(rows, COLUMNS)
    lines += ["", "y is the distance from the load point along the loaded diameter (the "
              f"centre is at y = {1e3 * R:.0f} mm); last converged state of each run."]
    (folder / "brazilian.md").write_text("\n".join(lines) + "\n")

    import matplotlib.pyplot as plt

    from contactdamage.plots import damage_axes

    fig, axes = plt.subplots(1, len(maps), figsize=(4 * len(maps), 3.8),
                             constrained_layout=True, squeeze=False)
    for ax, (model, m) in zip(axes[0], maps.items(), strict=True):
        cells = damage_axes(ax, 1e3 * m["polygons"], m["D"], f"{model}: D", vmax=1.0)
        ax.set(xlabel="x (mm)", ylabel="y (mm) from the load point")
    fig.colorbar(cells, ax=axes[0, -1])
    fig.savefig(folder / "brazilian.png", dpi=110)
    return lines
