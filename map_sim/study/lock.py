"""One process at a time in a training directory, so that a study's training can be split
across processes on one machine by starting the same command twice.

A chain's work directory is held for as long as its recipe runs; a second process asking for
it is refused at once (``WorkdirBusy``, naming the holder's pid) and the study's train phase
moves on to the next chain. A collection shared by all chains (the study's expert data) is
waited for instead: the second process then finds it finished and keeps it.

The locks are ``flock`` locks on a ``.lock`` file in the directory: the kernel drops them
when the holder exits however it ends, so a killed run never leaves a directory locked. They
hold between processes of one machine (not reliably over a network file system)."""

from __future__ import annotations

import fcntl
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

LOCK = ".lock"


class WorkdirBusy(RuntimeError):
    """Another process holds the directory."""

    def __init__(self, workdir: Path, holder: str) -> None:
        super().__init__(f"{workdir}: being trained by another process (pid {holder or 'unknown'}); "
                         f"wait for it, or train another directory")
        self.workdir = workdir


@contextmanager
def held(directory: Path, wait: bool = False) -> Iterator[None]:
    """Hold ``directory`` (created if missing) for the block. Without ``wait`` a directory
    another process holds raises WorkdirBusy; with it, the block starts once that one ends."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / LOCK, "a+") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            f.seek(0)
            raise WorkdirBusy(directory, f.read().strip()) from None
        try:
            f.seek(0)
            f.truncate()
            f.write(str(os.getpid()))
            f.flush()
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def held_by(directory: Path) -> str | None:
    """The pid (as the lock file has it) of the process holding ``directory`` now; None where
    none does (or the directory was never held). Takes and drops the lock to find out, so it
    never waits (a train phase asking for the directory in that instant moves past it, as it
    would past any holder, and trains it on its next run)."""
    lock = Path(directory) / LOCK
    if not lock.exists():
        return None
    with open(lock) as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return f.read().strip() or "unknown"
        fcntl.flock(f, fcntl.LOCK_UN)
    return None
