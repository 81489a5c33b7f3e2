"""TensorBoard event files of a run's metrics, written with torch's SummaryWriter: every numeric
``metrics.jsonl`` field as a scalar of the same name at its learner step, live or for an existing run."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

from balancer.core import PHASES
from learner.app.config import ConfigError
from learner.app.monitoring import finite_number
from learner.app.plots import read_metrics_records

#: The folder of a run folder that ``train`` writes its event files into.
TENSORBOARD_DIR = "tensorboard"
#: The files an existing run's per-step records are read from, the first one found.
RECORD_FILES = ("metrics.jsonl", "metrics.jsonl.gz", "curves.csv")


def scalars(record: dict[str, Any]) -> dict[str, float]:
    """The scalars of one ``metrics.jsonl`` record: each finite number under its own key, ``phase`` as its
    index in ``balancer.core.PHASES``; ``step`` is the x axis, and nulls and other values are left out."""
    out = {}
    for key, value in record.items():
        if key == "step":
            continue
        if key == "phase":
            if value in PHASES:
                out[key] = float(PHASES.index(value))
        elif finite_number(value) is not None:
            out[key] = float(value)
    return out


def check_event_folder(folder: Path) -> None:
    """ConfigError unless ``folder`` is a folder or can be made one."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{folder}: exists and is not a folder (TensorBoard's event files go there; "
                          f"--no-tensorboard trains without them)")


class TensorBoardLog:
    """Event files in ``log_dir``: each step's record as one event holding a scalar per numeric field (what
    ``add_scalar`` writes, one event per step instead of one per scalar), flushed per step.

    Events of steps ``>= first_step`` that an earlier attempt wrote (a resumed run's steps after its
    checkpoint, which ``metrics.jsonl`` forgets too) are purged by SummaryWriter's ``purge_step``.
    """

    def __init__(self, log_dir: Path, first_step: int = 0):
        # A 2 s import, made only where events are written.
        from tensorboard.compat.proto.summary_pb2 import Summary
        from torch.utils.tensorboard import SummaryWriter
        from torch.utils.tensorboard.summary import scalar

        self._summary, self._scalar = Summary, scalar
        self.log_dir = Path(log_dir)
        check_event_folder(self.log_dir)
        try:
            self._writer = SummaryWriter(str(self.log_dir), purge_step=first_step)
        except OSError as exc:
            raise ConfigError(f"{self.log_dir}: cannot write TensorBoard's event files there: "
                              f"{exc.strerror or exc}") from None

    def write(self, record: dict[str, Any], walltime: float | None = None, flush: bool = True) -> None:
        values = [v for tag, x in scalars(record).items() for v in self._scalar(tag, x).value]
        self._writer.file_writer.add_summary(self._summary(value=values), int(record["step"]), walltime)
        if flush:
            self._writer.flush()

    def close(self) -> None:
        self._writer.close()


def read_run_records(run_dir: Path) -> tuple[Path, list[dict[str, Any]]]:
    """The per-step records of an existing run folder and the file they came from (RECORD_FILES; a torn
    line is skipped); ConfigError if it has none of them."""
    run_dir = Path(run_dir)
    for name in RECORD_FILES:
        path = run_dir / name
        if not path.is_file():
            continue
        try:
            if name == "curves.csv":
                from learner.app.experiments.run_task import read_curves

                records = read_curves(path)
            else:
                records = read_metrics_records(path)
        except (OSError, EOFError, UnicodeDecodeError, ValueError) as exc:
            raise ConfigError(f"{path}: cannot read it: {exc}") from None
        return path, [r for r in records if finite_number(r.get("step")) is not None]
    raise ConfigError(f"{run_dir}: has none of {', '.join(RECORD_FILES)} (not a run folder?)")


def export_tensorboard(runs: Sequence[Path], out: Path) -> list[tuple[Path, Path, int]]:
    """Event files for existing run folders: ``out/<run folder's name>/`` each, with wall times rebuilt
    from ``iteration_seconds`` (ending at the records file's modification time). Every run is read and
    every target checked before anything is written. Returns (records file, event folder, steps) per run."""
    out = Path(out)
    names = [Path(run).resolve().name for run in runs]
    seen = {}
    for run, name in zip(runs, names):
        if name in seen:
            raise ConfigError(f"--run {seen[name]} and {run}: both are named {name!r}; export them with "
                              f"different --out folders")
        seen[name] = run
    loaded = [read_run_records(Path(run)) for run in runs]
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a folder")
    targets = [out / name for name in names]
    for target in targets:
        if target.exists() and not target.is_dir():
            raise ConfigError(f"--out {out}: {target} exists and is not a folder")
        if target.is_dir() and any(target.iterdir()):
            raise ConfigError(f"--out {out}: {target} already holds files; remove it or choose another --out")
    written = []
    for (source, records), target in zip(loaded, targets):
        seconds = [finite_number(r.get("iteration_seconds")) or 0.0 for r in records]
        walltime = source.stat().st_mtime - sum(seconds)
        log = TensorBoardLog(target)
        try:
            for record, dt in zip(records, seconds):
                walltime += dt
                log.write(record, walltime=walltime, flush=False)
        finally:
            log.close()
        written.append((source, target, len(records)))
    return written
