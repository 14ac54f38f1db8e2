"""Mesh alignment, measured: a symmetric two-block scene on left and right diagonal meshes.

A narrower block (0.5 m x 0.5 m) pressed centrally on a 1 m x 1 m block, both concrete
(compression set, plane stress), frictionless penalty contact on a matched interface,
imposed shortening of the top. The scene is symmetric about x = 0.5, so any left-right
asymmetry of the damage is the mesh's doing. For each model, on the ``diagonal = "left"``
and ``"right"`` meshes, it measures D_max, the asymmetry of D about x = 0.5
(:func:`contactdamage.post.alignment.asymmetry`), the orientation of the damaged zone in
each half, and the left field against the mirrored right one (cell by cell: the mirror of a
left mesh is a right mesh, so this must vanish up to the solver's tolerance).
``demos/alignment_probe.py`` is its command line.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

from contactdamage import api
from contactdamage.post import alignment as al
from contactdamage.post.tables import table, write_markdown

# The probe's scene, beside this module; the study sets the diagonal, the mesh size, the
# model and the load.
SCENE = Path(__file__).with_name("alignment_probe.toml")
MODELS = ("local", "gradient")
DIAGONALS = ("left", "right")
AXIS = 0.5  # the scene's symmetry axis, x = 0.5

# Options: the element size (m), the final top displacement (m; the local model stops
# converging, a snap-back, at 8.1e-4 on the 0.05 mesh: stay below), the load steps and the
# damage above which a cell belongs to a half's damaged zone.
DEFAULT = {"mesh_size": 0.05, "value": -8.0e-4, "steps": 16, "threshold": 0.3}
QUICK = {"mesh_size": 0.1, "steps": 8}


def scene(model: str, diagonal: str, settings: dict):
    """The probe's scene for a model on a mesh."""
    data = tomllib.loads(SCENE.read_text())
    data["geometry"].update(diagonal=diagonal, mesh_size=settings["mesh_size"])
    data["model"]["regularisation"] = model
    data["loading"].update(value=settings["value"], steps=settings["steps"])
    data["name"] = f"alignment_probe_{model}_{diagonal}"
    return api.scene(data)


def run(model: str, diagonal: str, out: Path, settings: dict, comm=None) -> tuple:
    """One run: its summary and its cell means of D."""
    summary = api.run(scene(model, diagonal, settings), out, comm=comm).summary
    return summary, al.read_cell_field(out, "D")


def halves(field: al.CellField, threshold: float) -> list[str]:
    """The damaged zone (D above ``threshold``) of each half, x < 0.5 and x > 0.5: its
    direction, elongation and cells, in words."""
    out = []
    for side in (field.centroids[:, 0] < AXIS, field.centroids[:, 0] > AXIS):
        try:
            o = al.band_orientation(field.centroids[side], field.values[side], threshold,
                                    field.areas[side])
            out.append(f"{o.angle:.0f}° (ratio {o.ratio:.1f}, {o.count} cells)")
        except ValueError:
            out.append(f"none above {threshold}")
    return out


def rows(summaries: dict, fields: dict, models, threshold: float) -> list[list[str]]:
    """The table's rows, a model and a mesh each: (model, diagonal) -> summary and field."""
    out = []
    for model in models:
        left, right = fields[model, "left"], fields[model, "right"]
        mirrored = al.field_difference(left.centroids, left.values, right.centroids,
                                       right.values, mirror_b_about=AXIS, method="matched",
                                       areas=left.areas)
        for diagonal, f in (("left", left), ("right", right)):
            s = summaries[model, diagonal]
            asym = al.asymmetry(f.centroids, f.values, axis=AXIS, method="nearest")
            out.append([model, diagonal, "yes" if s["converged"] else "no",
                        f"{s['staggered_iterations']}", f"{s['D_max']:.3f}",
                        f"{f.values.max():.3f}", f"{asym.rms:.4f}",
                        f"{asym.rms / max(f.values.max(), 1e-300):.3f}",
                        *halves(f, threshold), f"{mirrored.max:.1e}"])
    return out


def write_table(table_rows: list[list[str]], settings: dict, folder: Path) -> None:
    """``alignment_probe.md``; prints it. Rank 0 only."""
    threshold = settings["threshold"]
    heads = ["model", "diagonal", "converged", "staggered its", "D_max (points)",
             "D_max (cells)", "asymmetry RMS", "RMS / D_max (cells)",
             f"zone D > {threshold}, x < 0.5", "x > 0.5", "left − mirrored right (max)"]
    cells = round(1.0 / settings["mesh_size"])
    text = [
        "# Mesh alignment probe: a symmetric scene on left and right diagonal meshes",
        "",
        f"Written by `demos/alignment_probe.py` (mesh_size {settings['mesh_size']}: the lower "
        f"block {cells} x {cells} rectangles, 2 triangles each; top shortened by "
        f"{-settings['value']:g} m in {settings['steps']} steps; l_c = 0.075 m for the gradient "
        "model). "
        "The scene is symmetric about x = 0.5, so the asymmetry of D about it "
        "(`alignment.asymmetry`, nearest-point sampling on a 201-node grid) is the mesh's "
        "doing; its max is not shown: nearest sampling of a field that jumps from cell to "
        "cell makes it the largest such jump. The zones are the principal axis of the "
        "D-weighted second moment of the cells with D above the threshold in each half "
        "(0° = horizontal). The last column "
        "compares the left mesh's field with the mirror image of the right mesh's, cell by "
        "cell: the mirror of a left mesh is a right mesh, so it vanishes up to the solver's "
        "tolerance, which checks the pipeline, not the physics.",
        "",
        *table(heads, table_rows),
    ]
    write_markdown(text, folder / "alignment_probe.md")
