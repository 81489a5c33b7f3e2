"""Throughput of the motions package: demonstration AMP observations per second against bare mj_forward.

Called by the project's CLI (``phased-amp bench`` / ``phased-amp motions``), which does the printing.
Single thread, numpy and MuJoCo only.
"""
from __future__ import annotations

import time

import mujoco
import numpy as np

from motions.clip import CLIP_NAMES
from motions.library import MotionLibrary
from motions.model import load_model

#: Required demo throughput (stacked observations per second, one core).
TARGET_AMP_OBS_PER_S = 50_000.0
BATCH = 4096


def run_benchmark(seconds: float = 2.0) -> dict[str, float]:
    """Time MotionLibrary.sample_amp_demos (batches of 4096) and mj_forward for ``seconds`` each."""
    model = load_model()
    t0 = time.perf_counter()
    library = MotionLibrary(list(CLIP_NAMES), model=model)
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    library.sample_amp_demos(rng, BATCH)  # warm-up

    count, start = 0, time.perf_counter()
    while True:
        library.sample_amp_demos(rng, BATCH)
        count += BATCH
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            break
    amp_per_s = count / elapsed

    data = mujoco.MjData(model)
    data.qpos[:], data.qvel[:] = library.state(0, 0.0)
    steps, start = 0, time.perf_counter()
    while True:
        for _ in range(100):
            mujoco.mj_forward(model, data)
        steps += 100
        elapsed = time.perf_counter() - start
        if elapsed >= seconds:
            break
    forward_per_s = steps / elapsed

    return {
        "motions_amp_obs_per_s": float(amp_per_s),
        "motions_mj_forward_per_s": float(forward_per_s),
        "motions_amp_obs_per_mj_forward": float(amp_per_s / forward_per_s),
        "motions_target_amp_obs_per_s": TARGET_AMP_OBS_PER_S,
        "motions_library_build_s": float(build_s),
        "motions_grid_points": float(library.grid_points),
    }

