"""Model no more than a scene needs: what each built-in scene instantiates, and its cost.

For every built-in scene (on a coarse mesh, ``COARSE``) and a few variants that switch a
piece of physics off or on (``VARIANTS``), build the mesh and the problem and take its
inventory (:func:`contactdamage.post.inventory.inventory`: displacement dofs, quadrature
points, the nonlocal field, the contact pairs, friction terms, Newton's damage tangent, the
compiled forms); then the wall time of the build (first, which compiles the forms unless
they are cached, and again with the forms cached) and of a short run: the scene's first two
nominal load steps. ``demos/model_economy.py`` is its command line; the tests check the
inventories of the same cases.

It builds problems and runs the stepper itself: the inventory is of the live problem.
"""

from __future__ import annotations

import csv
import time
from pathlib import Path

from mpi4py import MPI

from contactdamage.geometry import build_mesh
from contactdamage.post.inventory import inventory
from contactdamage.post.tables import table
from contactdamage.problem import DamageProblem
from contactdamage.scene import builtin_scenes, load_scene
from contactdamage.stepping import run_steps

# Coarse meshes of the built-in scenes for a quick inventory (the scene's own otherwise).
COARSE = {
    "brazilian": ["geometry.mesh_size=0.008", "geometry.fine_size=5e-4"],
    "hertz": ["geometry.mesh_size=0.02", "geometry.fine_size=1e-3"],
    "hertz_block": ["geometry.mesh_size=0.02", "geometry.fine_size=1e-3",
                    "geometry.coarse_size=0.2"],
    # The staggered loop: the row counts the gradient model's own forms (the scene's
    # scheme = "auto" takes Newton on (u, eps_bar), which adds its coupled Jacobian's).
    "notched_bar": ["geometry.mesh_size=0.01", 'solver.scheme="staggered"'],
}

# Variants (label, built-in scene, overrides) that switch a piece of physics on or off.
VARIANTS = [
    ("notched_bar/local", "notched_bar", ['model.regularisation="local"']),
    ("notched_bar/integral", "notched_bar", ['model.regularisation="integral"']),
    ("block_compression/newton", "block_compression", ['solver.scheme="newton"']),
    ("block_compression_friction/mu=0", "block_compression_friction", ["contact.0.friction=0.0"]),
    ("two_blocks/matched", "two_blocks", ['geometry.interface="matched"']),
    ("mindlin/mu=0", "mindlin", ["contact.0.friction=0.0"]),
    ("two_blocks/diagonal=left", "two_blocks",
     ['geometry.cell="triangle"', 'geometry.diagonal="left"']),
]

# Options: ``full`` the scenes' own meshes (else ``COARSE``), ``variants`` with them.
DEFAULT = {"full": False, "variants": True}
QUICK = {"variants": False}

COLUMNS = ["case", "regularisation", "displacement_dofs", "cells", "quadrature_points",
           "nonlocal_dofs", "nonlocal_nonzeros", "rigid_pairs", "two_body_pairs",
           "friction_terms", "friction_fields", "damage_tangent", "forms", "forms_by_part",
           "first_build_s", "build_s", "run_steps", "run_s", "converged", "D_max", "overrides"]


def cases(names: list[str] | None = None, variants: bool = True,
          full: bool = False) -> list[tuple[str, str, list[str]]]:
    """The cases (label, built-in scene, overrides): each scene, then its variants.

    Args:
        names: The built-in scenes (default: all).
        variants: With the variants of those scenes.
        full: On the scenes' own meshes (else on ``COARSE``).
    """
    names = list(builtin_scenes()) if names is None else names
    out = [(name, name, []) for name in names]
    if variants:
        out += [v for v in VARIANTS if v[1] in names]
    return [(label, spec, ([] if full else COARSE.get(spec, [])) + extra)
            for label, spec, extra in out]


def build(scene, comm) -> DamageProblem:
    """The scene's mesh and problem."""
    return DamageProblem(scene, build_mesh(scene.geometry, comm, gdim=scene.dim))


def short_run(spec: str, overrides: list[str]) -> list[str]:
    """Overrides that make the run the scene's first two nominal steps (the same increments).

    A scene whose load is held (``ramp_to < 1``) or whose obstacle moves is run over its
    whole load in two steps instead: scaling its value would change its load path.
    """
    scene = load_scene(spec, overrides)
    lo = scene.loading
    if lo.steps <= 2:
        return []
    if lo.ramp_to < 1 or any(c.motion for c in scene.contacts):
        return ["loading.steps=2"]
    return [f"loading.value={lo.value * 2 / lo.steps!r}", "loading.steps=2"]


def measure(label: str, spec: str, overrides: list[str], comm=MPI.COMM_WORLD) -> dict:
    """One case's row: its inventory, its build times and its short run (collective)."""
    scene = load_scene(spec, overrides)
    comm.barrier()
    start = time.perf_counter()
    problem = build(scene, comm)
    first = time.perf_counter() - start
    problem.destroy()
    comm.barrier()
    start = time.perf_counter()
    problem = build(scene, comm)
    warm = time.perf_counter() - start
    row = {"case": label, **inventory(problem)}
    problem.destroy()

    problem = build(load_scene(spec, overrides + short_run(spec, overrides)), comm)
    comm.barrier()
    start = time.perf_counter()
    result = run_steps(problem, lambda record: None, log=lambda line: None)
    run_time = time.perf_counter() - start
    d_max = comm.allreduce(float(problem.state.committed.D.max(initial=0.0)), op=MPI.MAX)
    problem.destroy()
    row.update(first_build_s=first, build_s=warm, run_steps=len(result.history),
               run_s=run_time, converged=result.converged, D_max=d_max,
               overrides=" ".join(overrides))
    return row


def markdown(rows: list[dict], comm_size: int, full: bool) -> str:
    """The markdown page of the table."""
    def fmt(v):
        if isinstance(v, bool):
            return "yes" if v else "no"
        if isinstance(v, float):
            return f"{v:.3g}"
        if isinstance(v, dict):
            return ", ".join(f"{k} {n}" for k, n in v.items())
        return str(v)

    shown = ["case", "regularisation", "displacement_dofs", "quadrature_points",
             "nonlocal_dofs", "nonlocal_nonzeros", "rigid_pairs", "two_body_pairs",
             "friction_terms", "friction_fields", "damage_tangent", "forms", "first_build_s",
             "build_s", "run_steps", "run_s", "D_max"]
    heads = ["case", "nonlocal", "u dofs", "q points", "nonlocal dofs", "integral weights",
             "rigid pairs", "two-body pairs", "friction terms", "friction fields",
             "damage tangent", "forms", "1st build (s)", "build (s)", "steps", "run (s)",
             "D_max"]
    lines = [
        "# Model economy: what each scene instantiates",
        "",
        "Written by `demos/model_economy.py` "
        f"({'the scenes’ own meshes' if full else 'quick meshes'}, {comm_size} MPI rank(s)). "
        "`forms` counts the compiled forms held by the problem and its parts (by part in "
        "the CSV); `nonlocal dofs` is the gradient field's CG1 dofs or the integral model's "
        "points (`integral weights`: the nonzeros of its weight matrix); `friction fields`: "
        "the friction history (u_n, the stretch) is allocated (only where some μ > 0); "
        "`1st build` includes compiling the forms unless they are "
        "cached, `build` is the same build again; `run` is the scene's first two nominal "
        "load steps (the load scaled to 2/steps). Times from one run on this machine.",
        "",
        *table(heads, [[fmt(row[c]) for c in shown] for row in rows]),
    ]
    lines += ["", "Overrides of each case (beyond the built-in scene):", ""]
    lines += [f"- `{row['case']}`: `{row['overrides'] or '(none)'}`" for row in rows]
    return "\n".join(lines) + "\n"


def write_tables(rows: list[dict], comm_size: int, full: bool, folder: Path) -> None:
    """``model_economy.{csv,md}``. Rank 0 only."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "model_economy.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore")
        writer.writeheader()
        for row in rows:
            writer.writerow({k: (" ".join(f"{p}={n}" for p, n in v.items())
                                 if isinstance(v, dict) else v) for k, v in row.items()})
    (folder / "model_economy.md").write_text(markdown(rows, comm_size, full))
