"""PNG plots of a run (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402


def force_displacement(history, path: Path) -> None:
    """Reaction force against the load-point displacement, one marker per converged step."""
    disp = [0.0] + [r.displacement for r in history]
    force = [0.0] + [r.force for r in history]
    fig, ax = plt.subplots(figsize=(5, 3.6), constrained_layout=True)
    ax.plot(np.abs(np.array(disp)) * 1e3, np.abs(np.array(force)) * 1e-3, "o-", ms=3)
    ax.set_xlabel("|displacement| (mm)")
    ax.set_ylabel("|force| (kN)")
    ax.grid(alpha=0.3)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def damage_axes(ax, polygons: np.ndarray, damage: np.ndarray, title: str = "damage D",
                vmax: float | None = None) -> PolyCollection:
    """Draw cell-wise damage on the given axes; returns the collection (for a colorbar).

    Args:
        ax: Matplotlib axes.
        polygons: Cell corners in order around each cell, (num_cells, num_corners, 2).
        damage: One value per cell.
        title: Axes title, followed by the maximum.
        vmax: Top of the colour scale (default: the maximum; a common one compares maps).
    """
    cells = PolyCollection(polygons, array=damage, cmap="inferno_r", edgecolors="none")
    cells.set_clim(0.0, max(1e-12, float(damage.max()) if vmax is None else vmax))
    ax.add_collection(cells)
    ax.autoscale_view()
    ax.set_aspect("equal")
    ax.set_title(f"{title} (max {damage.max():.3f})")
    return cells


def damage_map(polygons: np.ndarray, damage: np.ndarray, path: Path,
               title: str = "damage D") -> None:
    """Cell-wise damage on the mesh, from (num_cells, num_corners, 2) polygons."""
    fig, ax = plt.subplots(figsize=(5, 4.2), constrained_layout=True)
    fig.colorbar(damage_axes(ax, polygons, damage, title), ax=ax)
    fig.savefig(path, dpi=120)
    plt.close(fig)
