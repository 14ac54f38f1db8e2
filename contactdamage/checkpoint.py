"""Checkpoints: the state of a run at its last converged step, to continue it from there.

A run writes one after converged steps (``output.checkpoint``; :class:`Checkpoints` says
which: at most 1/20 of the run's time goes into them) and when it ends, into its results
folder::

    checkpoint/latest               the name of the last complete checkpoint
    checkpoint/step_<n>/state.json  the numbers: the stepper's, the energy balance's sums
    checkpoint/step_<n>/state.npz   the fields: u, the damage history at the quadrature
                                    points, the nonlocal and friction fields, the energy
                                    balance's vectors, the predictor

The fields are stored by cell, in the order of the input mesh's cells (every cell's
quadrature values, and every cell's dof values of a finite element function), gathered by
rank 0, so that a run continues on any number of ranks, whatever the partition; the cell
centroids are stored too and checked on reading. Each file is written under a temporary
name and renamed; ``latest`` names the new step only once both are in place, and the older
checkpoint is removed only after that, so a run killed at any moment leaves a whole
checkpoint behind. The history rows come back from ``history.csv`` (written with ``repr``
floats: exact).
"""

from __future__ import annotations

import csv
import dataclasses
import errno
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mpi4py import MPI

from contactdamage import compat
from contactdamage.output import ResultsWriteError
from contactdamage.results_folder import CHECKPOINTS as FOLDER
from contactdamage.scene import SceneError
from contactdamage.stepping import StepRecord

LATEST = "latest"


class CheckpointWriteError(ResultsWriteError):
    """A checkpoint could not be written (a full disk); the previous one is intact.
    Raised on every rank; the command line reports it as any results that cannot be
    written (one line, exit 5)."""


@dataclass
class Saved:
    """A checkpoint as read back (on every rank).

    Attributes:
        step: The step it was written after.
        state: Its state, for this rank's cells (close it once taken up).
        history: The rows of ``history.csv`` up to ``step``.
    """

    step: int
    state: StateReader
    history: list[StepRecord]


def _centroids(mesh) -> np.ndarray:
    """Each local cell's mean node position, (num_cells_with_ghosts, 3)."""
    return mesh.geometry.x[compat.geometry_dofmap(mesh)].mean(axis=1)


class StateWriter:
    """Collects a state by cell and writes it (rank 0) in input cell order.

    The objects that hold a state hand their parts to :meth:`points` (values at the
    quadrature points), :meth:`function` (a finite element function), :meth:`vector` (a
    PETSc vector of a function space) and :meth:`number` (the same on every rank), in an
    ``exchange_state(store)`` method that :class:`StateReader` (same methods, filling the
    parts in place) takes through as well.

    Args:
        mesh: The problem's mesh.
        nq: Quadrature points per cell.
    """

    def __init__(self, mesh, nq: int):
        self.comm = mesh.comm
        self.nq = nq
        self.owned = mesh.topology.index_map(mesh.topology.dim).size_local
        self.cells = compat.original_cell_indices(mesh)[:self.owned]
        self.data = {"centroids": _centroids(mesh)[:self.owned]}
        self.numbers: dict = {}
        self.reading = False

    def points(self, name: str, values: np.ndarray) -> None:
        """Values at every local quadrature point, (..., num_points) in cell-major order."""
        values = np.asarray(values)
        per_cell = values.reshape(*values.shape[:-1], -1, self.nq)[..., :self.owned, :]
        self.data[name] = np.moveaxis(per_cell, -2, 0)

    def function(self, name: str, f) -> None:
        space = f.function_space
        dofs = compat.dofmap_array(space)[:self.owned]
        self.data[name] = f.x.array.reshape(-1, space.dofmap.index_map_bs)[dofs]

    def vector(self, name: str, vec, space) -> None:
        """A PETSc vector laid out as ``space``'s dofs (only its owned entries count)."""
        from dolfinx import fem

        f = fem.Function(space)
        f.x.array[:vec.getLocalSize()] = vec.array
        compat.scatter_forward(f)
        self.function(name, f)

    def number(self, name: str, value):
        """Store ``value`` (the same on every rank); returns it."""
        self.numbers[name] = value
        return value

    def write(self, path: Path) -> str | None:
        """Write the fields to ``path`` (an ``.npz``; collective, rank 0 writes); returns
        rank 0's I/O error or None."""
        parts = self.comm.gather((self.cells, self.data), root=0)
        if self.comm.rank != 0:
            return None
        cells = np.concatenate([c for c, _ in parts])
        fields = {}
        for name in self.data:
            values = np.concatenate([d[name] for _, d in parts])
            fields[name] = np.empty_like(values)
            fields[name][cells] = values
        try:
            _replace(path, lambda f: np.savez(f, **fields))
        except OSError as err:
            return f"{path}: {err.strerror}"
        return None


class StateReader:
    """A checkpoint's state, handed out to this rank's cells (the counterpart of
    :class:`StateWriter`: each getter fills its argument in place)."""

    def __init__(self, mesh, nq: int, path: Path, numbers: dict):
        self.reading = True
        self.nq = nq
        self.cells = compat.original_cell_indices(mesh)
        self.numbers = numbers
        self._file = np.load(path)

    def _rows(self, name: str) -> np.ndarray:
        if name not in self._file.files:
            raise KeyError(name)  # a checkpoint of another version (see run.run_scene)
        return self._file[name][self.cells]

    def points(self, name: str, out: np.ndarray) -> None:
        out[...] = np.moveaxis(self._rows(name), 0, -2).reshape(out.shape)

    def function(self, name: str, f) -> None:
        """Every local dof, ghosts too (each lies in a local cell)."""
        space = f.function_space
        values = f.x.array.reshape(-1, space.dofmap.index_map_bs)
        values[compat.dofmap_array(space)] = self._rows(name)

    def vector(self, name: str, vec, space) -> None:
        from dolfinx import fem

        f = fem.Function(space)
        self.function(name, f)
        vec.setArray(f.x.array[:vec.getLocalSize()])

    def number(self, name: str, value=None):
        """The stored number (``value``, the current one, is ignored)."""
        return self.numbers[name]

    def fits(self, mesh) -> bool:
        """Whether the stored cells are this mesh's (their centroids, to 1e-9 of its size)."""
        if len(self._file["centroids"]) != mesh.topology.index_map(
                mesh.topology.dim).size_global:
            return False
        here = _centroids(mesh)
        size = np.ptp(mesh.geometry.x, axis=0).max() if len(here) else 1.0
        return bool(np.allclose(self._rows("centroids"), here, rtol=0, atol=1e-9 * size))

    def close(self) -> None:
        self._file.close()


def _replace(path: Path, write) -> None:
    """Write ``path`` through ``write(file)`` under a temporary name, then rename it."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
    os.replace(tmp, path)


def write(out_dir: Path, step: int, state: StateWriter) -> None:
    """Write the checkpoint of ``step`` and make it the latest (collective).

    Raises:
        CheckpointWriteError: On every rank, if it could not be written; the latest
            checkpoint is then still the previous one.
    """
    comm = state.comm
    base = Path(out_dir) / FOLDER
    target = base / f"step_{step:06d}"
    error = None
    if comm.rank == 0:
        try:
            target.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            error = f"{target}: {err.strerror}"
    error = comm.bcast(error, root=0)
    if error is None:
        error = state.write(target / "state.npz")
    if comm.rank == 0 and error is None:
        try:
            numbers = {"step": step, **state.numbers}
            _replace(target / "state.json", lambda f: f.write(json.dumps(numbers).encode()))
            _replace(base / LATEST, lambda f: f.write(target.name.encode()))
            for old in base.glob("step_*"):
                if old != target:
                    shutil.rmtree(old, ignore_errors=True)
        except OSError as err:
            error = f"{base}: {err.strerror}"
    error = comm.bcast(error, root=0)
    if error is not None:
        raise CheckpointWriteError(errno.EIO, error)


# A checkpoint is written once the run has gone on for this many times what the last one
# cost since it: at most 1/SPACING of the run's time goes into checkpoints (measured: 0.19 s
# and 20 MB a checkpoint at 65k dofs, against steps of 1 s), and a killed run loses little.
SPACING = 20.0


class Checkpoints:
    """Writes a run's checkpoints (collective calls, on every rank).

    After a converged step (:meth:`after_step`) when :data:`SPACING` times the last
    checkpoint's cost has passed since it (the first step always), and when the run ends
    (:meth:`final`, also after a signal), so that a stopped run continues from its last
    step.

    Args:
        out_dir: The results folder.
        stepper: The run's :class:`~contactdamage.stepping.Stepper`.
    """

    def __init__(self, out_dir: Path, stepper):
        self.out_dir = Path(out_dir)
        self.stepper = stepper
        self.comm = stepper.problem.comm
        self.step = stepper.path.step  # the step of the latest checkpoint
        self.cost = 0.0
        self.since = time.perf_counter()

    def after_step(self, step: int) -> None:
        due = time.perf_counter() - self.since >= SPACING * self.cost or self.step == 0
        if self.comm.bcast(due, root=0):
            self.write(step)

    def final(self, step: int) -> None:
        if step > self.step:
            self.write(step)

    def write(self, step: int) -> None:
        start = time.perf_counter()
        p = self.stepper.problem
        state = StateWriter(p.mesh, p.nq)
        self.stepper.exchange_state(state)
        write(self.out_dir, step, state)
        self.step = step
        self.since = time.perf_counter()
        self.cost = self.comm.allreduce(self.since - start, op=MPI.MAX)


def read(out_dir: Path, mesh, nq: int, history_columns: list[str]) -> Saved:
    """Read the latest checkpoint of a results folder (collective).

    Args:
        out_dir: The results folder.
        mesh: The mesh of the problem to continue (the same scene's; any partition).
        nq: Its quadrature points per cell.
        history_columns: The header ``history.csv`` must have.

    Raises:
        SceneError: (key ``--restart``, on every rank) there is no checkpoint, its files
            cannot be read, or they are not this mesh's.
    """
    comm = mesh.comm
    out_dir = Path(out_dir)
    meta, error = None, None
    if comm.rank == 0:
        meta, error = _read_meta(out_dir, history_columns)
    meta, error = comm.bcast((meta, error), root=0)
    if error is not None:
        raise SceneError("--restart", error)
    path = out_dir / FOLDER / meta.pop("name") / "state.npz"
    reader = None
    try:
        reader = StateReader(mesh, nq, path, meta)
        if not reader.fits(mesh):
            error = (f"the checkpoint in {out_dir} is not of this mesh (the scene it ran "
                     "is needed, unchanged)")
    except (OSError, ValueError, KeyError) as err:
        error = f"{path} cannot be read ({err})"
    error = next((e for e in comm.allgather(error) if e), None)
    if error is not None:
        if reader is not None:
            reader.close()
        raise SceneError("--restart", error)
    history = [StepRecord(**row) for row in meta.pop("history")]
    return Saved(meta["step"], reader, history)


def _read_meta(out_dir: Path, history_columns: list[str]) -> tuple[dict | None, str | None]:
    """Rank 0: (the latest checkpoint's state with its name and history rows, None) or
    (None, why it cannot be used)."""
    base = out_dir / FOLDER
    try:
        name = (base / LATEST).read_text().strip()
    except OSError:
        return None, (f"{out_dir} holds no checkpoint (a run writes one after each converged "
                      "step unless output.checkpoint = false)")
    try:
        meta = json.loads((base / name / "state.json").read_text())
    except (OSError, ValueError) as err:
        return None, f"{base / name}/state.json cannot be read ({err})"
    meta["name"] = name
    try:
        meta["history"] = _history_rows(out_dir / "history.csv", history_columns, meta["step"])
    except (OSError, ValueError) as err:
        return None, f"{out_dir / 'history.csv'}: {err}"
    return meta, None


_TYPES = {f.name: f.type for f in dataclasses.fields(StepRecord)}


def _history_rows(path: Path, columns: list[str], step: int) -> list[dict]:
    """The :class:`StepRecord` fields of the rows of steps 1 … ``step``."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows or rows[0] != columns:
        raise ValueError("its columns are not those of this scene")
    records = []
    for row in rows[1:step + 1]:
        values = dict(zip(rows[0], row, strict=True))
        records.append({k: (int(v) if _TYPES[k] == "int" else float(v))
                        for k, v in values.items() if k in _TYPES})
    if len(records) != step or records[-1]["step"] != step:
        raise ValueError(f"it has {len(rows) - 1} steps, the checkpoint is at step {step}")
    return records
