"""One run of a scene, from the validated scene to the results folder."""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

from mpi4py import MPI

from contactdamage import checkpoint
from contactdamage.geometry import build_mesh
from contactdamage.output import ResultsWriter, history_columns
from contactdamage.problem import DamageProblem
from contactdamage.results_folder import ResultsFolder
from contactdamage.rigid_modes import check_problem
from contactdamage.scene import Scene, SceneError, load_scene
from contactdamage.stepping import RunResult, Stepper, StepRecord


class Interrupted(Exception):
    """A run stopped by SIGINT or SIGTERM after a completed step; its summary is on disk.

    Args:
        signum: The signal.
        step: The last completed step (0: none).
    """

    def __init__(self, signum: int, step: int):
        self.signum = signum
        self.step = step
        self.signal_name = signal.Signals(signum).name
        self.step_cuts = 0  # set by the solver it interrupts
        super().__init__(f"interrupted by {self.signal_name} at step {step}")

    @property
    def exit_code(self) -> int:
        """128 + the signal number, as a shell reports a process that the signal ended."""
        return 128 + self.signum


class StopSignals:
    """While active, SIGINT and SIGTERM ask the run to stop at its next safe point.

    The handler only records the signal: raising from it could unwind through a PETSc call
    (and surface as a PETSc error), so the run checks the record after each step, where
    the state is a converged one. The first signal also restores the default action, so a
    second one ends the process at once, even inside a long solve (no summary then).
    Handlers can only be installed from the main thread; elsewhere this does nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self):
        self.signum = 0
        self.on_signal = None  # called with the signal number, in the handler (no collectives)
        self._previous = {}
        self._handler = self._handle  # one bound method, to recognise it in rearm()

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            self._previous = {s: signal.signal(s, self._handler) for s in self.SIGNALS}
        return self

    def rearm(self) -> None:
        """Reinstall the handlers if a library replaced them (``gmsh.finalize()`` puts back
        the SIGINT handler it found when gmsh was imported)."""
        if self.signum:
            return
        for s in self._previous:
            if signal.getsignal(s) is not self._handler:
                signal.signal(s, self._handler)

    def __exit__(self, *exc) -> None:
        for s, handler in self._previous.items():
            signal.signal(s, handler)
        self._previous = {}

    def _handle(self, signum: int, frame) -> None:
        self.signum = signum
        for s in self.SIGNALS:
            signal.signal(s, signal.SIG_DFL)
        if self.on_signal is not None:
            try:
                self.on_signal(signum)
            except Exception:  # never from a signal handler: the clean stop still follows
                pass

    def check(self, comm: MPI.Comm, step: int) -> None:
        """Raise :class:`Interrupted` on every rank if any rank got a signal (collective:
        the ranks must leave the step loop together)."""
        self.rearm()
        signum = comm.allreduce(self.signum, op=MPI.MAX)
        if signum:
            raise Interrupted(signum, step)


@contextlib.contextmanager
def quiet_jit():
    """FFCx's JIT build logs every compiler call at INFO: silenced while this is active,
    and the logging level of the process restored after it (a notebook keeps its own)."""
    previous = logging.root.manager.disable
    logging.disable(max(previous, logging.INFO))
    try:
        yield
    finally:
        logging.disable(previous)


def check_scene(scene: Scene, comm: MPI.Comm = MPI.COMM_WORLD) -> None:
    """Build a scene's mesh and problem and check it as a run would, without running it.

    Collective.

    Raises:
        SceneError: The first problem a run would find (names, points, overlaps, a body
            that nothing holds).
    """
    with quiet_jit():
        problem = DamageProblem(scene, build_mesh(scene.geometry, comm, gdim=scene.dim))
        try:
            check_problem(problem)
        finally:
            problem.destroy()


# What a continued run may change: its budgets, not the physics or the path it continues.
RESTART_KEYS = ("solver.max_steps", "solver.max_wall_time")


def restart_scene(folder: str | Path, overrides: list[str] | None = None) -> Scene:
    """The scene of the run whose results are in ``folder`` (its ``scene.toml``), to continue
    it with :func:`run_scene` (``restart=True``).

    Args:
        folder: The results folder of the run.
        overrides: ``KEY=VALUE`` strings for the keys of :data:`RESTART_KEYS` only.

    Raises:
        SceneError: (key ``--set``) another key is overridden, or (``--restart``) the folder
            holds no run.
    """
    for item in overrides or []:
        key = item.partition("=")[0].strip()
        if key not in RESTART_KEYS:
            raise SceneError("--set", f"{key}: a continued run can change only "
                             f"{' and '.join(RESTART_KEYS)} (the rest is the run it continues)")
    path = Path(folder) / "scene.toml"
    if not path.is_file():
        raise SceneError("--restart", f"{folder} holds no scene.toml: not the results folder "
                         "of a run")
    return load_scene(str(path), overrides)


def run_scene(scene: Scene, out_dir: Path, comm: MPI.Comm = MPI.COMM_WORLD,
              quiet: bool = False, stop: StopSignals | None = None,
              on_step: Callable[[StepRecord], None] | None = None,
              restart: bool = False) -> dict:
    """Mesh, solve and write a scene.

    Args:
        scene: The validated scene.
        out_dir: Results folder (an earlier run's outputs in it are removed once the scene
            is known to fit its mesh; see :mod:`contactdamage.results_folder`).
        comm: Communicator the mesh is distributed over.
        quiet: No progress lines.
        stop: Signals that end the run after the current step (None: not checked).
        on_step: Called with each converged step's record once it is written.
        restart: Continue the run of ``out_dir`` from its last checkpoint
            (:mod:`contactdamage.checkpoint`; ``scene`` is the one it ran, see
            :func:`restart_scene`): its files are kept up to that step and the run goes on
            as if it had never stopped.

    Returns:
        The summary (also written as ``summary.json``).

    Raises:
        SceneError: The scene does not fit its mesh (e.g. a missing group), or ``out_dir``
            cannot be used (key ``--out``; checked before meshing: nothing is created or
            removed for a run that stops before it solves).
        Interrupted: ``stop`` got a signal; the summary says so and is on disk.
    """
    with quiet_jit():
        return _run_scene(scene, out_dir, comm, quiet, stop, on_step, restart)


def _run_scene(scene: Scene, out_dir: Path, comm: MPI.Comm, quiet: bool,
               stop: StopSignals | None, callback: Callable[[StepRecord], None] | None,
               restart: bool) -> dict:

    def log(line: str) -> None:
        if comm.rank == 0 and not quiet:
            print(line, flush=True)

    with ResultsFolder.claim(out_dir, comm) as folder:
        mesh_data = build_mesh(scene.geometry, comm, gdim=scene.dim)
        if mesh_data.cached is not None:
            log(f"mesh read from the cache: {mesh_data.cached}")
        if stop is not None:
            stop.rearm()
        problem = DamageProblem(scene, mesh_data)
        saved = None
        try:
            check_problem(problem)  # a scene held by nothing: MUMPS would solve it quietly
            if restart:
                saved = checkpoint.read(out_dir, problem.mesh, problem.nq,
                                        history_columns(problem))
        except SceneError:
            problem.destroy()
            raise
        stepper = Stepper(problem, log)
        try:
            if saved is not None:
                try:
                    stepper.exchange_state(saved.state, saved.history)
                except KeyError as err:
                    raise SceneError("--restart", f"the checkpoint in {out_dir} holds no "
                                     f"'{err.args[0]}': it was written by another version of "
                                     "contactdamage; run the scene again without --restart") \
                        from None
                finally:
                    saved.state.close()
            # The scene fits its mesh (and its checkpoint): now clear the folder.
            folder.prepare(clear=not restart)
        except SceneError:
            stepper.destroy()
            problem.destroy()
            raise
        log(f"{scene.name}: {problem.num_dofs()} dofs, {comm.size} rank(s), "
            f"results in {out_dir}" + (f", continued from step {saved.step}" if saved else ""))
        if scene.solver.linear_solver == "auto" and problem.linear_solver != "mumps":
            log(f"linear solver: {problem.linear_solver} (solver.linear_solver = \"auto\": "
                f"elastic bodies, {problem.num_dofs()} dofs on {comm.size} ranks)")
        if hasattr(problem.regularisation, "describe"):
            log(problem.regularisation.describe())
        records = stepper.history  # the steps done, should the solver not return
        writer = ResultsWriter(out_dir, problem, records[-1] if saved and records else None)
        start = time.perf_counter() - stepper.elapsed
        if stop is not None:  # under mpirun, SIGKILL follows SIGTERM within a second
            stop.on_signal = lambda signum: writer.provisional_summary(
                records, str(Interrupted(signum, len(records))), time.perf_counter() - start)

        checkpoints = checkpoint.Checkpoints(out_dir, stepper) if scene.output.checkpoint \
            else None

        def on_step(record: StepRecord) -> None:
            writer.write_step(record)
            if checkpoints is not None:
                checkpoints.after_step(record.step)
            if callback is not None:
                callback(record)
            if stop is not None:  # after the write: step N is complete on disk
                stop.check(comm, record.step)

        result = interrupted = None
        try:
            try:
                if stop is not None:
                    stop.check(comm, len(records))  # a signal while meshing
                attempt = None if stop is None else (lambda: stop.check(comm, len(records)))
                result = stepper.run(on_step, attempt)
            except Interrupted as err:
                interrupted = err
                result = RunResult(converged=False, reason=str(err), history=records,
                                   cuts=err.step_cuts)
            if checkpoints is not None:  # the last converged state (or restored to it)
                checkpoints.final(stepper.path.step)
        finally:
            if result is None:  # an exception escaped: still close the files that hold the steps
                result = RunResult(converged=False, reason="interrupted by an error",
                                   history=records)
            summary = writer.finish(result, time.perf_counter() - start)
            stepper.destroy()
            problem.destroy()
    log(f"{'converged' if summary['converged'] else 'NOT converged'}: {summary['reason']}; "
        f"D_max {summary['D_max']:.4f}, peak force {summary['peak_force']:.5e} N, "
        f"{summary['wall_time_s']:.1f} s")
    if interrupted is not None:
        raise interrupted
    return summary
