"""Mesh alignment, measured: a symmetric two-block scene on left and right diagonal meshes.

A narrower block (0.5 m x 0.5 m) pressed centrally on a 1 m x 1 m block, both concrete
(compression set, plane stress), frictionless penalty contact on a matched interface,
imposed shortening of the top. The scene is symmetric about x = 0.5, so any left-right
asymmetry of the damage is the mesh's doing. For the local and the gradient model, on the
``diagonal = "left"`` and ``"right"`` meshes, it reports D_max, the asymmetry of D about
x = 0.5 (``contactdamage.post.alignment.asymmetry``), the orientation of the damaged zone in
each half (D > 0.3), and the left field against the mirrored right one (point by point:
the mirror of a left mesh is a right mesh, so this must vanish up to the solver
tolerance). Writes ``<--table>/alignment_probe.md``.

    python demos/alignment_probe.py                  # mesh_size 0.05 (about a minute)
    python demos/alignment_probe.py --mesh-size 0.025
"""

import argparse
import logging
import tomllib
from pathlib import Path

from mpi4py import MPI

from contactdamage.post import alignment as al
from contactdamage.run import run_scene
from contactdamage.scene import scene_from_dict

SCENE = """
name = "alignment_probe"
[geometry]
generator = "two_blocks"
width = 1.0
height = 1.0
upper_width = 0.5
upper_height = 0.5
upper_offset = 0.25
interface = "matched"
[model]
hypothesis = "plane_stress"
length = 0.075
[materials.lower]
preset = "compression"
[materials.upper]
preset = "compression"
[[supports]]
group = "bottom"
fix = ["y"]
[[supports]]
point = [0.0, 0.0]
fix = ["x"]
[[supports]]
point = [0.25, 1.5]
fix = ["x"]
[loading]
kind = "displacement"
group = "top"
component = "y"
[output]
plots = false
[[contact]]
slave = "upper_bottom"
master = "lower_top"
method = "penalty"
gamma = 100.0
"""


def scene(model: str, diagonal: str, mesh_size: float, value: float, steps: int):
    data = tomllib.loads(SCENE)
    data["geometry"].update(diagonal=diagonal, mesh_size=mesh_size)
    data["model"]["regularisation"] = model
    data["loading"].update(value=value, steps=steps)
    data["name"] = f"alignment_probe_{model}_{diagonal}"
    return scene_from_dict(data)


def halves(field: al.CellField, threshold: float) -> list[str]:
    out = []
    for side in (field.centroids[:, 0] < 0.5, field.centroids[:, 0] > 0.5):
        try:
            o = al.band_orientation(field.centroids[side], field.values[side], threshold,
                                    field.areas[side])
            out.append(f"{o.angle:.0f}° (ratio {o.ratio:.1f}, {o.count} cells)")
        except ValueError:
            out.append(f"none above {threshold}")
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mesh-size", type=float, default=0.05)
    # The local model stops converging (snap-back) at 8.1e-4 on the 0.05 mesh: stay below.
    parser.add_argument("--value", type=float, default=-8.0e-4, help="final top displacement")
    parser.add_argument("--steps", type=int, default=16)
    parser.add_argument("--threshold", type=float, default=0.3)
    parser.add_argument("--quick", action="store_true", help="mesh size 0.1 m, 8 steps")
    parser.add_argument("--out", type=Path, default=Path("results/alignment_probe"))
    parser.add_argument("--table", type=Path, default=Path("results"),
                        help="folder of the tables (make demos: docs/results)")
    args = parser.parse_args()
    if args.quick:
        args.mesh_size, args.steps = 0.1, 8
    comm = MPI.COMM_WORLD
    logging.disable(logging.INFO)

    fields, summaries = {}, {}
    for model in ("local", "gradient"):
        for diagonal in ("left", "right"):
            out = args.out / f"{model}_{diagonal}"
            summaries[model, diagonal] = run_scene(
                scene(model, diagonal, args.mesh_size, args.value, args.steps), out, comm,
                quiet=True)
            fields[model, diagonal] = al.read_cell_field(out, "D") if comm.rank == 0 else None
    if comm.rank != 0:
        return
    rows = []
    for model in ("local", "gradient"):
        left, right = fields[model, "left"], fields[model, "right"]
        mirrored = al.field_difference(left.centroids, left.values, right.centroids,
                                       right.values, mirror_b_about=0.5, method="matched",
                                       areas=left.areas)
        for diagonal, f in (("left", left), ("right", right)):
            s = summaries[model, diagonal]
            asym = al.asymmetry(f.centroids, f.values, axis=0.5, method="nearest")
            rows.append([model, diagonal, "yes" if s["converged"] else "no",
                         f"{s['staggered_iterations']}", f"{s['D_max']:.3f}",
                         f"{f.values.max():.3f}", f"{asym.rms:.4f}",
                         f"{asym.rms / max(f.values.max(), 1e-300):.3f}",
                         *halves(f, args.threshold), f"{mirrored.max:.1e}"])
    heads = ["model", "diagonal", "converged", "staggered its", "D_max (points)",
             "D_max (cells)", "asymmetry RMS", "RMS / D_max (cells)", f"zone D > {args.threshold}, "
             "x < 0.5", "x > 0.5", "left − mirrored right (max)"]
    cells = round(1.0 / args.mesh_size)
    text = [
        "# Mesh alignment probe: a symmetric scene on left and right diagonal meshes",
        "",
        f"Written by `demos/alignment_probe.py` (mesh_size {args.mesh_size}: the lower block "
        f"{cells} x {cells} rectangles, 2 triangles each; top shortened by "
        f"{-args.value:g} m in {args.steps} steps; l_c = 0.075 m for the gradient model). "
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
        "| " + " | ".join(heads) + " |",
        "|" + "---|" * len(heads),
    ]
    text += ["| " + " | ".join(r) + " |" for r in rows]
    args.table.mkdir(parents=True, exist_ok=True)
    (args.table / "alignment_probe.md").write_text("\n".join(text) + "\n")
    print("\n".join(text))


if __name__ == "__main__":
    main()
