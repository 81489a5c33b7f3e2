"""Checks of the command line's arguments that run before anything starts or is written: each failure is a
ConfigError whose message is the one line the user sees (exit status 2)."""
from __future__ import annotations

import errno
import math
import socket
import tempfile
from pathlib import Path

from learner.app.config import MAX_SEED, ConfigError, RunConfig, TrainConfig


def check_seed(seed: int, flag: str = "--seed") -> None:
    if not 0 <= seed <= MAX_SEED:
        raise ConfigError(f"{flag} {seed}: expected an integer 0 .. {MAX_SEED}")


def check_count(value: int, flag: str) -> None:
    if value < 1:
        raise ConfigError(f"{flag} {value}: expected an integer >= 1")


def check_seconds(seconds: float, flag: str = "--seconds") -> None:
    if not (math.isfinite(seconds) and seconds > 0):
        raise ConfigError(f"{flag} {seconds}: expected a finite number of seconds > 0")


def check_writable_folder(folder: Path, flag: str = "--out") -> None:
    """``folder`` is a folder, or can be created, and files can be written in it."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{flag} {folder}: exists and is not a folder")
    base = _nearest_existing(folder)
    if not base.is_dir():
        raise ConfigError(f"{flag} {folder}: {base} is not a folder")
    _probe_write(base, f"{flag} {folder}")


def check_writable_file(path: Path | None, flag: str = "--out") -> None:
    """``path`` (None: nothing to check) is not a folder and its folder exists and takes new files."""
    if path is None:
        return
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{flag} {path}: is a folder, expected a file name")
    if not path.parent.is_dir():
        problem = "is not a folder" if path.parent.exists() else "does not exist"
        raise ConfigError(f"{flag} {path}: {path.parent} {problem}")
    _probe_write(path.parent, f"{flag} {path}")


def check_metrics_ports(run: RunConfig) -> None:
    """The learner's metrics port and the balancer's are free on 127.0.0.1 (0: any free ports, nothing to
    check)."""
    port = run.metrics_port
    if not port:
        return
    for p, whose in ((port, "the learner's"), (run.balancer_metrics_port, "the balancer's")):
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            # As the metrics servers bind (SO_REUSEADDR), so a port in TIME_WAIT counts as free.
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", p))
            except OSError as exc:
                raise ConfigError(f"--metrics-port {port}: port {p} ({whose} metrics) on 127.0.0.1 is not "
                                  f"free: {exc.strerror}") from None


def check_motions_load(config: TrainConfig) -> None:
    """Every motion of ``config.env.motions`` (clip, dataset) resolves, and each of its clips loads and
    passes the clip checks."""
    from motions import MotionError, load_motions

    try:
        load_motions(config.env.motions)
    except MotionError as exc:
        raise ConfigError(f"env.motions: {exc}") from None


def check_train_start(config: TrainConfig, run_dir: Path) -> None:
    """What a training run needs before Ray starts and before its folder is written."""
    check_writable_folder(run_dir)
    check_metrics_ports(config.run)
    check_motions_load(config)


def check_eval_args(episodes: int, seed: int, out: Path) -> None:
    check_count(episodes, "--episodes")
    check_seed(seed)
    check_writable_file(out)


def check_render_args(seed: int, out: Path) -> None:
    check_seed(seed)
    check_writable_file(out)


def write_error_line(exc: OSError, where: Path) -> str:
    """One line for a failed write while a command runs (``where``: what it was writing into)."""
    target = exc.filename or where
    if exc.errno == errno.ENOSPC:
        return f"no space left on device: {target} (files already there were not replaced)"
    return f"cannot write {target}: {exc.strerror or exc}"


def _nearest_existing(path: Path) -> Path:
    path = path.absolute()
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _probe_write(folder: Path, what: str) -> None:
    # An unnamed temporary file (O_TMPFILE where the file system has it): nothing is left behind. A real
    # write, not os.access, because root passes the permission bits but not a read-only mount.
    try:
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as exc:
        raise ConfigError(f"{what}: cannot write in {folder}: {exc.strerror or exc}") from None
