"""The results folder of a run: checked, locked for the run, cleared of an earlier run's files.

Rank 0 does the file system work and broadcasts the verdict, so that every rank raises the
same error (none is left waiting at a barrier) and the command line exits with the same code
on every rank.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

from mpi4py import MPI

from contactdamage.scene import SceneError

# Every file a run writes, in the order an earlier run's are removed: the summary first, so
# that a run stopped while clearing never leaves an old summary next to new fields.
OUTPUTS = ("summary.json", "fields.xdmf", "fields.xdmf.tmp", "fields.h5", "history.csv",
           "scene.toml", "contact_nodes.csv", "profile.csv", "force_displacement.png",
           "damage.png")
# Held (flock) by rank 0 for the whole run; holds that rank's pid. Never removed: unlinking
# a lock file lets two runs lock two different files of the same name.
LOCK_NAME = ".contactdamage.lock"


class ResultsFolder:
    """A claimed results folder; release it (or leave the ``with`` block) after the run.

    Use :meth:`claim` to make one.
    """

    def __init__(self, path: Path, lock_fd: int | None):
        self.path = path
        self._lock_fd = lock_fd

    @classmethod
    def claim(cls, path: str | Path, comm: MPI.Comm = MPI.COMM_WORLD) -> ResultsFolder:
        """Check ``path``, create it, lock it and remove an earlier run's outputs (collective).

        Raises:
            SceneError: (key ``--out``, on every rank) the path is a file or below one,
                cannot be created or written, or another live run holds its lock.
        """
        path = Path(path)
        fd, error = _claim(path) if comm.rank == 0 else (None, None)
        error = comm.bcast(error, root=0)
        if error is not None:
            raise SceneError("--out", error)
        return cls(path, fd)

    def release(self) -> None:
        """Unlock the folder (closing the lock file releases the flock)."""
        if self._lock_fd is not None:
            os.close(self._lock_fd)
            self._lock_fd = None

    def __enter__(self) -> ResultsFolder:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def _claim(path: Path) -> tuple[int | None, str | None]:
    """Rank 0's part of :meth:`ResultsFolder.claim`: (lock file descriptor, error or None)."""
    existing = next((p for p in (path, *path.parents) if p.exists()), None)
    if existing is not None and not existing.is_dir():
        if existing == path:
            return None, f"{path} is a file, not a folder"
        return None, f"{path} is below the file {existing}"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        return None, f"{path} cannot be created ({err.strerror})"
    if not os.access(path, os.W_OK | os.X_OK):
        return None, f"{path} is not writable"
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
    try:
        for name in OUTPUTS:
            (path / name).unlink(missing_ok=True)
    except OSError as err:
        os.close(fd)
        return None, f"{path}: cannot remove the earlier run's {name} ({err.strerror})"
    return fd, None
