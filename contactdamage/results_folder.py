"""The results folder of a run: checked, locked for the run, cleared of an earlier run's files.

Rank 0 does the file system work and broadcasts the verdict, so that every rank raises the
same error (none is left waiting at a barrier) and the command line exits with the same code
on every rank.
"""

from __future__ import annotations

import fcntl
import os
import shutil
from pathlib import Path

from mpi4py import MPI

from contactdamage.scene import SceneError

CHECKPOINTS = "checkpoint"  # a folder: contactdamage.checkpoint
FIELDS = "fields"  # a folder: the .h5 files of fields.xdmf (contactdamage.xdmf)
# Every file a run writes, in the order an earlier run's are removed: the summary first, so
# that a run stopped while clearing never leaves an old summary next to new fields.
OUTPUTS = ("summary.json", ".summary.json.partial", CHECKPOINTS, "fields.xdmf",
           "fields.xdmf.tmp", FIELDS, "fields.h5", "history.csv", "scene.toml",
           "contact_nodes.csv", "profile.csv", "force_displacement.png", "damage.png")
# What a run that continues from a checkpoint removes: the summary of the run that ended.
SUMMARIES = OUTPUTS[:2]
# Held (flock) by rank 0 for the whole run; holds that rank's pid. Never removed: unlinking
# a lock file lets two runs lock two different files of the same name.
LOCK_NAME = ".contactdamage.lock"


class ResultsFolder:
    """A claimed results folder; release it (or leave the ``with`` block) after the run.

    Use :meth:`claim` (before meshing), then :meth:`prepare` (once the run is sure to start).
    A run that stops in between (a scene error only the mesh shows) has created nothing and
    removed nothing.
    """

    def __init__(self, path: Path, comm: MPI.Comm, lock_fd: int | None):
        self.path = path
        self.comm = comm
        self._lock_fd = lock_fd

    @classmethod
    def claim(cls, path: str | Path, comm: MPI.Comm = MPI.COMM_WORLD) -> ResultsFolder:
        """Check ``path`` and, if it exists, lock it (collective; creates nothing else).

        Raises:
            SceneError: (key ``--out``, on every rank) the path is a file or below one, is
                not writable, or another live run holds its lock.
        """
        path = Path(path)
        fd, error = _check(path) if comm.rank == 0 else (None, None)
        _raise_on_every_rank(comm, error)
        return cls(path, comm, fd)

    def prepare(self, clear: bool = True) -> None:
        """Create the folder, lock it if :meth:`claim` could not (it did not exist), and
        remove an earlier run's outputs, ``summary.json`` first (collective). A run that
        continues from a checkpoint (``clear=False``) removes only the ended run's summary.

        Raises:
            SceneError: (key ``--out``, on every rank) as :meth:`claim`, or an earlier
                output cannot be removed.
        """
        error = None
        if self.comm.rank == 0:
            error = _create(self.path)
            if error is None and self._lock_fd is None:
                self._lock_fd, error = _check(self.path)
            if error is None:
                error = _remove_outputs(self.path, OUTPUTS if clear else SUMMARIES)
        _raise_on_every_rank(self.comm, error)

    def release(self) -> None:
        """Unlock the folder (closing the lock file releases the flock)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> ResultsFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _raise_on_every_rank(comm: MPI.Comm, error: str | None) -> None:
    """Rank 0's verdict on every rank: no rank goes on (to a barrier) while others stop."""
    error = comm.bcast(error, root=0)
    if error is not None:
        raise SceneError("--out", error)


def _check(path: Path) -> tuple[int | None, str | None]:
    """Rank 0: (lock file descriptor or None if ``path`` does not exist yet, error or None)."""
    existing = next((p for p in (path, *path.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        if existing == path:
            return None, f"{path} is a file, not a folder"
        return None, f"{path} is below the file {existing}"
    if existing is not None and not os.access(existing, os.W_OK | os.X_OK):
        return None, f"{path} is not writable" + ("" if existing == path
                                                  else f" ({existing} is not)")
    if existing != path:
        return None, None  # nothing to lock yet: no other run writes a missing folder
    try:
        fd = os.open(path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        return None, f"{path} is not writable ({err.strerror})"
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        pid = os.pread(fd, 32, 0).decode(errors="replace").strip() or "unknown"
        os.close(fd)
        return None, f"{path} is being written by another run (pid {pid})"
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    return fd, None


def _create(path: Path) -> str | None:
    """Rank 0: create the folder; the error or None."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return f"{path} cannot be created ({err.strerror})"
    return None


def _remove_outputs(path: Path, names: tuple[str, ...]) -> str | None:
    """Rank 0: remove the files ``names`` (of :data:`OUTPUTS`, only those; the checkpoint
    and fields folders whole; ``fields.h5`` is the fields of a run of an earlier version);
    the error or None."""
    for name in names:
        target = path / name
        try:
            if name in (CHECKPOINTS, FIELDS) and target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            else:
                target.unlink(missing_ok=True)
        except OSError as err:
            return f"cannot remove the earlier run's {path / name} ({err.strerror})"
    return None
