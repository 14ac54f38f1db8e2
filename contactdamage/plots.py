"""PNG plots of a run (matplotlib, no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402


def force_displacement(history, path: Path, labels: tuple[str, str] = ("displacement", "force"),
                       title: str = "") -> None:
    """The force against the displacement of the run's curve (``output.force``), one marker
    per converged step.

    Args:
        history: The converged steps (``displacement``, ``force``).
        path: The PNG to write.
        labels: What the displacement and the force are (units are added; magnitudes are
            plotted).
        title: Above the plot (the scene's name).
    """
    disp = [0.0] + [r.displacement for r in history]
    force = [0.0] + [r.force for r in history]
    fig, ax = plt.subplots(figsize=(5, 3.6), constrained_layout=True)
    ax.plot(np.abs(np.array(disp)) * 1e3, np.abs(np.array(force)) * 1e-3, "o-", ms=3)
    ax.set_xlabel(f"{labels[0]} (mm)")
    ax.set_ylabel(f"{labels[1]} (kN)")
    if title:
        ax.set_title(title)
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
               title: str = "damage D", subtitle: str = "") -> None:
    """Cell-wise damage on the mesh, from (num_cells, num_corners, 2) polygons (m); the
    subtitle (the step) goes on a second line."""
    extent = np.ptp(polygons.reshape(-1, 2), axis=0)
    aspect = float(extent[1] / extent[0]) if extent[0] > 0 else 1.0
    # The figure follows the body's shape, so that the colour bar is as tall as the body.
    fig, ax = plt.subplots(figsize=(5.5, float(np.clip(4.2 * aspect, 2.2, 6.0)) + 0.9),
                           constrained_layout=True)
    cells = damage_axes(ax, polygons, damage, title)
    if subtitle:
        ax.set_title(f"{ax.get_title()}\n{subtitle}", fontsize=10)
    ax.xaxis.set_major_locator(MaxNLocator(5))
    ax.yaxis.set_major_locator(MaxNLocator(5))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    fig.colorbar(cells, ax=ax, label="D", shrink=min(1.0, 0.4 + aspect))
    fig.savefig(path, dpi=120)
    plt.close(fig)
