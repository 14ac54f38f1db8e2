"""The Python API: a scene from a name, a file, a table or another scene, changed with the
dotted keys of ``--set``; a run that returns its results as arrays (docs/api.md).

    from contactdamage import api

    scene = api.scene("punch", "geometry.radius=0.08", "model.regularisation='local'")
    results = api.run(scene, "results/my_punch", on_step=lambda r: print(r.load_factor))
    results.history["contact_force"]      # one value per step (N, or N/m in 2D)
    results.fields()["D"]                  # the last step's damage, per cell

The results are what the run wrote (``history.csv``, ``contact_nodes.csv``,
``summary.json``, ``fields.xdmf``), read back on every rank: the arrays are the files.
Nothing here changes the process: logging is silenced for the run only.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from contactdamage.scene import (
    Scene,
    apply_overrides,
    read_scene_table,
    resolved_table,
    scene_from_dict,
)


def scene(spec: str | Path | dict | Scene, *overrides: str) -> Scene:
    """A validated scene.

    Args:
        spec: A built-in scene's name, a ``.toml`` path, a scene table (a dict as the TOML
            would give it) or a :class:`~contactdamage.scene.Scene` to change.
        overrides: ``KEY=VALUE`` strings with the dotted keys of ``contactdamage run --set``
            (``"contact.0.friction=0.3"``), applied before validation.

    Raises:
        SceneError: A key or value that the scene schema refuses (its ``key`` names it).
    """
    if isinstance(spec, Scene):
        data, base = resolved_table(spec), None
    elif isinstance(spec, dict):
        data, base = copy.deepcopy(spec), None
    else:
        data, base = read_scene_table(str(spec))
    return scene_from_dict(apply_overrides(data, list(overrides)), base)


@dataclass
class Results:
    """A run's results, read from its folder.

    Attributes:
        folder: The results folder.
        summary: ``summary.json`` (``converged``, ``reason``, ``peak_force``, ...).
        history: ``history.csv`` by column: one entry per converged step (units in
            docs/scenes.md).
        contact_nodes: ``contact_nodes.csv`` by column, the final state of every contact's
            slave nodes (empty without contact).
    """

    folder: Path
    summary: dict
    history: dict[str, np.ndarray]
    contact_nodes: dict[str, np.ndarray]

    @classmethod
    def read(cls, folder: str | Path) -> Results:
        """The results of a run that wrote into ``folder``."""
        folder = Path(folder)
        return cls(folder=folder,
                   summary=json.loads((folder / "summary.json").read_text()),
                   history=_columns(folder / "history.csv"),
                   contact_nodes=_columns(folder / "contact_nodes.csv"))

    @property
    def converged(self) -> bool:
        return bool(self.summary["converged"])

    def fields(self, step: int = -1) -> dict[str, np.ndarray]:
        """The fields of one written step of ``fields.xdmf`` (``-1``: the last).

        Returns:
            ``points`` (the nodes, (N, 3)), ``cells`` (their connectivity), ``step`` (the
            step it was written at; ``history`` has its load factor) and every field by
            name: nodal ones (``displacement``, (N, 3)) and per-cell ones (``D``, the
            stresses).
        """
        import meshio

        with meshio.xdmf.TimeSeriesReader(str(self.folder / "fields.xdmf")) as reader:
            points, cells = reader.read_points_cells()
            frames = list(range(reader.num_steps))
            time, point_data, cell_data = reader.read_data(frames[step])
        out = {"points": points, "cells": cells[0].data, "step": round(float(time))}
        out.update(point_data)
        out.update({name: blocks[0] for name, blocks in cell_data.items()})
        return out


def _columns(path: Path) -> dict[str, np.ndarray]:
    """A CSV file by column ({} when the run wrote none)."""
    if not path.exists():
        return {}
    table = np.genfromtxt(path, delimiter=",", names=True, ndmin=1)
    return {name: np.asarray(table[name]) for name in table.dtype.names}


def run(spec: str | Path | dict | Scene, out_dir: str | Path, *overrides: str,
        on_step: Callable | None = None, quiet: bool = True, comm=None) -> Results:
    """Run a scene into ``out_dir`` and return its results.

    Args:
        spec: As for :func:`scene`.
        out_dir: The results folder (as ``contactdamage run --out``).
        overrides: As for :func:`scene`.
        on_step: Called on every rank after each converged step has been written, with its
            :class:`~contactdamage.stepping.StepRecord` (``step``, ``load_factor``,
            ``displacement``, ``force``, ``D_max``, the energies), e.g. for a live plot.
        quiet: No progress lines on the console.
        comm: The communicator (``MPI.COMM_WORLD`` by default).

    Returns:
        The run's :class:`Results`, converged or not (``results.summary["reason"]`` says
        why it stopped).
    """
    from mpi4py import MPI

    from contactdamage.run import run_scene

    comm = MPI.COMM_WORLD if comm is None else comm
    validated = scene(spec, *overrides)
    run_scene(validated, Path(out_dir), comm, quiet=quiet, on_step=on_step)
    comm.barrier()  # rank 0 wrote the files
    return Results.read(out_dir)


def restart(out_dir: str | Path, *overrides: str, on_step: Callable | None = None,
            quiet: bool = True, comm=None) -> Results:
    """Continue the run whose results are in ``out_dir`` from its last checkpoint (as
    ``contactdamage run --restart out_dir``) and return its results, the steps before the
    checkpoint included.

    Args:
        out_dir: The results folder of the run.
        overrides: ``solver.max_steps=...`` and ``solver.max_wall_time=...`` only.
        on_step, quiet, comm: As for :func:`run` (``on_step`` sees the new steps).

    Raises:
        SceneError: Another key is overridden, or the folder holds no checkpoint of its
            scene.
    """
    from mpi4py import MPI

    from contactdamage.run import restart_scene, run_scene

    comm = MPI.COMM_WORLD if comm is None else comm
    run_scene(restart_scene(out_dir, list(overrides)), Path(out_dir), comm, quiet=quiet,
              on_step=on_step, restart=True)
    comm.barrier()
    return Results.read(out_dir)
