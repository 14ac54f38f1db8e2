"""A scene's load steps timed apart from its set-up, for the benchmarks that chart accuracy
against time: the mesh is built and the forms compiled before the clock starts.

    from timed_steps import timed_steps   # the scripts run from benchmarks/
    run = timed_steps(scene, comm); ...; run.problem.destroy()
"""

import cProfile
import time
from collections.abc import Callable
from dataclasses import dataclass

from mpi4py import MPI

from contactdamage.geometry import build_mesh
from contactdamage.problem import DamageProblem
from contactdamage.scene import Scene
from contactdamage.stepping import RunResult, Stepper, StepRecord


@dataclass
class TimedSteps:
    """A run's problem (in its last state; the caller destroys it), how the run ended, and
    the seconds of its load steps: wall time of the slowest rank, this process's CPU time."""

    problem: DamageProblem
    result: RunResult
    wall: float
    cpu: float


def timed_steps(scene: Scene, comm: MPI.Comm,
                on_step: Callable[[DamageProblem, StepRecord], None] | None = None,
                profile: cProfile.Profile | None = None) -> TimedSteps:
    """Build ``scene``'s problem and its stepper, then run the load steps on the clock (no
    progress lines; ``on_step`` sees the problem after each converged step; ``profile``
    records the load steps alone)."""
    problem = DamageProblem(scene, build_mesh(scene.geometry, comm, gdim=scene.dim))
    # The stepper's set-up (its solvers, the energy forms) is set-up too: off the clock.
    stepper = Stepper(problem, log=lambda line: None)
    comm.barrier()
    start, cpu = time.perf_counter(), time.process_time()
    if profile is not None:
        profile.enable()
    try:
        result = stepper.run((lambda record: None) if on_step is None else
                             (lambda record: on_step(problem, record)))
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    finally:
        if profile is not None:
            profile.disable()
        stepper.destroy()
    return TimedSteps(problem, result, comm.allreduce(wall, op=MPI.MAX), cpu)
