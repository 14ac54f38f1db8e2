"""The result-table helpers of contactdamage.post.tables (numpy-free, DOLFINx-free)."""

from contactdamage.post.tables import fastest_within, markdown, pareto, which_to_pick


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


def test_which_to_pick_leaves_out_the_runs_that_did_not_converge():
    """A run that did not converge is neither a pick nor on the front, however fast."""
    runs = [{"method": m, "fine_size": h, "dofs": n, "solve_s": t, "err": e, "converged": c}
            for m, h, n, t, e, c in [("P", 1e-3, 100, 0.5, 0.001, False),
                                     ("P", 5e-4, 400, 1.0, 0.02, True),
                                     ("N", 5e-4, 400, 2.0, 0.004, True)]]
    lines = which_to_pick(runs, lambda r: r["err"], (0.03, 0.005), "error is")
    assert lines[2] == "The fastest run whose error is within the target:"
    assert lines[4:6] == ["- 3 %: P at element size 0.0005 m (400 dofs, 1.00 s)",
                          "- 0.5 %: N at element size 0.0005 m (400 dofs, 2.00 s)"]
    assert lines[-1] == ("Pareto front (no other run is both faster and more accurate): "
                         "P at 0.0005 m; N at 0.0005 m.")
