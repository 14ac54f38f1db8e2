"""The results folder: the XDMF time series as meshio and h5py read it, kill-safety, signals,
stale outputs of an earlier run, concurrent runs and unusable ``--out`` folders.

The runs are the small homogeneous tension block: its displacement is linear,
u_y = y * value * load factor, which tells whether the nodal data sits at the right nodes.
"""

import json
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from conftest import SUBPROCESS_ENV

from mpi4py import MPI

from contactdamage import cli
from contactdamage.results_folder import LOCK_NAME, OUTPUTS, ResultsFolder
from contactdamage.run import run_scene
from contactdamage.scene import SceneError, load_scene
from contactdamage.xdmf import TimeSeriesFile

SMALL = ["geometry.mesh_size=0.25", "loading.steps=5", "output.plots=false"]
CELL_FIELDS = {"D", "D_t", "D_c", "equivalent_strain", "sigma_xx", "sigma_yy", "sigma_xy",
               "sigma_zz", "sigma_1", "sigma_2", "sigma_3", "von_mises"}


def _read_series(folder) -> tuple[np.ndarray, list]:
    """Points and every step (time, point data, cell data) of a folder's fields.xdmf."""
    import meshio

    with meshio.xdmf.TimeSeriesReader(str(folder / "fields.xdmf")) as reader:
        points, cells = reader.read_points_cells()
        assert len(cells) == 1
        steps = [reader.read_data(k) for k in range(reader.num_steps)]
    return points, steps


def _load_factors(folder) -> list[float]:
    root = ET.parse(folder / "fields.xdmf").getroot()
    return [float(i.get("Value")) for i in root.iter("Information")
            if i.get("Name") == "load_factor"]


def _check_step(points, point_data, cell_data, load_factor, value) -> None:
    """Every field at one step, float64, the displacement the homogeneous one."""
    assert set(point_data) == {"displacement"}
    assert set(cell_data) == CELL_FIELDS
    u = point_data["displacement"]
    assert u.dtype == np.float64 and u.shape == (len(points), 3)
    np.testing.assert_allclose(u[:, 1], points[:, 1] * value * load_factor, rtol=0,
                               atol=1e-12 * abs(value))
    assert np.all(u[:, 2] == 0)
    for name, (values,) in cell_data.items():
        assert values.dtype == np.float64, name


def test_meshio_reads_every_field_at_every_step(shared_tmp):
    """output.every = 2 over 5 steps: the initial state, steps 2 and 4 and the final state,
    each with every field (D too) in float64; time is the step number, the load factor is
    the step's <Information>."""
    scene = load_scene("block_tension", [*SMALL, "output.every=2"])
    summary = run_scene(scene, shared_tmp / "r", quiet=True)
    if MPI.COMM_WORLD.rank == 0:
        points, steps = _read_series(shared_tmp / "r")
        assert [t for t, _, _ in steps] == [0, 2, 4, 5]
        loads = _load_factors(shared_tmp / "r")
        assert loads == pytest.approx([0, 0.4, 0.8, 1.0], rel=1e-14)
        rows = np.genfromtxt(shared_tmp / "r" / "history.csv", delimiter=",", names=True)
        assert loads[1:] == pytest.approx(rows["load_factor"][[1, 3, 4]], rel=1e-15)
        for (_, point_data, cell_data), load in zip(steps, loads, strict=True):
            _check_step(points, point_data, cell_data, load, scene.loading.value)
        initial, final = steps[0][2], steps[-1][2]
        assert all(np.all(initial[name][0] == 0) for name in CELL_FIELDS)
        # The damage of the homogeneous block is uniform; its cell mean is the point value.
        assert final["D"][0] == pytest.approx(np.full(summary["num_cells"], summary["D_max"]),
                                              rel=1e-12)
        assert len(points) == summary["num_dofs"] // 2


def test_a_run_leaves_the_logging_of_the_process_as_it_was(shared_tmp):
    """run_scene silences the JIT build's INFO lines for its own duration only: a notebook
    or a caller with its own logging keeps it."""
    import logging

    previous = logging.root.manager.disable
    try:
        logging.disable(logging.NOTSET)
        run_scene(load_scene("block_tension", [*SMALL, "loading.steps=1"]), shared_tmp / "l",
                  quiet=True)
        assert logging.root.manager.disable == logging.NOTSET
        users = logging.getLogger("a_notebook")
        users.setLevel(logging.INFO)
        assert users.isEnabledFor(logging.INFO)
    finally:
        logging.disable(previous)


def test_mesh_is_written_once(shared_tmp):
    """The mesh is two HDF5 datasets that every step's grid names; each step holds only its
    own fields."""
    import h5py

    run_scene(load_scene("block_tension", SMALL), shared_tmp / "m", quiet=True)
    if MPI.COMM_WORLD.rank != 0:
        return
    root = ET.parse(shared_tmp / "m" / "fields.xdmf").getroot()
    domain = root.find("Domain")
    assert [g.get("CollectionType") for g in domain.findall("Grid")] == ["Temporal"]
    grids = domain.findall("Grid/Grid")
    assert len(grids) == 6 and all(g.get("GridType") == "Uniform" for g in grids)
    for grid in grids:
        assert grid.find("Geometry/DataItem").text == "fields/mesh.h5:/geometry"
        assert grid.find("Topology/DataItem").text == "fields/mesh.h5:/topology"
        step = int(grid.find("Time").get("Value"))
        for item in grid.findall("Attribute/DataItem"):
            assert item.text.startswith(f"fields/step_{step:06d}.h5:/")
        for item in grid.iter("DataItem"):
            assert item.get("Format") == "HDF" and item.get("Precision") == "8"
        for item in grid.findall("Attribute/DataItem"):
            assert item.get("NumberType") == "Float"
    folder = shared_tmp / "m" / "fields"
    assert sorted(p.name for p in folder.iterdir()) == [
        "mesh.h5", *(f"step_{n:06d}.h5" for n in range(6))]
    with h5py.File(folder / "mesh.h5", "r") as h5:
        assert set(h5) == {"geometry", "topology"}
        n = len(h5["geometry"])
        assert h5["topology"][()].min() == 0 and h5["topology"][()].max() == n - 1
    for n in range(6):
        with h5py.File(folder / f"step_{n:06d}.h5", "r") as h5:
            assert set(h5) == CELL_FIELDS | {"displacement"}
            assert h5.attrs["step"] == n


@pytest.mark.serial
def test_serial_and_parallel_files_are_the_same(tmp_path):
    """The mesh in input order: one and two ranks write the same XML, the same mesh and the
    same fields (to rounding), quadrilaterals included (their node order differs)."""
    import h5py

    args = [sys.executable, "-m", "contactdamage", "run", "block_tension", "--quiet",
            *[a for s in [*SMALL, 'geometry.cell="quadrilateral"'] for a in ("--set", s)]]
    for command, out in ((args, "s"), (["mpirun", "-n", "2", *args], "p")):
        done = subprocess.run([*command, "--out", str(tmp_path / out)], env=SUBPROCESS_ENV,
                              capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, done.stderr
    s, p = tmp_path / "s", tmp_path / "p"
    assert (s / "fields.xdmf").read_text() == (p / "fields.xdmf").read_text()
    with h5py.File(s / "fields/mesh.h5", "r") as a, h5py.File(p / "fields/mesh.h5", "r") as b:
        for name in ("geometry", "topology"):
            np.testing.assert_array_equal(a[name][()], b[name][()])
    steps = sorted(f.name for f in (s / "fields").glob("step_*.h5"))
    assert steps == sorted(f.name for f in (p / "fields").glob("step_*.h5")) and steps
    for step in steps:
        with h5py.File(s / "fields" / step, "r") as a, h5py.File(p / "fields" / step, "r") as b:
            fields = {name: a[name][()] for name in a}
            # Rounding is relative to the stress level, also for a component that is ~0.
            stress = max(np.abs(v).max() for k, v in fields.items()
                         if k.startswith("sigma") or k == "von_mises")
            for name, x in fields.items():
                scale = stress if name.startswith("sigma") else np.abs(x).max()
                np.testing.assert_allclose(b[name][()], x, rtol=0,
                                           atol=1e-9 * max(scale, 1e-300), err_msg=name)


def _start(out, *overrides, launcher: tuple[str, ...] = ()):
    """A long run (many small steps) in a subprocess (under ``launcher``, e.g. mpirun)."""
    command = [*launcher, sys.executable, "-m", "contactdamage", "run", "block_tension", "--quiet",
               "--out", str(out), "--set", "geometry.mesh_size=0.25",
               "--set", "loading.steps=5000", "--set", "output.plots=false",
               *[a for s in overrides for a in ("--set", s)]]
    proc = subprocess.Popen(command, env=SUBPROCESS_ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    return proc


def _wait_rows(proc, out, rows: int, timeout: float = 120) -> int:
    """Wait until history.csv has ``rows`` steps; returns how many it has then."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        assert proc.poll() is None, proc.communicate()
        history = out / "history.csv"
        if history.exists():
            n = len(history.read_text().splitlines()) - 1
            if n >= rows:
                return n
        time.sleep(0.05)
    proc.kill()
    raise AssertionError("the run did not start")


@pytest.mark.serial
def test_sigkill_leaves_the_completed_steps_readable(tmp_path):
    """SIGKILL at any moment: fields.xdmf names complete steps only, all readable."""
    out = tmp_path / "k"
    proc = _start(out)
    seen = _wait_rows(proc, out, 4)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    points, steps = _read_series(out)
    rows = len((out / "history.csv").read_text().splitlines()) - 1
    # The history row of a step is written before its fields: at most one step behind.
    assert seen <= len(steps) <= rows + 1
    assert [t for t, _, _ in steps] == list(range(len(steps)))
    loads = _load_factors(out)
    for (_, point_data, cell_data), load in zip(steps, loads, strict=True):
        _check_step(points, point_data, cell_data, load, load_scene("block_tension").loading.value)


@pytest.mark.serial
@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_ends_the_run_with_a_summary(tmp_path, signum, code):
    """SIGTERM / SIGINT: exit 143 / 130 after the current step, the summary says why and
    counts the steps of history.csv, the fields hold them all; no traceback."""
    out = tmp_path / "s"
    proc = _start(out)
    _wait_rows(proc, out, 3)
    proc.send_signal(signum)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code, stderr
    assert "Traceback" not in stderr
    assert len(stderr.strip().splitlines()) == 1
    summary = json.loads((out / "summary.json").read_text())
    rows = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    name = signal.Signals(signum).name
    assert summary["converged"] is False
    assert summary["reason"] == f"interrupted by {name} at step {len(rows)}"
    assert summary["steps"] == len(rows) == rows["step"][-1]
    assert summary["load_factor"] == rows["load_factor"][-1]
    _, steps = _read_series(out)
    assert [t for t, _, _ in steps] == list(range(len(rows) + 1))


class _StopAtAttempt:
    """A stand-in for StopSignals that "receives" SIGTERM before the n-th attempt of a step."""

    def __init__(self, attempt: int):
        self.attempts, self.last, self.on_signal = attempt, 0, None

    def rearm(self) -> None:
        pass

    def check(self, comm, step: int) -> None:
        from contactdamage.run import Interrupted

        self.attempts -= 1
        if self.attempts < 0:
            raise Interrupted(signal.SIGTERM, step)


def test_an_interrupted_summary_counts_the_step_cuts(shared_tmp):
    """A block pushed up by a circle with one Newton iteration allowed and an equilibrium
    tolerance below rounding: every attempt fails (the active set needs more, and no
    further try can settle) and is cut; interrupted before the 4th attempt, the summary
    says 3 cuts and 0 steps. Left to run, it gives up after ``max_step_cuts`` = 6 cuts and
    says 6. (With the default tolerance a further try settles the second cut's step.)"""
    from test_contact import block_scene

    from contactdamage.run import Interrupted

    scene = block_scene(["solver.snes_max_it=1", "solver.residual_tolerance=1e-15",
                         "output.fields=false", "output.plots=false",
                         'contact.0.obstacle="circle"', "contact.0.centre=[0.5, -2.0]",
                         "contact.0.radius=2.0", "geometry.mesh_size=0.1",
                         'geometry.cell="triangle"'])
    out = shared_tmp / "cut"
    with pytest.raises(Interrupted, match="interrupted by SIGTERM at step 0"):
        run_scene(scene, out, MPI.COMM_WORLD, quiet=True, stop=_StopAtAttempt(1 + 3))
    summary = MPI.COMM_WORLD.bcast(json.loads((out / "summary.json").read_text())
                                   if MPI.COMM_WORLD.rank == 0 else None)
    assert (summary["steps"], summary["step_cuts"], summary["converged"]) == (0, 3, False)
    summary = run_scene(scene, out, MPI.COMM_WORLD, quiet=True)
    assert (summary["steps"], summary["step_cuts"], summary["converged"]) == (0, 6, False)
    assert "failed after 6 cuts" in summary["reason"]


@pytest.mark.serial
def test_a_second_run_into_a_busy_folder_is_refused(tmp_path, capsys):
    """The folder of a live run is locked: a second run exits 2 with one line naming the
    first run's pid, before it meshes, and leaves the first run's files alone."""
    out = tmp_path / "busy"
    proc = _start(out)
    try:
        _wait_rows(proc, out, 2)
        code = cli.main(["run", "block_tension", "--out", str(out), "--quiet"])
        err = capsys.readouterr().err
        assert code == cli.EXIT_BAD_INPUT
        assert err == (f"error: --out: {out} is being written by another run "
                       f"(pid {proc.pid})\n")
        _wait_rows(proc, out, len((out / "history.csv").read_text().splitlines()))
        assert (out / "fields.xdmf").exists() and (out / "scene.toml").exists()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.communicate(timeout=60)
    assert proc.returncode == 143
    # The lock went with the run: the folder is free again.
    ResultsFolder.claim(out, MPI.COMM_SELF).release()


def test_rerun_removes_the_earlier_outputs_only(shared_tmp):
    """A run first removes every file an earlier run may have left (these ones are not
    written by the new run), never a file of the user's; a run stopped by a scene error
    that only the mesh shows removes nothing."""
    out = shared_tmp / "again"
    comm = MPI.COMM_WORLD
    if comm.rank == 0:
        out.mkdir()
        for name in (*OUTPUTS, "notes.txt", "other.png"):
            (out / name).write_text("old\n")
    comm.barrier()
    code = cli.main(["run", "block_tension", "--out", str(out), "--quiet",
                     "--set", 'supports.0.group="nope"'])
    assert code == cli.EXIT_BAD_INPUT
    assert all((out / name).read_text() == "old\n" for name in OUTPUTS)
    comm.barrier()
    run_scene(load_scene("block_tension", SMALL), out, quiet=True)
    comm.barrier()
    for name in ("profile.csv", "contact_nodes.csv", "damage.png", "force_displacement.png",
                 "fields.xdmf.tmp"):
        assert not (out / name).exists(), name
    assert json.loads((out / "summary.json").read_text())["converged"] is True
    assert (out / "notes.txt").read_text() == "old\n"
    assert (out / "other.png").read_text() == "old\n"
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [LOCK_NAME, "checkpoint", "fields", "fields.xdmf", "history.csv", "notes.txt",
         "other.png", "scene.toml", "summary.json"])


@pytest.mark.parametrize("where", ["file", "below a file"])
def test_out_that_is_a_file_is_one_line_and_exit_2(shared_tmp, capsys, monkeypatch, where):
    """--out a file or below one: exit 2 on every rank (none waits for another), one line,
    before the mesh is built."""
    import contactdamage.run

    def no_mesh(*args, **kwargs):
        raise AssertionError("meshed before checking --out")

    monkeypatch.setattr(contactdamage.run, "build_mesh", no_mesh)
    file = shared_tmp / "a_file"
    if MPI.COMM_WORLD.rank == 0:
        file.write_text("not a folder\n")
    MPI.COMM_WORLD.barrier()
    out = file if where == "file" else file / "sub"
    code = cli.main(["run", "block_tension", "--out", str(out), "--quiet"])
    assert code == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err
    if MPI.COMM_WORLD.rank == 0:
        reason = "is a file, not a folder" if where == "file" else f"is below the file {file}"
        assert err == f"error: --out: {out} {reason}\n"
    else:
        assert err == ""
    assert file.read_text() == "not a folder\n"


def test_time_series_file_rejects_bad_steps(tmp_path):
    """Steps must increase; a field's shape must fit its center."""
    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    series = TimeSeriesFile(tmp_path / f"t{MPI.COMM_WORLD.rank}.xdmf", points,
                            np.array([[0, 1, 2]]), "Triangle")
    series.write_step(0, [("a", "Node", np.zeros(3)), ("b", "Cell", np.zeros(1))], {})
    with pytest.raises(ValueError, match="after step 0"):
        series.write_step(0, [], {})
    with pytest.raises(ValueError, match="does not fit Cell"):
        series.write_step(1, [("b", "Cell", np.zeros(3))], {})
    with pytest.raises(ValueError, match="does not fit Node"):
        series.write_step(2, [("u", "Node", np.zeros((3, 2)))], {})


def test_a_step_in_progress_never_touches_the_steps_before(tmp_path, monkeypatch):
    """The Debian 13 failure (a SIGKILL during one append made an earlier step unreadable)
    cannot happen: a written step's file is never opened again, byte for byte and by inode,
    and a step cut before its rename leaves only a ``.tmp`` that the XML does not name and a
    continued series removes."""
    import meshio

    from contactdamage import xdmf

    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    path = tmp_path / f"t{MPI.COMM_WORLD.rank}.xdmf"
    series = TimeSeriesFile(path, points, np.array([[0, 1, 2]]), "Triangle")
    folder = path.with_suffix("")
    series.write_step(0, [("a", "Node", np.zeros(3))], {"load_factor": 0.0})
    first = folder / xdmf.step_file(0)
    before = (first.read_bytes(), first.stat().st_ino, first.stat().st_mtime_ns,
              (folder / xdmf.MESH_FILE).read_bytes())
    for step in (1, 2):
        series.write_step(step, [("a", "Node", np.full(3, step))], {"load_factor": step})

    class Killed(BaseException):
        pass

    def killed(source, target):  # the process dies between the step file's close and rename
        raise Killed

    with monkeypatch.context() as patch:
        patch.setattr(xdmf.os, "replace", killed)
        with pytest.raises(Killed):
            series.write_step(3, [("a", "Node", np.full(3, 3.0))], {"load_factor": 3.0})
    assert (first.read_bytes(), first.stat().st_ino, first.stat().st_mtime_ns,
            (folder / xdmf.MESH_FILE).read_bytes()) == before
    assert (folder / (xdmf.step_file(3) + ".tmp")).exists()
    with meshio.xdmf.TimeSeriesReader(str(path)) as reader:
        reader.read_points_cells()
        assert [reader.read_data(k)[1]["a"][0] for k in range(reader.num_steps)] == [0, 1, 2]
    # A continued series keeps what it is told to, and nothing else.
    TimeSeriesFile(path, points, np.array([[0, 1, 2]]), "Triangle", keep=lambda n: n <= 1)
    assert sorted(f.name for f in folder.iterdir()) == [
        xdmf.MESH_FILE, xdmf.step_file(0), xdmf.step_file(1)]
    with meshio.xdmf.TimeSeriesReader(str(path)) as reader:
        reader.read_points_cells()
        assert reader.num_steps == 2


def test_torn_xml_is_repaired_to_its_whole_steps(tmp_path):
    """A write that SIGKILL cut anywhere inside the last step: repair keeps the steps before.

    Every cut a torn ``pwrite`` can leave is tried: the whole file up to step 1, then any
    prefix of step 2's grid and closing tags, over what is left of the old closing tags.
    """
    import meshio

    from contactdamage.xdmf import repair

    points = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    path = tmp_path / f"t{MPI.COMM_WORLD.rank}.xdmf"
    series = TimeSeriesFile(path, points, np.array([[0, 1, 2]]), "Triangle")
    for step in (0, 1, 2):
        series.write_step(step, [("a", "Node", np.full(3, step))], {"load_factor": step})
    assert repair(path) == 0
    whole = path.read_bytes()
    before = whole[:whole.index(b'<Grid Name="step_2"')].rstrip(b" ")
    old_tail = b"  </Grid>\n  </Domain>\n</Xdmf>\n"
    new = whole[len(before):]
    for cut in range(0, len(new) - 1, 7):
        torn = new[:cut] + old_tail[cut:]
        path.write_bytes(before + torn)
        repair(path)
        with meshio.xdmf.TimeSeriesReader(str(path)) as reader:
            reader.read_points_cells()
            steps = [reader.read_data(k)[0] for k in range(reader.num_steps)]
        assert steps in ([0.0, 1.0], [0.0, 1.0, 2.0]), cut
    path.write_bytes(b"not xml")
    with pytest.raises(ValueError, match="not a fields.xdmf"):
        repair(path)


def test_claim_reports_a_busy_folder(shared_tmp):
    """The lock is per run: a second claim of a claimed folder fails with the holder's pid."""
    comm = MPI.COMM_WORLD
    with ResultsFolder.claim(shared_tmp / "lock", comm) as folder:
        folder.prepare()  # the folder did not exist: created and locked now
        with pytest.raises(SceneError, match=r"being written by another run \(pid \d+\)"):
            ResultsFolder.claim(shared_tmp / "lock", comm)
    ResultsFolder.claim(shared_tmp / "lock", comm).release()

# A failure on rank 1 only, while rank 0 waits in a collective (as it would in a solve).
_ONE_RANK_FAILS = """
import sys
import contactdamage.run as run
def fail(scene, out, comm, quiet=False, stop=None, restart=False):
    if comm.rank == 1:
        raise RuntimeError("disk on fire")
    comm.barrier()
run.run_scene = fail
from contactdamage import cli
sys.exit(cli.main(["run", "block_tension", "--out", sys.argv[1]]))
"""


@pytest.mark.serial
def test_an_error_on_one_rank_ends_every_rank(tmp_path):
    proc = subprocess.run(["mpirun", "-n", "2", sys.executable, "-c", _ONE_RANK_FAILS,
                           str(tmp_path / "out")], env=SUBPROCESS_ENV, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == cli.EXIT_INTERNAL, proc.stderr
    # Rank 1's line and Open MPI's abort banner share its stderr: on Debian 13 a blank of
    # the banner once landed in front of the line (CI of session 19), so it is stripped.
    ours = [line.strip() for line in proc.stderr.splitlines()
            if line.strip().startswith("error:")]
    assert ours == ["error: rank 1: RuntimeError: disk on fire"], proc.stderr


@pytest.mark.serial
def test_more_ranks_than_cells(tmp_path):
    """Four ranks on a mesh of two triangles: ranks without cells run along."""
    args = ["-m", "contactdamage", "run", "block_tension", "--quiet",
            "--set", "geometry.mesh_size=2.0", "--set", "loading.steps=2",
            "--set", "output.plots=false"]
    serial = subprocess.run([sys.executable, *args, "--out", str(tmp_path / "s")],
                            env=SUBPROCESS_ENV, capture_output=True, text=True, timeout=300)
    parallel = subprocess.run(["mpirun", "-n", "4", sys.executable, *args, "--out",
                               str(tmp_path / "p")], env=SUBPROCESS_ENV, capture_output=True,
                              text=True, timeout=300)
    assert serial.returncode == 0 and parallel.returncode == 0, parallel.stderr
    s, p = (json.loads((tmp_path / k / "summary.json").read_text()) for k in ("s", "p"))
    assert p["mpi_size"] == 4 and p["num_cells"] == s["num_cells"] <= 4
    assert p["peak_force"] == pytest.approx(s["peak_force"], rel=1e-9)
    import meshio

    with meshio.xdmf.TimeSeriesReader(str(tmp_path / "p" / "fields.xdmf")) as r:
        assert r.num_steps == 3  # t = 0 and both steps


@pytest.mark.serial
def test_sigterm_to_mpirun_leaves_a_summary(tmp_path):
    """mpirun passes SIGTERM on to its ranks and kills them a second later: the run stops
    at an attempt's boundary and writes its summary (or, if the second runs out first, the
    provisional one its signal handler wrote), which counts the steps of history.csv."""
    out = tmp_path / "p"
    proc = _start(out, launcher=("mpirun", "-n", "2"))
    _wait_rows(proc, out, 3)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    summary = json.loads((out / "summary.json").read_text())
    rows = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
    assert summary["converged"] is False
    assert summary["reason"] == f"interrupted by SIGTERM at step {summary['steps']}"
    assert len(rows) - 1 <= summary["steps"] <= len(rows)  # a row may land after the summary
    _, steps = _read_series(out)
    assert len(steps) >= summary["steps"]  # t = 0 and the completed steps at least


@pytest.mark.serial
def test_full_disk_is_one_line_and_keeps_the_steps(tmp_path, capsys):
    """A results folder on a 1.5 MB tmpfs that fills up mid-run: exit 5 and one line, every
    step written before readable by meshio, and a summary saying why."""
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1500k", "tmpfs", str(disk)],
                             capture_output=True)
    if mounted.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        out = disk / "r"
        code = cli.main(["run", "block_tension", "--quiet", "--out", str(out), "--set",
                         "geometry.mesh_size=0.1", "--set", "loading.steps=50"])
        err = capsys.readouterr().err.strip()
        assert code == cli.EXIT_WRITE, err
        assert len(err.splitlines()) == 1 and err.startswith("error: --out: cannot write"), err
        assert "no space left" in err
        summary = json.loads((out / "summary.json").read_text())
        assert summary["converged"] is False and "could not be written" in summary["reason"]
        _, steps = _read_series(out)
        rows = np.genfromtxt(out / "history.csv", delimiter=",", names=True)
        assert 5 < len(steps) <= len(rows) + 1 < 51  # it stopped part way
    finally:
        subprocess.run(["umount", str(disk)], check=False)


def test_the_python_api_returns_what_the_run_wrote(shared_tmp):
    """api.scene changes a scene by key (also a Scene); api.run calls back at every step
    and returns the history, contact nodes and fields as the files hold them."""
    from contactdamage import api

    base = api.scene("block_tension", *SMALL)
    scene = api.scene(base, "loading.steps=3")
    assert (base.loading.steps, scene.loading.steps) == (5, 3)
    seen = []
    results = api.run(scene, shared_tmp / "api", on_step=lambda r: seen.append(r.load_factor))
    assert results.converged
    np.testing.assert_allclose(seen, [1 / 3, 2 / 3, 1.0])
    history = np.genfromtxt(shared_tmp / "api" / "history.csv", delimiter=",", names=True)
    np.testing.assert_array_equal(results.history["force"], history["force"])
    np.testing.assert_array_equal(results.history["load_factor"], seen)
    assert results.summary == json.loads((shared_tmp / "api" / "summary.json").read_text())
    assert results.contact_nodes == {}  # no contact in this scene
    fields = results.fields()
    assert fields["step"] == 3
    assert len(fields["D"]) == len(fields["cells"])
    assert fields["displacement"].shape == (len(fields["points"]), 3)
    # cell averages of the damage at the points: positive, never above its largest value
    assert 0 < float(fields["D"].max()) <= results.summary["D_max"] + 1e-12
