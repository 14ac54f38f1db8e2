"""Thesis scene 1: a 1 m concrete block in plane stress, compressed or pulled on a rigid base.

The built-in scenes ``block_compression`` and ``block_tension`` (on rollers) and
``block_compression_friction`` (on a frictional rigid plane, mu = 0.5). Measures the peak
stress against the Mazars damage threshold and D_max against the thesis's (fig. VI.4 to
VI.7). ``demos/block_compression.py`` is its command line; it writes ``block.{csv,md}`` and
the force-displacement curves.
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

from contactdamage import api
from contactdamage.post.tables import markdown, write_csv
from contactdamage.studies.options import scene_overrides

SCENES = ("block_compression", "block_tension", "block_compression_friction")
# Fig. VI.4 (compression) and VI.6 (tension), Cast3M; the frictional base is compression.
THESIS_D_MAX = {"block_compression": 0.91, "block_tension": 0.97,
                "block_compression_friction": 0.91}

# Options: None keeps the scene file's value.
DEFAULT = {"mesh_size": None, "steps": None}
QUICK = {"mesh_size": 0.2, "steps": 10}

COLUMNS = {"scene": ("scene", ""), "converged": ("converged", ""),
           "load_factor": ("load factor reached", ".3f"), "D_max": ("D_max", ".3f"),
           "thesis_D_max": ("thesis D_max", "g"), "peak_stress_MPa": ("peak stress (MPa)", ".2f"),
           "peak_over_threshold": ("peak / damage threshold", ".2f")}


def damage_threshold(material, tension: bool) -> float:
    """Uniaxial stress (Pa) at which damage starts, plane stress.

    In uniaxial compression the equivalent strain is ``sqrt(2) nu |eps_1|`` (the two lateral
    extensions), so damage starts at ``|sigma| = E kappa0 / (sqrt(2) nu)``; in tension at
    ``E kappa0``.

    Args:
        material: The block's material parameters (``E``, ``nu``, ``kappa0``).
        tension: Tension (else compression).
    """
    return material.E * material.kappa0 / (1 if tension else math.sqrt(2) * material.nu)


def run(name: str, out: Path, settings: dict, comm=None, quiet: bool = True) -> dict:
    """One scene, its row of the table.

    Args:
        name: One of ``SCENES``.
        out: Its results folder.
        settings: The options (``DEFAULT``, ``QUICK`` or a mix).
        comm: The communicator (``MPI.COMM_WORLD`` by default).
        quiet: No progress lines.
    """
    scene = api.scene(name, *scene_overrides(settings))
    summary = api.run(scene, out, quiet=quiet, comm=comm).summary
    material = next(iter(scene.materials.values()))
    threshold = damage_threshold(material, tension="tension" in name)
    peak_stress = summary["peak_force"] / (scene.geometry.width * scene.model.thickness)
    return {"scene": name, "converged": summary["converged"],
            "load_factor": summary["load_factor"], "D_max": summary["D_max"],
            "thesis_D_max": THESIS_D_MAX[name], "peak_stress_MPa": peak_stress / 1e6,
            "peak_over_threshold": peak_stress / threshold, "reason": summary["reason"]}


def write_tables(rows: list[dict], folder: Path, out: Path) -> list[str]:
    """``block.{csv,md}`` in ``folder`` and each run's force-displacement curve (the
    README's) as ``<scene>_force.png``; returns the markdown lines. Rank 0 only."""
    write_csv(rows, folder / "block.csv")
    lines = markdown(rows, COLUMNS)
    (folder / "block.md").write_text("\n".join(lines) + "\n")
    for row in rows:
        name = row["scene"]
        shutil.copy(out / name / "force_displacement.png", folder / f"{name}_force.png")
    return lines
