"""Thesis scene 3: mesh alignment, the eccentric blocks on left and right diagonal meshes.

The built-in scene ``eccentric_blocks`` (mu = 0.5 on both contacts) on two structured
triangle meshes of the same vertices whose diagonals all lean left (``\\``) or right
(``/``), for each model. Measures what the thesis's tables VI.3 and VI.4 report
(convergence, iterations, D_max, stress maxima), the direction and elongation of each
mesh's main damage band, and each model's left/right difference on a common grid: the
mesh's share of the result, which a nonlocal model should shrink.
``demos/mesh_alignment.py`` is its command line.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from contactdamage import api
from contactdamage.post import alignment as al
from contactdamage.post.tables import (
    SUMMARY_COLUMNS,
    markdown,
    summary_row,
    write_csv,
    write_markdown,
)
from contactdamage.studies.options import scene_overrides

SCENE = "eccentric_blocks"
MODELS = ("local", "gradient")
DIAGONALS = ("left", "right")
# Tables VI.3 (local) and VI.4 (nonlocal), Cast3M: (iterations, D_max, sigma_11, sigma_22,
# von Mises), stresses in MPa.
THESIS = {("local", "left"): (15, 0.96, 36, 26, 24.7), ("local", "right"): (28, 0.82, 37, 21, 22.4),
          ("gradient", "left"): (32, 0.97, 25, 17, 16.5),
          ("gradient", "right"): (30, 0.82, 31, 22, 23)}

# Options. The scene's 17.5 MPa (chosen for the friction sweep's D_max ~0.4) leaves the
# local model at D_max 0.40 (left) / 0.76 (right); 20 MPa brings it to the thesis's
# 0.8-0.97 and stays below the peak of the pressure-controlled response: at 21 MPa the
# right mesh stalls in softening at 97 % of the load (20.3 MPa), the left one at 22.5 MPa
# at 95 %. ``band``: the main band is the cells above this fraction of the mesh's D_max;
# ``grid``: grid nodes along the width of the left/right comparison.
DEFAULT = {"value": 20e6, "mesh_size": None, "steps": None, "band": 0.25, "grid": 201}
QUICK = {"mesh_size": 0.05, "steps": 5}


def overrides(model: str, diagonal: str, settings: dict) -> list[str]:
    """The scene overrides of one run."""
    return scene_overrides(settings) + ["output.plots=false", f'model.regularisation="{model}"',
                                        f'geometry.diagonal="{diagonal}"']


def run(model: str, diagonal: str, out: Path, settings: dict, comm=None) -> tuple:
    """One run: its scene, its summary and its cell means of D (on every rank: every
    partition writes the whole mesh's field)."""
    scene = api.scene(SCENE, *overrides(model, diagonal, settings))
    summary = api.run(scene, out, comm=comm).summary
    return scene, summary, al.read_cell_field(out, "D")


def main_band(field: al.CellField, fraction: float) -> tuple[np.ndarray, al.BandOrientation]:
    """The main band and its orientation.

    The main band is the connected zone that holds the most damage (cells with D above
    ``fraction`` of the field's maximum): the second moment of every damaged cell would
    mix the zones under both corners of the upper block.
    """
    main = al.main_band(field.centroids, field.values, fraction * field.values.max(),
                        field.areas)
    return main, al.band_orientation(field.centroids[main], field.values[main],
                                     areas=field.areas[main])


def left_right(left: al.CellField, right: al.CellField, grid: int = 201,
               method: str = "linear") -> al.Difference:
    """Left against right on one grid: the meshes share their vertices but not their cells,
    so the cell centroids differ and the fields are interpolated (linear, Delaunay of each
    mesh's centroids); ``"nearest"`` is a check that the interpolant does not decide."""
    return al.field_difference(left.centroids, left.values, right.centroids, right.values,
                               n=grid, method=method)


def row(model: str, diagonal: str, summary: dict, field: al.CellField, main: np.ndarray,
        band: al.BandOrientation) -> dict:
    """The row of one mesh: the thesis table's columns, the main band, the thesis's values."""
    thesis = THESIS.get((model, diagonal))
    return {
        "model": model, "orientation": diagonal, **summary_row(summary),
        "D_max_cells": float(field.values.max()),
        "band_D_max": float(field.values[main].max()),
        "band_angle_deg": band.angle, "band_elongation": band.ratio,
        "band_cells": band.count, "band_x": band.centroid[0], "band_y": band.centroid[1],
        "num_cells": summary["num_cells"], "wall_time_s": summary["wall_time_s"],
        "thesis_iterations": thesis[0] if thesis else None,
        "thesis_D_max": thesis[1] if thesis else None,
        "thesis_sigma11": thesis[2] if thesis else None,
        "thesis_sigma22": thesis[3] if thesis else None,
        "thesis_von_mises": thesis[4] if thesis else None,
    }


def differences(fields: dict, bands: dict, models, grid: int) -> list[dict]:
    """Each model's left/right measures, and their ratios to the local model's.

    How much the nonlocal model shrinks the mesh's share, against the local one: in D (L2),
    and relative to each model's own damage (the gradient model damages less, so a smaller
    difference in D may only be a smaller D).
    """
    out = []
    for model in models:
        diff = {m: left_right(fields[model, "left"], fields[model, "right"], grid, m)
                for m in ("linear", "nearest")}
        out.append({
            "model": model, "max_diff": diff["linear"].max, "l2_diff": diff["linear"].l2,
            "rms_diff": diff["linear"].rms, "rms_diff_nearest": diff["nearest"].rms,
            "relative_l2": diff["linear"].l2 / diff["linear"].mean_l2,
            "relative_l2_nearest": diff["nearest"].l2 / diff["nearest"].mean_l2,
            "angle_left_deg": bands[model, "left"].angle,
            "angle_right_deg": bands[model, "right"].angle,
            "elongation_left": bands[model, "left"].ratio,
            "elongation_right": bands[model, "right"].ratio})
    local = next((d for d in out if d["model"] == "local"), None)
    for d in out:
        d["l2_ratio_to_local"] = d["l2_diff"] / local["l2_diff"] if local else None
        d["relative_ratio_to_local"] = (d["relative_l2"] / local["relative_l2"]
                                        if local else None)
    return out


def write_tables(rows: list[dict], diffs: list[dict], fields: dict, bands: dict,
                 settings: dict, mesh_size: float, folder: Path) -> None:
    """``mesh_alignment.{csv,md}`` and the damage maps ``mesh_alignment.png``; prints the
    markdown. Rank 0 only."""
    folder.mkdir(parents=True, exist_ok=True)
    # One CSV: each row also carries its model's left/right measures.
    for r in rows:
        measures = next(d for d in diffs if d["model"] == r["model"])
        r.update({f"lr_{k}": v for k, v in measures.items() if k != "model"})
    write_csv(rows, folder / "mesh_alignment.csv")
    table = markdown(rows, {
        "model": ("model", ""), "orientation": ("orientation", ""), **SUMMARY_COLUMNS,
        "band_D_max": ("main band's D_max", ".3f"),
        "band_angle_deg": ("main band angle (°)", ".0f"),
        "band_elongation": ("band elongation", ".1f"), "band_cells": ("band cells", "d"),
        "thesis_iterations": ("thesis: iterations", "d"), "thesis_D_max": ("thesis D_max", "g"),
        "thesis_sigma11": ("thesis σ11", "g"), "thesis_sigma22": ("thesis σ22", "g"),
        "thesis_von_mises": ("thesis von Mises", "g")})
    difference_table = markdown(diffs, {
        "model": ("model", ""), "max_diff": ("max abs(D_left − D_right)", ".3f"),
        "l2_diff": ("L2 (m)", ".4f"), "rms_diff": ("RMS = L2 / √area", ".4f"),
        "relative_l2": ("relative L2", ".3f"),
        "relative_l2_nearest": ("relative L2, nearest", ".3f"),
        "l2_ratio_to_local": ("L2 / local's", ".2f"),
        "relative_ratio_to_local": ("relative L2 / local's", ".2f"),
        "angle_left_deg": ("band angle, left (°)", ".0f"),
        "angle_right_deg": ("band angle, right (°)", ".0f"),
        "elongation_left": ("elongation, left", ".1f"),
        "elongation_right": ("elongation, right", ".1f")})
    text = [
        "# Mesh alignment: the eccentric blocks on left and right diagonal meshes",
        "",
        f"Written by `demos/mesh_alignment.py` (scene `eccentric_blocks`, μ = 0.5 on both "
        f"contacts, pressure {settings['value'] / 1e6:g} MPa, structured triangles of size "
        f"{mesh_size:g} m, "
        f"{rows[0]['num_cells']} cells; the gradient model with the scene's l_c). The thesis's "
        "tables VI.3 and VI.4 in the last columns (its iterations are those of its global "
        "algorithm at convergence; ours are staggered iterations summed over the load steps). "
        f"Main band: of the connected zones of cells with D above {settings['band']:g} × the "
        "mesh's D_max, the one that holds the most damage ∫D dA (`alignment.main_band`); its "
        "direction the major axis of their D·area-weighted second moment "
        "(`alignment.band_orientation`; 0° horizontal, 90° vertical, elongation = major / "
        "minor moment).",
        "",
        *table,
        "",
        "Left against right (`alignment.field_difference`: cell means of D sampled on a "
        f"common {settings['grid']}-node grid, linear interpolation of each mesh's centroids, "
        "or the nearest centroid as a check; the RMS is the L2 norm over the square root of "
        "the area, in units of D; relative L2 = ‖D_left − D_right‖ / ‖(D_left + D_right) / 2‖). "
        "The ratios compare each model's left/right difference with the local model's: "
        "below 1, the model is less steered by the mesh.",
        "",
        *difference_table,
    ]
    write_markdown(text, folder / "mesh_alignment.md")

    from contactdamage.plots import damage_axes, plt

    models = list(dict.fromkeys(model for model, _ in fields))
    fig, axes = plt.subplots(1, 2 * len(models), figsize=(4.2 * 2 * len(models), 4),
                             constrained_layout=True, squeeze=False)
    for i, (model, diagonal) in enumerate((m, d) for m in models for d in DIAGONALS):
        field, band, ax = fields[model, diagonal], bands[model, diagonal], axes[0, i]
        # One colour scale per model, so that its left and right maps compare by eye.
        vmax = max(fields[model, d].values.max() for d in DIAGONALS)
        cells = damage_axes(ax, field.polygons, field.values, f"{model}, {diagonal}", vmax)
        # The main band's axis, as long as its extent along it (two standard deviations).
        angle = np.radians(band.angle)
        half = 2.0 * np.sqrt(band.moments[0]) * np.array([np.cos(angle), np.sin(angle)])
        ax.plot(*np.transpose([band.centroid - half, band.centroid + half]), "c-", lw=1.5)
        fig.colorbar(cells, ax=ax, shrink=0.8)
    fig.savefig(folder / "mesh_alignment.png", dpi=110)
