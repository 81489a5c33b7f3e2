"""Benchmark of the TensorBoard event files: one learner step's scalars written and flushed, against the
learner step itself (the default preset's Trainer), measured side by side in one run on this machine."""
from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Callable

from learner.app.config import preset_config
from learner.app.monitoring import read_metrics
from learner.app.tensorboard_log import TensorBoardLog, scalars

#: Learner steps of the probe run; its first step (warm-up) is left out of the step time.
PROBE_STEPS = 5


def _per_step(write: Callable[[dict], None], records: list[dict], seconds: float) -> float:
    """Median seconds of ``write`` over the records written again and again (steps counting on)."""
    times, step, begin = [], 0, time.perf_counter()
    while time.perf_counter() - begin < seconds or len(times) < 20:
        record = {**records[step % len(records)], "step": step}
        t0 = time.perf_counter()
        write(record)
        times.append(time.perf_counter() - t0)
        step += 1
    return statistics.median(times)


def run_benchmark(seconds: float = 2.0) -> dict[str, float]:
    """Flat dict of floats:

    - ``tensorboard_learner_step_seconds``: median wall time of a learner step (sampling and update;
      ``iteration_seconds`` of a default-preset run with the event files off, steps after the first);
    - ``tensorboard_scalars_per_step``: scalars of one of that run's records;
    - ``tensorboard_write_seconds_per_step``: median time of ``TensorBoardLog.write`` (what ``train`` does
      per step: one event of all the step's scalars, flushed), and
      ``tensorboard_write_over_learner_step`` = write / learner step;
    - ``tensorboard_add_scalar_seconds_per_step``: the same scalars through ``SummaryWriter.add_scalar``
      one by one (its defaults), flushed, and ``tensorboard_add_scalar_over_learner_step``;
    - ``tensorboard_start_seconds``: once per run: importing ``torch.utils.tensorboard`` and opening the writer.
    """
    from learner.app.trainer import Trainer

    with tempfile.TemporaryDirectory() as tmp:
        run_dir = Path(tmp) / "run"
        cfg = preset_config("default", iterations=PROBE_STEPS, out=str(run_dir), tensorboard=False)
        trainer = Trainer(cfg, run_dir, quiet=True)
        try:
            trainer.train()
        finally:
            trainer.close()
        records = read_metrics(run_dir / "metrics.jsonl")
        step_seconds = statistics.median(r["iteration_seconds"] for r in records[1:])

        start = time.perf_counter()
        log = TensorBoardLog(Path(tmp) / "tensorboard")
        start_seconds = time.perf_counter() - start
        try:
            write_seconds = _per_step(log.write, records, seconds)
        finally:
            log.close()

        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(Path(tmp) / "add_scalar"))

        def add_scalars(record: dict) -> None:
            for tag, value in scalars(record).items():
                writer.add_scalar(tag, value, record["step"])
            writer.flush()

        try:
            add_scalar_seconds = _per_step(add_scalars, records, seconds)
        finally:
            writer.close()
    return {
        "tensorboard_learner_step_seconds": step_seconds,
        "tensorboard_scalars_per_step": float(len(scalars(records[-1]))),
        "tensorboard_write_seconds_per_step": write_seconds,
        "tensorboard_write_over_learner_step": write_seconds / step_seconds,
        "tensorboard_add_scalar_seconds_per_step": add_scalar_seconds,
        "tensorboard_add_scalar_over_learner_step": add_scalar_seconds / step_seconds,
        "tensorboard_start_seconds": start_seconds,
    }
