"""Results of a run: XDMF time series, ``history.csv``, ``summary.json``, plots.

Quadrature data (damage, stresses) is written as cell data: the quadrature-weighted mean
over each cell, which is the exact cell average on affine cells. Files are written by
rank 0 (the fields gathered to it, :mod:`contactdamage.xdmf`); every maximum is reduced
over all ranks.
"""

from __future__ import annotations

import csv
import dataclasses
import errno
import json
import os
import platform
from pathlib import Path

import numpy as np

from mpi4py import MPI

import dolfinx
from dolfinx import fem

from contactdamage import compat, mazars, xdmf
from contactdamage.problem import DamageProblem
from contactdamage.scene import moving_contacts, resolved_table, to_toml
from contactdamage.stepping import RunResult, StepRecord

# ``control`` is a column only for scenes with a [control] section.
HISTORY_COLUMNS = [f.name for f in dataclasses.fields(StepRecord) if f.name != "control"]


def point_fields(problem: DamageProblem) -> dict[str, np.ndarray]:
    """Damage, strain and stress measures at every quadrature point (local and ghost cells).

    Returns:
        Name -> array of shape (N,). Stresses in Pa.
    """
    eps = problem.strains_at_points()
    n = eps.shape[0]
    sigma = np.zeros((n, 3, 3))
    eps_eq = np.zeros(n)  # of the current u (an elastic body's is never measured)
    history = problem.state.committed
    for b in problem.bodies:
        eps3 = mazars.full_strain(eps[b.points], b.params.nu, problem.hypothesis)
        sigma[b.points] = mazars.stress(eps3, history.D[b.points], b.params)
        eps_eq[b.points] = mazars.equivalent_strain(eps3)
    principal = np.linalg.eigvalsh(sigma)[:, ::-1]
    dev = sigma - np.trace(sigma, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3
    fields = {
        "D": history.D, "D_t": history.D_t, "D_c": history.D_c,
        "equivalent_strain": eps_eq,
        "sigma_xx": sigma[:, 0, 0], "sigma_yy": sigma[:, 1, 1], "sigma_xy": sigma[:, 0, 1],
        "sigma_zz": sigma[:, 2, 2],
        "sigma_1": principal[:, 0], "sigma_2": principal[:, 1], "sigma_3": principal[:, 2],
        "von_mises": np.sqrt(1.5 * np.einsum("nij,nij->n", dev, dev)),
    }
    if problem.regularisation is not None:
        fields["nonlocal_strain"] = problem.nonlocal_strain.x.array
    return fields


def curve_labels(scene) -> tuple[str, str]:
    """What the ``displacement`` and ``force`` columns of ``history.csv`` are, in words (the
    curve ``output.force`` names)."""
    lo = scene.loading
    moving = moving_contacts(scene)
    if lo.kind == "displacement":
        driving = (f"imposed {lo.component} displacement of {lo.group}",
                   f"reaction on {lo.group}, {lo.component}")
    elif lo.kind == "pressure":
        driving = f"mean displacement of {lo.group}", f"pressure resultant on {lo.group}"
    elif moving:
        driving = (f"contact {moving[0]} travel ({scene.contacts[moving[0]].obstacle})",
                   f"contact {moving[0]} force along its motion")
    else:
        driving = "displacement", "force (no load, no moving obstacle)"
    if scene.output.force == "load":
        return driving
    index = int(scene.output.force.partition(".")[2])
    c = scene.contacts[index]
    if index in moving:
        return f"contact {index} travel ({c.obstacle})", f"contact {index} force along its motion"
    return driving[0], f"contact {index} normal force ({c.slave})"


def _contacts(problem: DamageProblem) -> list[tuple[str, object]]:
    """``(prefix, contact)`` of the rigid-obstacle pairs and of the two-body pairs."""
    return [(prefix, c) for prefix, c in (("contact", problem.contact),
                                          ("interface", problem.pairing)) if c is not None]


def _control_columns(problem: DamageProblem) -> list[str]:
    """The ``control`` column of a scene under indirect control (none without)."""
    return ["control"] if problem.scene.control is not None else []


def _sum_columns(problem: DamageProblem) -> list[str]:
    """The summed contact force columns the scene has (none without contact).

    ``contact_force`` and ``tangential_force`` sum over the rigid-obstacle pairs,
    ``interface_force`` and ``interface_tangential_force`` over the pairs between two
    bodies (their slave sides). In the order of :meth:`ResultsWriter._contact_values`.
    """
    columns = []
    for prefix, c in _contacts(problem):
        columns.append(f"{prefix}_force")
        if c.friction.active:
            columns.append("tangential_force" if prefix == "contact"
                           else f"{prefix}_tangential_force")
    return columns


def _pair_columns(problem: DamageProblem) -> list[tuple[str, int, bool]]:
    """``(column, [[contact]] index, tangential)`` of the per-pair force columns:
    ``contact<i>_force`` for every entry, ``contact<i>_tangential_force`` for those
    with friction."""
    columns = []
    for i, spec in enumerate(problem.scene.contacts):
        columns.append((f"contact{i}_force", i, False))
        if spec.friction > 0:
            columns.append((f"contact{i}_tangential_force", i, True))
    return columns


def _contact_columns(problem: DamageProblem) -> list[str]:
    """Extra history columns of a scene with contact (none without)."""
    return _sum_columns(problem) + [name for name, _, _ in _pair_columns(problem)]


def history_columns(problem: DamageProblem) -> list[str]:
    """The header of ``history.csv``."""
    return HISTORY_COLUMNS + _control_columns(problem) + _contact_columns(problem)


class ResultsWriteError(OSError):
    """The results could not be written (a full disk, an I/O error); the steps written
    before are intact. Raised on every rank."""


class ResultsWriter:
    """Writes the results contract of a run into one folder.

    Args:
        out_dir: Output folder (created).
        problem: The problem being solved.
        resume: The last step of a run continued from its checkpoint: the files are kept
            up to it (``history.csv`` and ``fields.xdmf`` cut back to it) and go on.
    """

    def __init__(self, out_dir: Path, problem: DamageProblem, resume: StepRecord | None = None):
        self.out_dir = Path(out_dir)
        self.problem = problem
        self.comm = problem.comm
        self.rank0 = self.comm.rank == 0
        self.failed = None  # the I/O error that stopped the writing, if any
        scene = problem.scene

        def start() -> None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "scene.toml").write_text(to_toml(resolved_table(scene)) + "\n")
            path = self.out_dir / "history.csv"
            if resume is not None:  # keep the rows up to the checkpoint's step
                with open(path, newline="") as f:
                    rows = f.readlines()[:resume.step + 1]
                xdmf.replace_whole(path, "".join(rows).encode())
            self._history_file = open(path, "a" if resume is not None else "w", newline="")
            self._history = csv.writer(self._history_file)
            if resume is None:
                self._history.writerow(history_columns(self.problem))
            self._history_file.flush()

        self._collective(start)
        msh = problem.mesh
        self._num_dofs = problem.num_dofs()  # for a summary written without collectives
        self._num_cells = msh.topology.index_map(msh.topology.dim).size_local
        self._weights = problem.qweights / problem.qweights.sum()
        self.series = None        # the time series file (rank 0), None without fields
        self.steps_written = 0    # steps in fields.xdmf, the initial state included
        self._pending = None      # (step, information, fields) of the last unwritten step
        if scene.output.fields:
            self._order = xdmf.GlobalOrder(msh)
            every = scene.output.every

            def series() -> None:
                # Continued: the steps an uninterrupted run would have written by now.
                keep = None if resume is None else (
                    lambda n: n <= resume.step and n % every == 0)
                try:
                    self.series = xdmf.TimeSeriesFile(self.out_dir / "fields.xdmf",
                                                      self._order.points, self._order.cells,
                                                      self._order.cell_type, keep)
                except ValueError as err:  # a series that is not this run's
                    raise OSError(errno.EINVAL, f"cannot continue it: {err}",
                                  str(self.out_dir / "fields.xdmf")) from err

            self._collective(series)
            self._u_out = None
            if scene.model.degree > 1:  # the nodes carry degree-1 data only
                self._u_out = fem.Function(compat.vector_space(msh, 1), name="displacement")
            if resume is None:
                initial = {"load_factor": 0.0, **({"control": 0.0} if scene.control else {})}
                self._pending = (0, initial, self._frame())
                self._write_pending()
            else:
                self.steps_written = self.comm.bcast(
                    len(self.series.steps) if self.rank0 else None, root=0)
                if resume.step % every:  # the last state is due at the end of the run
                    self._pending = (resume.step, self._information(resume), self._frame())

    def _contact_values(self) -> list[float]:
        """The contact force columns of the current state (collective): each pair's force
        is assembled once, and the sums are those of the pairs (as ``force()`` sums them)."""
        sums, normal, tangential = [], {}, {}
        for _, c in _contacts(self.problem):
            forces = c.pair_forces()
            sums.append(sum(forces.values()))
            normal.update(forces)
            if c.friction.active:
                forces = c.friction.pair_forces()
                sums.append(sum(forces.values()))
                tangential.update(forces)
        # A friction that starts later (friction_from) is still 0 before it.
        pairs = [tangential.get(i, 0.0) if along else normal[i]
                 for _, i, along in _pair_columns(self.problem)]
        return sums + pairs

    def cell_average(self, values: np.ndarray) -> np.ndarray:
        """Quadrature-weighted cell means of point values, (num_cells_with_ghosts,)."""
        return values.reshape(-1, self.problem.nq) @ self._weights

    def _collective(self, write) -> None:
        """Run ``write()`` on rank 0 and raise :class:`ResultsWriteError` on every rank if
        it met an I/O error (the other ranks would otherwise go on into a collective)."""
        message = None
        if self.rank0:
            try:
                write()
            except OSError as err:
                message = f"{err.strerror or err} ({err.filename or self.out_dir})"
        message = self.comm.bcast(message, root=0)
        if message is not None:
            self.failed = message
            raise ResultsWriteError(errno.EIO, message)

    def write_step(self, record: StepRecord) -> None:
        """Append one converged step to the history and, every ``output.every``, the fields."""
        contact_values = self._contact_values()

        def row() -> None:
            self._history.writerow([getattr(record, c) for c in HISTORY_COLUMNS]
                                   + [record.control] * len(_control_columns(self.problem))
                                   + contact_values)
            self._history_file.flush()

        self._collective(row)
        if not self.problem.scene.output.fields:
            return
        # Every step's fields are gathered, also between the ``output.every``-th ones: the
        # last converged state is then on hand for finish(), whatever the run's end.
        self._pending = (record.step, self._information(record), self._frame())
        if record.step % self.problem.scene.output.every == 0:
            self._write_pending()

    def _information(self, record: StepRecord) -> dict[str, float]:
        """The numbers a step's grid carries in ``fields.xdmf``."""
        information = {"load_factor": record.load_factor}
        if self.problem.scene.control is not None:
            information["control"] = record.control
        return information

    def _frame(self) -> list[tuple[str, str, np.ndarray]] | None:
        """``(name, center, values)`` of every field of the current state, in file order on
        rank 0 (None elsewhere). Collective."""
        order = self._order
        u = self.problem.u
        if self._u_out is not None:
            self._u_out.interpolate(u)
            u = self._u_out
        displacement = order.at_nodes(u)
        # Three components: ParaView's vector filters (Warp By Vector) want 3-D vectors.
        displacement = np.pad(displacement, ((0, 0), (0, 3 - displacement.shape[1])))
        fields = [("displacement", "Node", order.gather_nodes(displacement))]
        for name, values in point_fields(self.problem).items():
            means = self.cell_average(values)[:self._num_cells]
            fields.append((name, "Cell", order.gather_cells(means)))
        for _, c in _contacts(self.problem):
            functions = c.output_fields() + (c.friction.output_fields()
                                             if c.friction.active else [])
            for f in functions:
                fields.append((f.name, "Node", order.gather_nodes(order.at_nodes(f)[:, 0])))
        return fields if self.rank0 else None

    def _write_pending(self) -> None:
        """Write the last gathered step to ``fields.xdmf`` (rank 0) unless it is there."""
        if self._pending is None:
            return
        step, information, fields = self._pending
        self._pending = None
        self._collective(lambda: self.series.write_step(step, fields, information))
        self.steps_written += 1

    def summary(self, result: RunResult, wall_time: float) -> dict:
        """The ``summary.json`` content (identical on every rank)."""
        p = self.problem
        fields = {k: v[:p.num_owned_points] for k, v in point_fields(p).items()}

        def gmax(values: np.ndarray) -> float:
            return self.comm.allreduce(float(np.max(values, initial=-np.inf)), op=MPI.MAX)

        forces = [abs(r.force) for r in result.history]
        contact = {}
        for prefix, c in _contacts(self.problem):
            contact[f"{prefix}_force"] = c.force()
            contact[f"{prefix}_width"] = c.width()
            if c.friction.active:
                tangential = "" if prefix == "contact" else f"{prefix}_"
                contact[f"{tangential}tangential_force"] = c.friction.force()
                contact[f"{tangential}stick_width"] = c.friction.stick_width()
        return {
            "scene": p.scene.name,
            "converged": result.converged,
            "reason": result.reason,
            "steps": len(result.history),
            "step_cuts": result.cuts,
            "load_factor": result.history[-1].load_factor if result.history else 0.0,
            "D_max": gmax(fields["D"]),
            "D_t_max": gmax(fields["D_t"]),
            "D_c_max": gmax(fields["D_c"]),
            "sigma_1_max": gmax(fields["sigma_1"]),
            "sigma_3_min": -gmax(-fields["sigma_3"]),
            "sigma_xx_max_abs": gmax(np.abs(fields["sigma_xx"])),
            "sigma_yy_max_abs": gmax(np.abs(fields["sigma_yy"])),
            "von_mises_max": gmax(fields["von_mises"]),
            "peak_force": max(forces, default=0.0),
            # The worst step of the energy balance (contactdamage.energy): small on a path.
            "energy_error": max((r.energy_error for r in result.history), default=0.0),
            "warnings": result.warnings,
            **({"lag_energy": result.lag_energy} if p.implex else {}),
            **({"control": result.history[-1].control if result.history else 0.0}
               if p.scene.control is not None else {}),
            **contact,
            "staggered_iterations": sum(r.staggered_iterations for r in result.history),
            "snes_iterations": sum(r.snes_iterations for r in result.history),
            # The Newton solves' linear solves and the factorisations they made
            # (contactdamage.linear, solver.refactor_iterations).
            "linear_solves": result.linear.solves,
            "factorisations": result.linear.factorisations,
            "kept_updates": result.linear.updates,
            "regularisation": p.scene.model.regularisation,
            "linear_solver": p.linear_solver,  # "auto" resolved
            "num_dofs": p.num_dofs(),
            "num_cells": p.mesh.topology.index_map(p.mesh.topology.dim).size_global,
            "mpi_size": self.comm.size,
            "wall_time_s": wall_time,
            "versions": {"dolfinx": dolfinx.__version__, "python": platform.python_version()},
        }

    def provisional_summary(self, history: list[StepRecord], reason: str,
                            wall_time: float) -> None:
        """Rank 0 writes a ``summary.json`` from the completed steps alone, with no
        collective call: what a signal handler can do in the second ``mpirun`` leaves its
        ranks between SIGTERM and SIGKILL. A run that gets as far replaces it by the full
        summary (:meth:`finish`)."""
        if not self.rank0:
            return
        last = history[-1] if history else None
        summary = {
            "scene": self.problem.scene.name, "converged": False, "reason": reason,
            "provisional": True, "steps": len(history),
            "load_factor": last.load_factor if last else 0.0,
            "D_max": last.D_max if last else 0.0,
            "peak_force": max((abs(r.force) for r in history), default=0.0),
            "num_dofs": self._num_dofs, "mpi_size": self.comm.size, "wall_time_s": wall_time,
        }
        self._write_summary(summary)

    def _write_summary(self, summary: dict) -> None:
        """Rank 0: replace ``summary.json`` atomically (never a truncated one)."""
        partial = self.out_dir / ".summary.json.partial"
        partial.write_text(json.dumps(summary, indent=2) + "\n")
        os.replace(partial, self.out_dir / "summary.json")

    def finish(self, result: RunResult, wall_time: float) -> dict:
        """Close the files, write ``summary.json`` and the plots; returns the summary."""
        summary = self.summary(result, wall_time)
        if self.failed is not None:  # the disk is full: keep what was written, add the summary
            summary.update(converged=False, reason=f"stopped: the results could not be "
                                                   f"written: {self.failed}")
            if self.rank0:  # into the room xdmf.RESERVE_BYTES kept, if it is still there
                try:
                    self._history_file.close()
                    self._write_summary(summary)
                except OSError:
                    pass
            self.comm.barrier()
            return summary
        profile = self.profile()
        contact_nodes = self.contact_nodes()
        plot_data = self._gather_damage_map() if self.problem.scene.output.plots else None
        self._write_pending()  # the final state, whatever ``output.every`` says

        def files() -> None:
            self._history_file.close()
            self._write_summary(summary)
            if profile is not None:
                np.savetxt(self.out_dir / "profile.csv", np.column_stack(list(profile.values())),
                           delimiter=",", header=",".join(profile), comments="")
            if contact_nodes is not None:
                np.savetxt(self.out_dir / "contact_nodes.csv",
                           np.column_stack(list(contact_nodes.values())), delimiter=",",
                           fmt="%.10g",
                           header=",".join(contact_nodes), comments="")
            if plot_data is not None:
                from contactdamage import plots

                plots.force_displacement(result.history, self.out_dir / "force_displacement.png",
                                         curve_labels(self.problem.scene),
                                         self.problem.scene.name)
                last = result.history[-1] if result.history else None
                when = (f"step {last.step}, load factor {last.load_factor:.4g}" if last
                        else "initial state")
                plots.damage_map(*plot_data, self.out_dir / "damage.png",
                                 f"{self.problem.scene.name}: damage D", when)

        self._collective(files)
        self.comm.barrier()
        return summary

    def profile(self) -> dict[str, np.ndarray] | None:
        """Cell-mean fields sampled along ``output.profile`` (same on every rank)."""
        line = self.problem.scene.output.profile
        if not line:
            return None
        n = self.problem.scene.output.profile_points
        t = np.linspace(0.0, 1.0, n)
        points = np.zeros((n, 3))
        points[:, 0] = line[0] + t * (line[2] - line[0])
        points[:, 1] = line[1] + t * (line[3] - line[1])
        cells = compat.cells_at_points(self.problem.mesh, points)
        owned = self.problem.mesh.topology.index_map(self.problem.mesh.topology.dim).size_local
        mine = (cells >= 0) & (cells < owned)  # each point counted by one owner only
        out = {"s": t * np.hypot(line[2] - line[0], line[3] - line[1]),
               "x": points[:, 0], "y": points[:, 1]}
        found = self.comm.allreduce(mine.astype(int), op=MPI.SUM)
        for name, values in point_fields(self.problem).items():
            local = np.zeros(n)
            local[mine] = self.cell_average(values)[cells[mine]]
            out[name] = self.comm.allreduce(local, op=MPI.SUM) / np.maximum(found, 1)
        out["inside"] = (found > 0).astype(float)
        return out

    CONTACT_NODE_COLUMNS = ("pressure", "tangential_traction", "slip", "status", "mu_p")

    def contact_nodes(self) -> dict[str, np.ndarray] | None:
        """The slave nodes of every contact pair, final state, sorted by x (all ranks).

        Columns ``interface`` (0 rigid obstacle, 1 another body), ``contact`` (the
        ``[[contact]]`` index), ``x``, ``y`` and
        :attr:`CONTACT_NODE_COLUMNS` (the tangential ones 0 for a frictionless pair, as
        ``status``: 1 stick where the pressure is positive).
        """
        tables = []
        for prefix, c in _contacts(self.problem):
            nodes = c.friction.nodal() if c.friction.active else c.nodal()
            n = len(nodes["x"])
            columns = {"interface": np.full(n, float(prefix == "interface")),
                       "contact": nodes["contact"], "x": nodes["x"][:, 0], "y": nodes["x"][:, 1]}
            for name in self.CONTACT_NODE_COLUMNS:
                columns[name] = nodes.get(name, np.zeros(n))
            if not c.friction.active:
                columns["status"] = (nodes["pressure"] > 0).astype(float)
            tables.append(columns)
        if not tables:
            return None
        table = {k: np.concatenate(self.comm.allgather(np.concatenate([t[k] for t in tables])))
                 for k in tables[0]}
        order = np.lexsort((table["x"], table["contact"], table["interface"]))
        return {k: v[order] for k, v in table.items()}

    def _gather_damage_map(self):
        """Owned cells' vertex coordinates and mean damage, gathered on rank 0."""
        p = self.problem
        msh = p.mesh
        num_owned = msh.topology.index_map(msh.topology.dim).size_local
        x = msh.geometry.x[:, :2]
        dofmap = compat.geometry_dofmap(msh)
        corners = dofmap[:num_owned, :4 if msh.topology.cell_name() == "quadrilateral" else 3]
        if msh.topology.cell_name() == "quadrilateral":
            corners = corners[:, [0, 1, 3, 2]]  # tensor-product order to polygon order
        polygons = x[corners]
        damage = self.cell_average(p.state.committed.D)[:num_owned]
        polygons = self.comm.gather(polygons, root=0)
        damage = self.comm.gather(damage, root=0)
        if self.rank0:
            return np.concatenate(polygons), np.concatenate(damage)
        return None
