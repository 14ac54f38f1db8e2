"""Restart: a run continued from its checkpoint equals the uninterrupted run.

Each case runs a scene to its end, then again with a step budget that stops it inside the
stretch of the path under test, and continues that run from its checkpoint
(``contactdamage run --restart``). Every history column but the wall time, and the last
fields, must agree to 1e-10 of their scale: the continued run solves the same linear
systems from the same state (serially they agree to the last bit). The same tests run
under ``mpirun -n 2`` (see RTOL).
"""

import json
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest
from conftest import SUBPROCESS_ENV, stderr_once
from test_control import OPENING, weak_bar, weak_bar_scene  # noqa: F401 (fixture)
from test_output import _wait_rows

from mpi4py import MPI

from contactdamage import api, checkpoint, cli
from contactdamage.run import run_scene
from contactdamage.scene import load_scene, scene_from_dict

# Serially a continued run is the uninterrupted one to the last bit. Under mpirun the
# parallel LU solves differ by round-off from one run to the next, which can move an
# iteration count across its tolerance: two uninterrupted 2-rank runs of the "control"
# case differ by 6e-12 in force and 1.04e-10 in D_max (its damage loop stops at a change
# of 1e-10). There the counts are not compared and the solution is asked to 1e-9.
RTOL = 1e-10 if MPI.COMM_WORLD.size == 1 else 1e-9
COUNTS = {"staggered_iterations", "snes_iterations"}


def _columns(folder) -> tuple[list[str], np.ndarray]:
    lines = (folder / "history.csv").read_text().splitlines()
    return lines[0].split(","), np.array([[float(x) for x in line.split(",")]
                                          for line in lines[1:]])


def assert_same_history(a, b, rtol: float = RTOL) -> None:
    """Every column but the wall time agrees to ``rtol`` of its scale. A force's scale is
    the largest force: the net tangential force on a base is round-off (1e-6 N beside
    8.75 MN normal on the eccentric blocks), which parallel sums change from run to run."""
    names, x = _columns(a)
    names_b, y = _columns(b)
    assert names == names_b
    assert x.shape == y.shape
    forces = [i for i, name in enumerate(names) if name.endswith("force")]
    largest = np.max(np.abs(x[:, forces]))
    skip = {"wall_time_s"} | (set() if MPI.COMM_WORLD.size == 1 else COUNTS)
    for i, name in enumerate(names):
        if name not in skip:
            scale = largest if i in forces else max(np.max(np.abs(x[:, i])), 1e-300)
            np.testing.assert_allclose(y[:, i], x[:, i], rtol=0, atol=rtol * scale,
                                       err_msg=name)


def assert_same_run(a, b) -> None:
    """Two results folders hold the same run: history, the summary's numbers, the time
    series' steps and its last fields."""
    assert_same_history(a, b)
    sa, sb = (json.loads((f / "summary.json").read_text()) for f in (a, b))
    for key in ("converged", "reason", "steps", "step_cuts"):
        assert sa[key] == sb[key], key
    if MPI.COMM_WORLD.size == 1:
        assert sa["snes_iterations"] == sb["snes_iterations"]
    for key in ("D_max", "peak_force", "energy_error", "load_factor"):
        assert sb[key] == pytest.approx(sa[key], rel=RTOL, abs=1e-300), key
    if not (a / "fields").exists():
        return
    assert (a / "fields.xdmf").read_bytes() == (b / "fields.xdmf").read_bytes()
    files = sorted(f.name for f in (a / "fields").iterdir())
    assert files == sorted(f.name for f in (b / "fields").iterdir())
    with h5py.File(a / "fields" / files[-1]) as fa, h5py.File(b / "fields" / files[-1]) as fb:
        # A stress's scale is the largest stress (sigma_zz is round-off in plane stress).
        stress = max(np.max(np.abs(data[()])) for name, data in fa.items()
                     if name.startswith("sigma"))
        for name, data in fa.items():
            ref = data[()]
            scale = stress if name.startswith("sigma") else max(np.max(np.abs(ref)), 1e-300)
            np.testing.assert_allclose(fb[name][()], ref, rtol=0,
                                       atol=RTOL * scale, err_msg=name)


def _stop_and_continue(scene, out, stop_at: int) -> dict:
    """Run ``scene`` into ``out`` until step ``stop_at``, then continue it to its end."""
    stopped = run_scene(api.scene(scene, f"solver.max_steps={stop_at}"), out, quiet=True)
    assert stopped["steps"] == stop_at and "step budget" in stopped["reason"]
    return api.restart(out, "solver.max_steps=2000").summary


def _eccentric():
    return load_scene("eccentric_blocks", ["geometry.mesh_size=0.1", "output.plots=false"])


def _newton_snap_back(path):
    data = weak_bar_scene(path, None, value=2e-5, steps=20)
    data["solver"] = {"scheme": "newton", "damage_tolerance": 1e-10}
    return scene_from_dict(data)


def _implex_bar(path):
    data = weak_bar_scene(path, None, value=2e-5, steps=20)
    data["solver"] = {"scheme": "implex"}
    return scene_from_dict(data)


@pytest.mark.parametrize("case, stop_at", [
    ("eccentric", 4),  # staggered, friction on a rigid base and between two bodies
    ("newton", 12),  # Newton, inside the dissipation-controlled stretch of the snap-back
    ("control", 14),  # indirect control (opening), past the peak
    ("implex", 12),  # IMPL-EX: the damage of the step before the stop extrapolated
])
def test_a_continued_run_equals_an_uninterrupted_one(shared_tmp, weak_bar, case,  # noqa: F811
                                                     stop_at):
    scene = {"eccentric": _eccentric,
             "newton": lambda: _newton_snap_back(weak_bar),
             "control": lambda: scene_from_dict(weak_bar_scene(weak_bar, OPENING)),
             "implex": lambda: _implex_bar(weak_bar)}[case]()
    whole = run_scene(scene, shared_tmp / "whole", quiet=True)
    assert whole["converged"], whole["reason"]
    assert whole["steps"] > stop_at + 2
    continued = _stop_and_continue(scene, shared_tmp / "continued", stop_at)
    assert continued["converged"], continued["reason"]
    if case == "implex":  # the stop fell where damage grows: its extrapolation counts
        rows = np.genfromtxt(shared_tmp / "whole" / "history.csv", delimiter=",", names=True)
        assert 0 < rows["D_max"][stop_at - 2] < rows["D_max"][stop_at - 1] < rows["D_max"][stop_at]
    if case == "newton":  # the stop fell where dissipation drives the steps
        rows = np.genfromtxt(shared_tmp / "whole" / "history.csv", delimiter=",", names=True)
        assert np.any(np.diff(rows["load_factor"][:stop_at + 1]) < 0)
    assert_same_run(shared_tmp / "whole", shared_tmp / "continued")


def test_a_checkpoint_is_kept_whole_and_alone(shared_tmp):
    """The checkpoint folder holds one step, both its files in it, and ``latest`` names it;
    the first step has one, and so has the last (the run's end writes it)."""
    seen = []
    out = shared_tmp / "c"

    def look(record) -> None:
        if MPI.COMM_WORLD.rank == 0:
            seen.append((out / "checkpoint" / "latest").read_text())

    run_scene(load_scene("block_tension", ["geometry.mesh_size=0.25", "loading.steps=3",
                                           "output.plots=false"]), out, quiet=True, on_step=look)
    if MPI.COMM_WORLD.rank == 0:
        base = out / "checkpoint"
        assert seen[0] == "step_000001"
        assert (base / "latest").read_text() == "step_000003"
        assert sorted(p.name for p in base.iterdir()) == ["latest", "step_000003"]
        assert sorted(p.name for p in (base / "step_000003").iterdir()) == ["state.json",
                                                                            "state.npz"]


@pytest.mark.parametrize("args, key, words", [
    (["--restart", "{out}", "--set", "loading.steps=3"], "--set",
     "loading.steps: a continued run can change only solver.max_steps"),
    (["block_tension", "--restart", "{out}"], "--restart", "give no scene and no --out"),
    (["--restart", "{out}/nowhere"], "--restart", "holds no scene.toml"),
    (["--restart", "{out}", "--set", "solver.max_steps=9"], "--restart", "holds no checkpoint"),
])
def test_bad_restart_is_one_line_and_exit_2(shared_tmp, capsys, args, key, words):
    out = shared_tmp / "r"
    scene = load_scene("block_tension", ["geometry.mesh_size=0.25", "loading.steps=2",
                                         "output.plots=false", "output.checkpoint=false"])
    run_scene(scene, out, quiet=True)
    before = (out / "history.csv").read_bytes()
    code = cli.main(["run", *[a.format(out=out) for a in args]])
    assert code == cli.EXIT_BAD_INPUT
    text = stderr_once(capsys)
    assert text.startswith(f"error: {key}: ") and words in text, text
    assert len(text.strip().splitlines()) == 1
    assert (out / "history.csv").read_bytes() == before  # nothing written is lost


def test_a_checkpoint_of_another_mesh_is_refused(shared_tmp, capsys):
    out = shared_tmp / "n"
    run_scene(load_scene("block_tension", ["geometry.mesh_size=0.25", "loading.steps=2",
                                           "output.plots=false"]), out, quiet=True)
    comm = MPI.COMM_WORLD
    if comm.rank == 0:  # the run's scene on another mesh
        text = (out / "scene.toml").read_text()
        (out / "scene.toml").write_text(text.replace("mesh_size = 0.25", "mesh_size = 0.2"))
    comm.barrier()
    assert cli.main(["run", "--restart", str(out)]) == cli.EXIT_BAD_INPUT
    assert "--restart: the checkpoint in" in stderr_once(capsys)


def test_a_checkpoint_of_another_version_is_refused(shared_tmp, capsys):
    """A checkpoint that lacks a field this version keeps (one written before the field
    existed: session 26 gave each frictional pair its own spring) is a one-line error,
    and the ended run's summary and history stay as they were."""
    out = shared_tmp / "v"
    run_scene(load_scene("block_tension", ["geometry.mesh_size=0.25", "loading.steps=2",
                                           "output.plots=false"]), out, quiet=True)
    comm = MPI.COMM_WORLD
    before = {name: (out / name).read_bytes() for name in ("summary.json", "history.csv")}
    if comm.rank == 0:  # drop the displacement, as an older version would lack a field
        npz = out / "checkpoint" / "step_000002" / "state.npz"
        with np.load(npz) as f:
            arrays = {k: f[k] for k in f.files}
        dropped = sorted(arrays)[0]
        del arrays[dropped]
        np.savez(npz, **arrays)
    comm.barrier()
    assert cli.main(["run", "--restart", str(out)]) == cli.EXIT_BAD_INPUT
    text = stderr_once(capsys)
    assert text.startswith("error: --restart: the checkpoint in") and "holds no" in text, text
    assert len(text.strip().splitlines()) == 1
    assert {name: (out / name).read_bytes() for name in before} == before


@pytest.mark.serial
def test_a_serial_checkpoint_continues_on_two_ranks(tmp_path):
    """The checkpoint is stored by input cell: a serial run continues under mpirun -n 2
    and ends as the serial run (to the round-off of the parallel solves, 1e-8)."""
    scene = _eccentric()
    run_scene(scene, tmp_path / "whole", quiet=True)
    out = tmp_path / "continued"
    stopped = run_scene(api.scene(scene, "solver.max_steps=4"), out, quiet=True)
    assert stopped["steps"] == 4
    command = ["mpirun", "-n", "2", sys.executable, "-m", "contactdamage", "run", "--quiet",
               "--restart", str(out), "--set", "solver.max_steps=2000"]
    done = subprocess.run(command, env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "summary.json").read_text())["mpi_size"] == 2
    assert_same_history(tmp_path / "whole", out, rtol=1e-8)


@pytest.mark.serial
def test_a_killed_run_continues_where_it_was_killed(tmp_path):
    """SIGKILL in the middle of a run, then ``contactdamage run --restart``: the run ends
    as the one that was never killed (the steps after the last checkpoint are done again)."""
    sets = ["geometry.mesh_size=0.25", "loading.steps=150", "output.plots=false"]
    whole = tmp_path / "whole"
    run_scene(load_scene("block_tension", sets), whole, quiet=True)
    out = tmp_path / "killed"
    command = [sys.executable, "-m", "contactdamage", "run", "block_tension", "--quiet",
               "--out", str(out), *[a for s in sets for a in ("--set", s)]]
    proc = subprocess.Popen(command, env=SUBPROCESS_ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    _wait_rows(proc, out, 20)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    rows = len((out / "history.csv").read_text().splitlines()) - 1
    assert rows < 150
    saved = int((out / "checkpoint" / "latest").read_text().removeprefix("step_"))
    assert 1 <= saved <= rows
    assert cli.main(["run", "--restart", str(out), "--quiet"]) == 0
    assert_same_run(whole, out)


def test_state_has_no_history_rows(shared_tmp):
    """The rows come back from history.csv, not from the checkpoint (its size stays that of
    one state, whatever the number of steps)."""
    out = shared_tmp / "s"
    run_scene(load_scene("block_tension", ["geometry.mesh_size=0.25", "loading.steps=2",
                                           "output.plots=false"]), out, quiet=True)
    state = json.loads(next((out / checkpoint.FOLDER).glob("step_*/state.json")).read_text())
    assert state["step"] == 2 and "history" not in state
