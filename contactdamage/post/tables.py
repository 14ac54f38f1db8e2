"""Result tables of the studies: one CSV with every column, one markdown table."""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path


def write_csv(rows: list[dict], path: Path) -> None:
    """All the rows' keys as columns (those of the first row, in its order)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def markdown(rows: list[dict], columns: dict[str, tuple[str, str]]) -> list[str]:
    """A markdown table of the chosen columns.

    Args:
        rows: The rows.
        columns: Key -> (header, format spec); a value that is None or not a number where a
            number format is asked for is written as ``–``.
    """
    body = []
    for row in rows:
        cells = []
        for key, (_, spec) in columns.items():
            value = row.get(key)
            try:
                cells.append(format(value, spec))
            except (TypeError, ValueError):
                cells.append("–" if value is None else str(value))
        body.append(cells)
    return table([h for h, _ in columns.values()], body)


def table(heads: list[str], rows: list[list[str]]) -> list[str]:
    """A markdown table of cells already written out: the header, the rule, the rows."""
    return (["| " + " | ".join(heads) + " |", "|" + "---|" * len(heads)]
            + ["| " + " | ".join(cells) + " |" for cells in rows])


def summary_row(summary: dict) -> dict:
    """The columns of the thesis's result tables (VI.1 to VI.4) from a run's summary.

    Convergence, load steps and iterations, D_max and the stress maxima (MPa): the
    ``SUMMARY_COLUMNS`` of :func:`markdown`.
    """
    return {"converged": summary["converged"], "load_factor": summary["load_factor"],
            "steps": summary["steps"], "step_cuts": summary["step_cuts"],
            "staggered_its": summary["staggered_iterations"],
            "snes_its": summary["snes_iterations"], "D_max": summary["D_max"],
            "sigma11_MPa": summary["sigma_xx_max_abs"] / 1e6,
            "sigma22_MPa": summary["sigma_yy_max_abs"] / 1e6,
            "von_mises_MPa": summary["von_mises_max"] / 1e6}


# Markdown headers and formats of the thesis-table columns of summary_row.
SUMMARY_COLUMNS = {"converged": ("converged", ""), "staggered_its": ("staggered its", "d"),
                   "D_max": ("D_max", ".3f"), "sigma11_MPa": ("σ11 max (MPa)", ".1f"),
                   "sigma22_MPa": ("σ22 max (MPa)", ".1f"),
                   "von_mises_MPa": ("von Mises max (MPa)", ".1f")}


def write_markdown(lines: list[str], path: Path) -> None:
    """Write a markdown page (lines joined, one final newline) and echo it to stdout."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "\n".join(lines) + "\n"
    path.write_text(text)
    print(text, end="")


def pareto(points: list[dict], error: Callable[[dict], float],
           time_key: str = "solve_s") -> list[dict]:
    """The points that no other point beats in both time and error, fastest first."""
    front, best = [], math.inf
    for r in sorted(points, key=lambda r: (r[time_key], error(r))):
        if error(r) < best:
            front.append(r)
            best = error(r)
    return front


def fastest_within(points: list[dict], error: Callable[[dict], float], targets: tuple,
                   describe: Callable[[dict], str], time_key: str = "solve_s") -> list[str]:
    """Markdown bullets: for each target, the fastest point whose error is within it."""
    lines = []
    for target in targets:
        within = [r for r in points if error(r) <= target]
        best = min(within, key=lambda r: r[time_key]) if within else None
        lines.append(f"- {100 * target:g} %: " + (describe(best) if best else "none of these runs"))
    return lines


def which_to_pick(points: list[dict], error: Callable[[dict], float], targets: tuple,
                  measure: str) -> list[str]:
    """The markdown section of a benchmark over methods (``method``) and element sizes
    (``fine_size``): the fastest converged point within each target (:func:`fastest_within`),
    then the Pareto front.

    Args:
        points: The runs (``method``, ``fine_size``, ``dofs``, ``solve_s``, ``converged``).
        error: The error a point is judged by.
        targets: The errors to reach.
        measure: What the error is, in words ("c error", "a and p0 errors are both").
    """
    converged = [r for r in points if r["converged"]]
    lines = ["## Which method to pick", "", f"The fastest run whose {measure} within the target:",
             ""]
    lines += fastest_within(converged, error, targets,
                            lambda r: f"{r['method']} at element size {r['fine_size']:.3g} m "
                                      f"({r['dofs']} dofs, {r['solve_s']:.2f} s)")
    return lines + ["", "Pareto front (no other run is both faster and more accurate): "
                    + "; ".join(f"{r['method']} at {r['fine_size']:.3g} m"
                                for r in pareto(converged, error)) + "."]
