"""Shared fixtures: the same suite runs serially and under ``mpirun -n 2``."""

import gc
import os
import shutil
import tempfile
from pathlib import Path

import pytest

from mpi4py import MPI

# The environment of a run started as a subprocess: Open MPI as root (the project's
# containers), more ranks than cores (Open MPI 4, Debian 12; Open MPI 5's PRRTE, Debian 13),
# and matplotlib without a display.
SUBPROCESS_ENV = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
                      OMPI_MCA_rmaps_base_oversubscribe="1",
                      PRTE_MCA_rmaps_default_mapping_policy=":oversubscribe", MPLBACKEND="Agg")


def pytest_collection_modifyitems(config, items):
    if MPI.COMM_WORLD.size > 1:
        skip = pytest.mark.skip(reason="serial-only test")
        for item in items:
            if "serial" in item.keywords:
                item.add_marker(skip)


@pytest.fixture(autouse=True)
def collective_cleanup():
    """PETSc objects are destroyed collectively: collect and synchronise after each test."""
    yield
    gc.collect()
    MPI.COMM_WORLD.barrier()


@pytest.fixture
def shared_tmp():
    """A temporary folder that every rank sees under the same name (rank 0 creates it)."""
    comm = MPI.COMM_WORLD
    path = tempfile.mkdtemp(prefix="cd-test-") if comm.rank == 0 else None
    path = Path(comm.bcast(path, root=0))
    yield path
    comm.barrier()
    if comm.rank == 0:
        shutil.rmtree(path, ignore_errors=True)


def stderr_once(capsys) -> str:
    """What a command printed on stderr, as rank 0 printed it, on every rank.

    Collective. An error is printed once, by rank 0: fails (on every rank, so that no rank
    is left waiting in a collective) if another rank printed anything.
    """
    comm = MPI.COMM_WORLD
    err = capsys.readouterr().err
    quiet = comm.allreduce(comm.rank == 0 or err == "", op=MPI.LAND)
    text = comm.bcast(err, root=0)
    assert quiet, f"rank {comm.rank} printed {err!r} beside rank 0's {text!r}"
    return text
