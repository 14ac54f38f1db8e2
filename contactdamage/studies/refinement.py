"""Thesis scene 4: mesh refinement at the contact zone, triangles and quadrilaterals.

The thesis (fig. V.13, V.14) refines the mesh at a contact and watches D_max: triangles
237 -> 617 elements, D_max 0.19 -> 0.21; quadrilaterals 180 -> 500, 0.27 -> 0.31. Here,
for each model:

- **triangles**, scene ``eccentric_blocks`` (two blocks in Coulomb contact, unstructured
  triangles): element size h, then the interface between the blocks divided twice as
  finely with h elsewhere (``geometry.lower_divisions``: gmsh grades the mesh from the
  interface, a refinement *at the contact*), then h/2 everywhere;
- **quadrilaterals**, scene ``block_compression_friction`` (a block pressed on a frictional
  rigid base): ``two_blocks`` makes quadrilaterals only for blocks of equal widths, and
  both it and ``block`` make them as one structured grid, so the refinement is uniform,
  h then h/2.

``block_compression_friction``'s own 4 mm stalls in softening at ~0.33 of the load, so it
runs to a smaller shortening (option ``quad_value``). ``demos/refinement.py`` is its
command line.
"""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

from contactdamage import api
from contactdamage.post.tables import (
    SUMMARY_COLUMNS,
    markdown,
    summary_row,
    write_csv,
    write_markdown,
)

MODELS = ("local", "gradient")
# Fig. V.13 (triangles) and V.14 (quadrilaterals), Cast3M: (elements, D_max) coarse, fine.
THESIS = {"triangle": ((237, 0.19), (617, 0.21)), "quadrilateral": ((180, 0.27), (500, 0.31))}

# Options: the triangles' and the quadrilaterals' coarse h (m), block_compression_friction's
# top displacement (m) and the load steps. At 1.2 mm the triangle mesh of h/2 stalls at
# 94 % of the load (the staggered loop stops converging past the peak); 1 mm keeps every
# run on the rising branch.
DEFAULT = {"tri_size": 0.05, "quad_size": 0.1, "quad_value": -1.0e-3, "steps": 10}
QUICK = {"tri_size": 0.1, "quad_size": 0.2, "steps": 5}


class Case(NamedTuple):
    """One mesh of the study.

    Attributes:
        cell: ``triangle`` or ``quadrilateral``.
        scene: The built-in scene.
        mesh: ``h``, ``h, contact h/2`` or ``h/2``.
        size: Element size (m).
        divisions: Facets on the blocks' interface (None without one).
        level: The thesis's mesh it stands for: 0 its coarse one, 1 its refined one, None.
        overrides: The case's scene overrides.
    """

    cell: str
    scene: str
    mesh: str
    size: float
    divisions: int | None
    level: int | None
    overrides: list[str]


def cases(settings: dict) -> list[Case]:
    """The meshes, the coarse mesh of each (cell, scene) first.

    The thesis refined at the contact: its refined triangles are our contact h/2. The block
    on the base is also run with triangles, so that both cells are seen on one scene.
    """
    h_tri, h_quad = settings["tri_size"], settings["quad_size"]
    interface = round(0.5 / h_tri)  # eccentric_blocks' upper block is 0.5 m wide
    block = f"loading.value={settings['quad_value']}"
    return [
        Case("triangle", "eccentric_blocks", "h", h_tri, interface, 0,
             [f"geometry.mesh_size={h_tri}"]),
        Case("triangle", "eccentric_blocks", "h, contact h/2", h_tri, 2 * interface, 1,
             [f"geometry.mesh_size={h_tri}", f"geometry.lower_divisions={2 * interface}"]),
        Case("triangle", "eccentric_blocks", "h/2", h_tri / 2, 2 * interface, None,
             [f"geometry.mesh_size={h_tri / 2}"]),
        Case("quadrilateral", "block_compression_friction", "h", h_quad, None, 0,
             [f"geometry.mesh_size={h_quad}", 'geometry.cell="quadrilateral"', block]),
        Case("quadrilateral", "block_compression_friction", "h/2", h_quad / 2, None, 1,
             [f"geometry.mesh_size={h_quad / 2}", 'geometry.cell="quadrilateral"', block]),
        Case("triangle", "block_compression_friction", "h", h_quad, None, None,
             [f"geometry.mesh_size={h_quad}", block]),
        Case("triangle", "block_compression_friction", "h/2", h_quad / 2, None, None,
             [f"geometry.mesh_size={h_quad / 2}", block]),
    ]


def overrides(case: Case, model: str, steps: int) -> list[str]:
    """The scene overrides of one run."""
    return case.overrides + [f'model.regularisation="{model}"', f"loading.steps={steps}",
                             "output.plots=false", "output.fields=false"]


def folder_name(case: Case, model: str) -> str:
    """The results folder of a run, within the study's."""
    return f"{model}_{case.scene}_{case.cell}_{case.mesh.replace(' ', '').replace(',', '_')}"


def run(case: Case, model: str, steps: int, out: Path, comm=None) -> dict:
    """One run's summary."""
    return api.run(case.scene, out, *overrides(case, model, steps), comm=comm).summary


def row(case: Case, model: str, summary: dict, coarse: dict) -> dict:
    """The row of one run; ``coarse``: the summary of its (cell, scene)'s coarse mesh."""
    thesis = THESIS[case.cell][case.level] if case.level is not None else None
    return {
        "cell": case.cell, "scene": case.scene, "model": model, "mesh": case.mesh,
        "mesh_size": case.size, "interface_divisions": case.divisions,
        "num_cells": summary["num_cells"], "num_dofs": summary["num_dofs"],
        **summary_row(summary),
        "D_max_over_coarse": summary["D_max"] / coarse["D_max"],
        "wall_time_s": summary["wall_time_s"],
        "thesis_elements": thesis[0] if thesis else None,
        "thesis_D_max": thesis[1] if thesis else None,
        "thesis_D_max_over_coarse": thesis[1] / THESIS[case.cell][0][1] if thesis else None,
    }


def write_tables(rows: list[dict], settings: dict, folder: Path) -> None:
    """``refinement.{csv,md}``; prints the markdown. Rank 0 only."""
    write_csv(rows, folder / "refinement.csv")
    table = markdown(rows, {
        "cell": ("cells", ""), "scene": ("scene", ""), "model": ("model", ""),
        "mesh": ("mesh", ""), "mesh_size": ("h (m)", "g"),
        "interface_divisions": ("interface facets", "d"), "num_cells": ("elements", "d"),
        **SUMMARY_COLUMNS, "D_max_over_coarse": ("D_max / coarse", ".3f"),
        "thesis_elements": ("thesis: elements", "d"), "thesis_D_max": ("thesis D_max", "g"),
        "thesis_D_max_over_coarse": ("thesis D_max / coarse", ".3f")})
    text = [
        "# Mesh refinement at the contact zone: triangles and quadrilaterals",
        "",
        f"Written by `demos/refinement.py` ({settings['steps']} load steps). Triangles: scene "
        f"`eccentric_blocks` (μ = 0.5, its 17.5 MPa), element size h = {settings['tri_size']:g} "
        "m, then the interface between the blocks divided twice as finely with h elsewhere "
        "(gmsh grades the mesh from it: refined at the contact), then h/2 everywhere. "
        "Quadrilaterals: scene `block_compression_friction` (μ = 0.5 on the rigid base), top "
        f"shortened by {-settings['quad_value'] * 1e3:g} mm (its own 4 mm stalls in softening "
        "at ~0.33 of the load), structured grids of h = "
        f"{settings['quad_size']:g} m and h/2 (the generators make "
        "quadrilaterals only as one uniform grid, so there the refinement is uniform), and "
        "the same scene on unstructured triangles of the same h. "
        "The gradient model has each scene's l_c (0.0265 m and 0.075 m). The thesis's fig. "
        "V.13 and V.14 in the last columns.",
        "",
        *table,
    ]
    write_markdown(text, folder / "refinement.md")
