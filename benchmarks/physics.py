"""Physics vs environment throughput: how much of a control step the env's own Python costs.

The rollout actor's budget is that everything except physics and the networks costs < 20 % of a control
step; this measures the env's share of that on one core, networks excluded.

Both figures use the same work: random actions (uniform in [-1, 1], drawn in advance), episodes from the
env's own start states, reset on a fall exactly as the env does.

* physics: one MjData of the env's prepared model, raw ``mj_step`` calls; only the calls are timed
  (ctrl writes, fall checks and resets happen outside the timed blocks). Also reported for 16 MjData
  stepped in turn (``*_multi_data``), the env's memory pattern, which costs a few % in cache misses.
* env: ``VecHumanoidEnv`` with 16 envs, everything of ``step`` timed (physics, features, task, resets,
  output copies). It is the Gymnasium vector env (``gymnasium.vector.VectorEnv``).

The Gymnasium API's cost, on the same work (``vector_*``, control steps per CPU second of the measuring
thread, which other processes' load does not change as it changes wall time; MuJoCo steps the batch in
the calling thread):

* raw batch: the engine alone (``HumanoidBatch.step``, then ``reset_envs`` of the finished envs), no
  outputs built; ``vector_api_over_raw_batch`` is the env's throughput over this one.
* sync single envs: ``gymnasium.make_vec(..., vectorization_mode="sync")``, Gymnasium's SyncVectorEnv of
  16 single ``HumanoidEnv`` (what a vector of single envs costs); ``vector_sync_over_batched`` is its
  throughput over the env's.

All are measured in alternating rounds so that load from other processes hits them alike.
"""
from __future__ import annotations

import time

import gymnasium
import mujoco
import numpy as np

from actors.batch import HumanoidBatch
from actors.env_config import EnvConfig
from actors.gym_registration import ENV_ID
from actors.vec_env import VecHumanoidEnv

NUM_ENVS = 16
ROUNDS = 4
_ACTION_POOL = 256  # pre-drawn action batches, cycled


def run_benchmark(seconds: float = 2.0, config: EnvConfig | None = None, num_envs: int = NUM_ENVS) -> dict[str, float]:
    """Flat dict of floats (see module docstring); ``seconds`` is the measuring time of each figure."""
    config = config if config is not None else EnvConfig()
    venv = VecHumanoidEnv(config, num_envs, seed=0)
    venv.reset()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, size=(_ACTION_POOL, num_envs, venv.action_size))
    physics = _RawPhysics(venv, rng)
    physics_n = _RawPhysics(venv, rng, num_datas=num_envs)
    raw_batch = HumanoidBatch(config, num_envs, seed=0)
    raw_batch.reset_envs(np.arange(num_envs))
    fields = {k: v for k, v in config.to_dict().items() if k != "motions"}
    sync = gymnasium.make_vec(ENV_ID, num_envs, vectorization_mode="sync", motion=list(config.motions), **fields)
    sync.reset(seed=0)
    sync_actions = actions.astype(np.float32)

    per_round = max(float(seconds), 0.05) / ROUNDS
    phys_steps = phys_time = phys_n_steps = phys_n_time = env_steps = env_time = 0.0
    env_physics = 0.0
    raw_cpu, api_cpu, sync_cpu = [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]  # (control steps, CPU seconds)
    for _ in range(ROUNDS):
        # The raw batch just before the env and the SyncVectorEnv just after: like with like.
        n, _, cpu = _timed_steps(lambda a: _raw_batch_step(raw_batch, a), actions, per_round)
        raw_cpu[0], raw_cpu[1] = raw_cpu[0] + n * num_envs, raw_cpu[1] + cpu
        before = venv.batch.physics_seconds
        n, t, cpu = _timed_steps(venv.step, actions, per_round)
        env_steps += n * num_envs
        env_time += t
        env_physics += venv.batch.physics_seconds - before
        api_cpu[0], api_cpu[1] = api_cpu[0] + n * num_envs, api_cpu[1] + cpu
        n, _, cpu = _timed_steps(sync.step, sync_actions, per_round / 2)
        sync_cpu[0], sync_cpu[1] = sync_cpu[0] + n * num_envs, sync_cpu[1] + cpu
        n, t = physics.run(per_round)
        phys_steps += n
        phys_time += t
        n, t = physics_n.run(per_round / 2)
        phys_n_steps += n
        phys_n_time += t

    mj_per_s = phys_steps / phys_time
    limit = mj_per_s / config.substeps
    mj_n_per_s = phys_n_steps / phys_n_time
    env_per_s = env_steps / env_time
    sync.close()
    totals = venv.totals()
    return {
        "physics_mj_steps_per_s": mj_per_s,
        "physics_control_steps_per_s_limit": limit,
        "env_control_steps_per_s": env_per_s,
        "env_overhead_fraction": 1.0 - env_per_s / limit,
        # The same raw loop over num_envs MjData in turn (the env's memory pattern: 16 datas do not fit in
        # L2 together), and the overhead measured against that: the part the env's Python adds.
        "physics_mj_steps_per_s_multi_data": mj_n_per_s,
        "env_overhead_fraction_vs_multi_data": 1.0 - env_per_s * config.substeps / mj_n_per_s,
        "env_num_envs": float(num_envs),
        "env_substeps": float(config.substeps),
        "env_physics_loop_fraction": env_physics / env_time,
        "env_mean_episode_length": totals["episode_steps"] / max(1, totals["episodes"]),
        "vector_raw_batch_control_steps_per_cpu_s": raw_cpu[0] / raw_cpu[1],
        "vector_api_control_steps_per_cpu_s": api_cpu[0] / api_cpu[1],
        "vector_api_over_raw_batch": (api_cpu[0] / api_cpu[1]) / (raw_cpu[0] / raw_cpu[1]),
        "vector_sync_single_envs_control_steps_per_cpu_s": sync_cpu[0] / sync_cpu[1],
        "vector_sync_over_batched": (sync_cpu[0] / sync_cpu[1]) / (api_cpu[0] / api_cpu[1]),
    }


def _raw_batch_step(batch: HumanoidBatch, actions: np.ndarray) -> None:
    """One step of the engine alone: the finished envs are reset as the vector env does, no outputs built."""
    _, terminated, truncated, _, _ = batch.step(actions)
    done = terminated | truncated
    if done.any():
        batch.reset_envs(np.flatnonzero(done))


def _timed_steps(step, actions: np.ndarray, seconds: float) -> tuple[int, float, float]:
    """(calls, wall seconds, CPU seconds of this thread) of ``step(actions[k])`` over the action pool, in
    blocks of 8, after about ``seconds`` of wall time."""
    k, clock, cpu_clock = 0, time.perf_counter, time.thread_time
    start, cpu_start = clock(), cpu_clock()
    while True:
        for _ in range(8):
            step(actions[k % _ACTION_POOL])
            k += 1
        elapsed = clock() - start
        if elapsed >= seconds:
            return k, elapsed, cpu_clock() - cpu_start


class _RawPhysics:
    """mj_step on ``num_datas`` MjData (round robin, ``substeps`` at a time, as the env does) under random
    PD targets, each restarting from the env's start states on a fall."""

    def __init__(self, venv: VecHumanoidEnv, rng: np.random.Generator, num_datas: int = 1):
        b = venv.batch
        self.model, self.batch, self.rng = b.model, b, rng
        self.datas = [mujoco.MjData(self.model) for _ in range(num_datas)]
        self.targets = b.actions.targets(rng.uniform(-1.0, 1.0, size=(_ACTION_POOL, b.action_size)))
        self.actuators = b.actions.actuator_ids
        self.k = 0
        for d in self.datas:
            self._restart(d)

    def _restart(self, d: mujoco.MjData) -> None:
        st = self.batch.starts
        u = self.rng.random(3)
        if u[2] < self.batch.config.default_pose_share:
            e = st.default_entry
        else:
            _, e = st.choose(u[0], u[1])
        mujoco.mj_resetData(self.model, d)
        d.qpos[:] = st.qpos[e]
        d.qvel[:] = st.qvel[e]
        mujoco.mj_forward(self.model, d)

    def _fallen(self, d: mujoco.MjData) -> bool:
        if d.qpos[2] < self.batch.config.fall_height:
            return True
        return self.batch.floor_contacts.of_data(d)

    def run(self, seconds: float) -> tuple[float, float]:
        """(mj_steps, seconds spent inside mj_step) after about ``seconds`` of work."""
        m, substeps = self.model, self.batch.substeps
        step, clock = mujoco.mj_step, time.perf_counter
        timed = 0.0
        steps = 0
        start = clock()
        while clock() - start < seconds:
            for d in self.datas:
                d.ctrl[self.actuators] = self.targets[self.k % _ACTION_POOL]
                self.k += 1
                t0 = clock()
                for _ in range(substeps):
                    step(m, d)
                timed += clock() - t0
                steps += substeps
                if self._fallen(d):
                    self._restart(d)
        return float(steps), timed


class PhysicsReplay:
    """Raw ``mj_step`` of ``model`` from recorded states (rows of ``mj_getState(mjSTATE_INTEGRATION)``:
    state, controls and solver warm start), ``substeps`` steps from each, over ``num_datas`` MjData in
    turn (the env's memory pattern). Only the ``mj_step`` calls are timed. Resumable: each ``run``
    continues with the next recorded state, so short runs interleaved with other measurements cycle
    through the states."""

    def __init__(self, model: mujoco.MjModel, states: np.ndarray, substeps: int, num_datas: int = NUM_ENVS):
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        size = mujoco.mj_stateSize(model, spec)
        if states.ndim != 2 or states.shape[0] == 0 or states.shape[1] != size:
            raise ValueError(f"states must be (n > 0, {size}), got {states.shape}")
        self.model, self.states, self.substeps, self.spec = model, states, int(substeps), spec
        self.datas = [mujoco.MjData(model) for _ in range(num_datas)]
        self.k = 0

    def run(self, seconds: float) -> tuple[int, float]:
        """(mj_steps, seconds inside mj_step) after about ``seconds`` of timed stepping."""
        m, states, substeps, spec = self.model, self.states, self.substeps, self.spec
        step, set_state, clock = mujoco.mj_step, mujoco.mj_setState, time.perf_counter
        timed, steps = 0.0, 0
        while timed < seconds:
            for d in self.datas:
                set_state(m, d, states[self.k % states.shape[0]], spec)
                self.k += 1
                t0 = clock()
                step(m, d, substeps)  # MuJoCo's own loop: the fastest way to take them
                timed += clock() - t0
                steps += substeps
        return steps, timed


if __name__ == "__main__":
    for key, value in run_benchmark().items():
        print(f"{key:<40} {value:12.4g}")
