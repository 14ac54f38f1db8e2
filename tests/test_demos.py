"""Every demo runs in its quick mode, serially and on 2 ranks (the pattern of DOLFINx's
``python/demo/test.py``): a demo that stops working fails here, not in a user's hands.

Each demo runs as a user runs it, ``python demos/<name>.py --quick``, in a folder of its own,
so that what it writes by default (``results/...``) lands there and nothing tracked is
touched. Serial-only: the tests start their own processes, which an MPI-run pytest must not.
"""

import subprocess
import sys
from pathlib import Path

import pytest
from conftest import SUBPROCESS_ENV

DEMOS = sorted((Path(__file__).parents[1] / "demos").glob("*.py"))
# A quick demo takes 4 to 30 s here (model_economy, 13 scenes, the longest): ten minutes is
# a hang (a collective call made on one rank only, say).
TIMEOUT = 600


def _run(command: list[str], cwd: Path) -> None:
    """Run a demo; fail with the end of its output if it exits non-zero or writes nothing."""
    done = subprocess.run(command, cwd=cwd, env=SUBPROCESS_ENV, capture_output=True, text=True,
                          timeout=TIMEOUT)
    assert done.returncode == 0, (f"{' '.join(command)} exited {done.returncode}:\n"
                                  f"{done.stdout[-1500:]}\n{done.stderr[-3000:]}")
    assert "Traceback" not in done.stderr, done.stderr[-3000:]
    written = [p for p in (cwd / "results").rglob("*") if p.is_file()]
    assert written, f"{command[-2]} wrote nothing under results/"


@pytest.mark.serial
@pytest.mark.parametrize("demo", DEMOS, ids=lambda p: p.stem)
def test_demo_runs_serially(demo, tmp_path):
    _run([sys.executable, str(demo), "--quick"], tmp_path)


@pytest.mark.serial
@pytest.mark.parametrize("demo", DEMOS, ids=lambda p: p.stem)
def test_demo_runs_on_two_ranks(demo, tmp_path):
    _run(["mpirun", "-n", "2", sys.executable, str(demo), "--quick"], tmp_path)


def test_an_explicit_option_wins_over_quick():
    """The one ``--quick`` rule of every demo (``contactdamage.studies.options.settle``): an
    option given on the command line keeps its value, one left out takes the quick value
    under ``--quick`` and the default otherwise."""
    import argparse

    from contactdamage.studies.options import add_quick, settle

    default, quick = {"mesh_size": None, "steps": 10, "levels": 3}, {"mesh_size": 0.2, "steps": 5}
    parser = argparse.ArgumentParser()
    parser.add_argument("--mesh-size", type=float)
    parser.add_argument("--steps", type=int)
    parser.add_argument("--levels", type=int)
    add_quick(parser, quick)
    given = settle(parser.parse_args(["--quick", "--steps", "7"]), default, quick)
    assert (given.mesh_size, given.steps, given.levels) == (0.2, 7, 3)
    plain = settle(parser.parse_args(["--mesh-size", "0.05"]), default, quick)
    assert (plain.mesh_size, plain.steps, plain.levels) == (0.05, 10, 3)
