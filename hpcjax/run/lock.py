"""One writer per run folder: an OS lock (flock) on a lock file inside it, held for the whole
run by `train`, `sweep` and `reproduce`. The kernel releases it when the process ends, however
it ends (SIGKILL included), so a lock file left behind never blocks a `--resume`; the file holds
the PID of its last holder, to name it when a second process is refused.

The file is never removed: a process that opened it just before its removal could lock the
removed file while a third one locks a new one (two writers)."""
from __future__ import annotations

import fcntl
import os
from pathlib import Path

NAME = ".hpcjax.lock"


def is_lock_file(name: str) -> bool:
    """A lock file of this module (a folder holding only these and temporary files is empty)."""
    return name == NAME or name.startswith(NAME + ".")


class FolderLock:
    """The held lock of one folder; `release()` (or the process's end) lets the next writer in."""

    def __init__(self, folder, what: str = "run", name: str = NAME):
        self.folder = Path(folder)
        self.path = self.folder / name
        self.fd = None
        self.what = what

    def acquire(self) -> "FolderLock":
        """Take the lock (creating the folder and the file), or ValueError naming the process
        that holds it. Our PID is written only once the lock is ours. Held already: nothing."""
        if self.fd is not None:
            return self
        self.folder.mkdir(parents=True, exist_ok=True)
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as e:
            raise OSError(e.errno, e.strerror, str(self.path)) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise ValueError(f"{self.folder} is in use by another hpcjax process (PID {holder}, lock {self.path}): "
                             f"one {self.what} writes a folder at a time; wait for it to end or stop it") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)  # closing the last descriptor releases the flock
            self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
