"""The lock a process holds on a run folder while it trains there (``DIR/.lock``, an advisory ``flock``
naming its pid): one writer per folder; the kernel drops it when the process ends, however it ends."""
from __future__ import annotations

import fcntl
import os
import socket
import threading
import time
from pathlib import Path
from typing import IO

from learner.app.config import ConfigError

LOCK_FILE = ".lock"
#: How long taking the lock retries while another process only looks at it (``check_run_folder_free``).
_LOOK_SECONDS = 0.5

_held: dict[Path, list] = {}  # resolved folder -> [open lock file, holds] of this process
_held_guard = threading.Lock()


class RunFolderBusy(ConfigError):
    """Another process holds the run folder's lock; the message names its pid and host."""


class RunFolderLock:
    """One hold of a run folder's lock (``lock_run_folder``); ``release`` (or leaving the ``with``) ends it."""

    def __init__(self, key: Path):
        self._key, self._released = key, False

    def release(self) -> None:
        with _held_guard:
            if self._released:
                return
            self._released = True
            entry = _held[self._key]
            entry[1] -= 1
            if entry[1] == 0:
                del _held[self._key]
                entry[0].truncate(0)
                entry[0].close()  # drops the flock

    def __enter__(self) -> RunFolderLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lock_run_folder(run_dir: Path) -> RunFolderLock:
    """Hold ``run_dir``'s lock (creating the folder and ``.lock``) until the returned hold is released. A
    process that holds it already holds it once more: the training run and its Trainer nest. RunFolderBusy
    if another process holds it."""
    run_dir = Path(run_dir)
    key = run_dir.resolve()
    with _held_guard:
        if key in _held:
            _held[key][1] += 1
            return RunFolderLock(key)
        run_dir.mkdir(parents=True, exist_ok=True)
        path = run_dir / LOCK_FILE
        deadline = time.monotonic() + _LOOK_SECONDS
        while True:
            f = os.fdopen(os.open(path, os.O_RDWR | os.O_CREAT, 0o644), "r+b", buffering=0)
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                holder = f.read().decode(errors="replace")
                f.close()
                if time.monotonic() >= deadline:
                    raise RunFolderBusy(_busy_message(run_dir, holder)) from None
                time.sleep(0.05)
        f.truncate(0)
        f.write(f"{os.getpid()} {socket.gethostname()}\n".encode())
        _held[key] = [f, 1]
        return RunFolderLock(key)


def check_run_folder_free(run_dir: Path) -> None:
    """RunFolderBusy if another process holds ``run_dir``'s lock; creates and writes nothing."""
    run_dir = Path(run_dir)
    with _held_guard:
        if run_dir.resolve() in _held:
            return
    try:
        f: IO[bytes] = open(run_dir / LOCK_FILE, "rb")
    except OSError:  # no lock file: no run has trained here; an unreadable one is for lock_run_folder to meet
        return
    with f:
        try:
            fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)  # released as the file closes
        except BlockingIOError:
            raise RunFolderBusy(_busy_message(run_dir, f.read().decode(errors="replace"))) from None


def _busy_message(run_dir: Path, holder: str) -> str:
    pid, _, host = holder.strip().partition(" ")
    who = f"pid {pid} on {host}" if pid.isdigit() else "another process"
    return (f"{run_dir}: a training run is writing this folder ({who} holds {run_dir / LOCK_FILE}); "
            f"wait for it to end or stop it, or choose another folder")
