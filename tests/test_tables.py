"""The result-table helpers of contactdamage.post.tables (numpy-free, DOLFINx-free)."""

from contactdamage.post.tables import fastest_within, markdown, pareto


def test_pareto_keeps_the_runs_no_other_beats_in_time_and_error():
    """A run is on the front when every faster run has a larger error; ties in time go to
    the smaller error; the front comes fastest first."""
    runs = [{"name": n, "solve_s": t, "err": e} for n, t, e in [
        ("a", 1.0, 0.10), ("b", 2.0, 0.20), ("c", 3.0, 0.05), ("d", 3.0, 0.04),
        ("e", 5.0, 0.04), ("f", 8.0, 0.01)]]
    front = pareto(runs, lambda r: r["err"])
    assert [r["name"] for r in front] == ["a", "d", "f"]
    assert pareto([], lambda r: r["err"]) == []


def test_markdown_writes_a_dash_for_what_is_not_a_number():
    lines = markdown([{"x": 1.5, "y": None}, {"x": "n/a", "y": 2}],
                     {"x": ("x", ".2f"), "y": ("y", "d")})
    assert lines == ["| x | y |", "|---|---|", "| 1.50 | – |", "| n/a | 2 |"]


def test_fastest_within_names_the_quickest_run_under_each_target():
    runs = [{"name": n, "solve_s": t, "err": e} for n, t, e in [
        ("a", 1.0, 0.02), ("b", 2.0, 0.004), ("c", 9.0, 0.001)]]
    lines = fastest_within(runs, lambda r: r["err"], (0.03, 0.005, 1e-4), lambda r: r["name"])
    assert lines == ["- 3 %: a", "- 0.5 %: b", "- 0.01 %: none of these runs"]
