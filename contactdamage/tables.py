"""Result tables of the demos and studies: one CSV with every column, one markdown table."""

from __future__ import annotations

import csv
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
    lines = ["| " + " | ".join(h for h, _ in columns.values()) + " |",
             "|" + "---|" * len(columns)]
    for row in rows:
        cells = []
        for key, (_, spec) in columns.items():
            value = row.get(key)
            try:
                cells.append(format(value, spec))
            except (TypeError, ValueError):
                cells.append("–" if value is None else str(value))
        lines.append("| " + " | ".join(cells) + " |")
    return lines
