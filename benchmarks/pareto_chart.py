"""What the Pareto charts of the benchmarks share: error against solve time, log-log.

    import pareto_chart   # the scripts run from benchmarks/

Each panel: one line per method (its converged rows over refinement), the Pareto front as
a grey band behind them, the axes labelled and gridded alike.
"""

#: Errors below this are drawn at it (a log axis has no zero).
FLOOR = 1e-6


def _points(rows: list[dict], key: str) -> tuple[list, list]:
    return [r["solve_s"] for r in rows], [max(abs(r[key]), FLOOR) for r in rows]


def series(ax, rows: list[dict], key: str, method: str, **style) -> None:
    """The converged rows of ``method``: ``key``'s magnitude against ``solve_s``."""
    mine = [r for r in rows if r["method"] == method and r["converged"]]
    ax.loglog(*_points(mine, key), label=method, **{"marker": "o", **style})


def front(ax, rows: list[dict], key: str, label: str | None = "Pareto front") -> None:
    """A front (rows already chosen, fastest first) as a grey band under the series."""
    ax.loglog(*_points(rows, key), color="0.6", lw=6, alpha=0.35, zorder=0, label=label)


def finish(ax, ylabel: str, ranks: int) -> None:
    """Axis labels (the ranks in the time's) and the grid."""
    ax.set_xlabel(f"solve wall time (s), {ranks} rank{'s' if ranks > 1 else ''}")
    ax.set_ylabel(ylabel)
    ax.grid(True, which="both", alpha=0.3)
