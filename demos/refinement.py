"""Thesis scene 4: mesh refinement at the contact zone, triangles and quadrilaterals.

The thesis (fig. V.13, V.14) refines the mesh at a contact and watches D_max: triangles
237 -> 617 elements, D_max 0.19 -> 0.21; quadrilaterals 180 -> 500, 0.27 -> 0.31. Here,
for the local and the gradient model:

- **triangles**, scene ``eccentric_blocks`` (two blocks in Coulomb contact, unstructured
  triangles): element size h, then the interface between the blocks divided twice as
  finely with h elsewhere (``geometry.lower_divisions``: gmsh grades the mesh from the
  interface, a refinement *at the contact*), then h/2 everywhere;
- **quadrilaterals**, scene ``block_compression_friction`` (a block pressed on a frictional
  rigid base): ``two_blocks`` makes quadrilaterals only for blocks of equal widths, and
  both it and ``block`` make them as one structured grid, so the refinement is uniform,
  h then h/2.

``block_compression_friction``'s own 4 mm stalls in softening at ~0.33 of the load, so it
runs to a smaller shortening (``--quad-value``). Writes ``<--table>/refinement.{csv,md}``.

    python demos/refinement.py            # 14 runs, about a minute
    python demos/refinement.py --quick    # coarser meshes, 5 steps: what the tests pin
    mpirun -n 2 python demos/refinement.py
"""

import argparse
from pathlib import Path

from mpi4py import MPI

from contactdamage.post.tables import (
    SUMMARY_COLUMNS,
    markdown,
    summary_row,
    write_csv,
    write_markdown,
)
from contactdamage.run import run_scene
from contactdamage.scene import load_scene

# Fig. V.13 (triangles) and V.14 (quadrilaterals), Cast3M: (elements, D_max) coarse, fine.
THESIS = {"triangle": ((237, 0.19), (617, 0.21)), "quadrilateral": ((180, 0.27), (500, 0.31))}

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--models", nargs="+", default=["local", "gradient"],
                    choices=("local", "gradient", "integral"))
parser.add_argument("--tri-size", type=float, default=0.05, help="triangles' coarse h (m)")
parser.add_argument("--quad-size", type=float, default=0.1, help="quadrilaterals' coarse h (m)")
# At 1.2 mm the triangle mesh of h/2 stalls at 94 % of the load (the staggered loop stops
# converging past the peak); 1 mm keeps every run on the rising branch.
parser.add_argument("--quad-value", type=float, default=-1.0e-3,
                    help="block_compression_friction's top displacement (m)")
parser.add_argument("--quick", action="store_true", help="h doubled, 5 steps")
parser.add_argument("--out", type=Path, default=Path("results/refinement"))
parser.add_argument("--table", type=Path, default=Path("results"),
                    help="folder of refinement.{csv,md} (make demos: docs/results)")
args = parser.parse_args()
comm = MPI.COMM_WORLD

scale, steps = (2.0, 5) if args.quick else (1.0, 10)
h_tri, h_quad = scale * args.tri_size, scale * args.quad_size
interface = round(0.5 / h_tri)  # eccentric_blocks' upper block is 0.5 m wide
BLOCK = f"loading.value={args.quad_value}"
# (cell, scene, mesh, element size, facets on the blocks' interface, thesis level: 0 its
# coarse mesh, 1 its refined one, None, overrides): the coarse mesh of each (cell, scene)
# first. The thesis refined at the contact: its refined triangles are our contact h/2. The
# block on the base is also run with triangles, so that both cells are seen on one scene.
CASES = [
    ("triangle", "eccentric_blocks", "h", h_tri, interface, 0,
     [f"geometry.mesh_size={h_tri}"]),
    ("triangle", "eccentric_blocks", "h, contact h/2", h_tri, 2 * interface, 1,
     [f"geometry.mesh_size={h_tri}", f"geometry.lower_divisions={2 * interface}"]),
    ("triangle", "eccentric_blocks", "h/2", h_tri / 2, 2 * interface, None,
     [f"geometry.mesh_size={h_tri / 2}"]),
    ("quadrilateral", "block_compression_friction", "h", h_quad, None, 0,
     [f"geometry.mesh_size={h_quad}", 'geometry.cell="quadrilateral"', BLOCK]),
    ("quadrilateral", "block_compression_friction", "h/2", h_quad / 2, None, 1,
     [f"geometry.mesh_size={h_quad / 2}", 'geometry.cell="quadrilateral"', BLOCK]),
    ("triangle", "block_compression_friction", "h", h_quad, None, None,
     [f"geometry.mesh_size={h_quad}", BLOCK]),
    ("triangle", "block_compression_friction", "h/2", h_quad / 2, None, None,
     [f"geometry.mesh_size={h_quad / 2}", BLOCK]),
]

rows = []
for model in args.models:
    coarse = {}
    for cell, name, mesh, size, divisions, level, overrides in CASES:
        scene = load_scene(name, overrides + [
            f'model.regularisation="{model}"', f"loading.steps={steps}", "output.plots=false",
            "output.fields=false"])
        out = args.out / f"{model}_{name}_{cell}_{mesh.replace(' ', '').replace(',', '_')}"
        summary = run_scene(scene, out, comm, quiet=True)
        coarse.setdefault((cell, name), summary)
        thesis = THESIS[cell][level] if level is not None else None
        rows.append({
            "cell": cell, "scene": name, "model": model, "mesh": mesh, "mesh_size": size,
            "interface_divisions": divisions,
            "num_cells": summary["num_cells"], "num_dofs": summary["num_dofs"],
            **summary_row(summary),
            "D_max_over_coarse": summary["D_max"] / coarse[cell, name]["D_max"],
            "wall_time_s": summary["wall_time_s"],
            "thesis_elements": thesis[0] if thesis else None,
            "thesis_D_max": thesis[1] if thesis else None,
            "thesis_D_max_over_coarse": thesis[1] / THESIS[cell][0][1] if thesis else None,
        })
        if comm.rank == 0:
            print({k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()},
                  flush=True)

if comm.rank == 0:
    write_csv(rows, args.table / "refinement.csv")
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
        f"Written by `demos/refinement.py` ({steps} load steps). Triangles: scene "
        f"`eccentric_blocks` (μ = 0.5, its 17.5 MPa), element size h = {h_tri:g} m, then the "
        "interface between the blocks divided twice as finely with h elsewhere (gmsh grades "
        "the mesh from it: refined at the contact), then h/2 everywhere. Quadrilaterals: "
        f"scene `block_compression_friction` (μ = 0.5 on the rigid base), top shortened by "
        f"{-args.quad_value * 1e3:g} mm (its own 4 mm stalls in softening at ~0.33 of the "
        f"load), structured grids of h = {h_quad:g} m and h/2 (the generators make "
        "quadrilaterals only as one uniform grid, so there the refinement is uniform), and "
        "the same scene on unstructured triangles of the same h. "
        "The gradient model has each scene's l_c (0.0265 m and 0.075 m). The thesis's fig. "
        "V.13 and V.14 in the last columns.",
        "",
        *table,
    ]
    write_markdown(text, args.table / "refinement.md")
