"""The training driver: one learner process, K rollout actors and the balancer service on Ray, one run folder."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import ray
import torch

from actors.batch import motion_library
from actors.env import HumanoidEnv
from actors.ray_setup import start_ray
from actors.rollout import RolloutActor
from balancer.client import BalancerClient
from learner.amp_ppo import AMPPPO
from learner.app.checkpoint import CheckpointError, save_checkpoint, to_numpy_tree, to_torch_tree
from learner.app.config import ConfigError, TrainConfig
from learner.app.files import write_atomic
from learner.app.monitoring import RunMetrics
from learner.app.run_folder import drop_metrics_from, open_run_folder, write_endpoints
from nets.networks import ActorCritic, Discriminator
from protocol.messages import make_codec
from protocol.records import ReportAck, Weights


class Trainer:
    """Builds the system for one run folder and runs learner steps.

    Learner step ``s``: ``weights = balancer.step(s)``; the algorithm's current version is broadcast
    (one ``ray.put``); every actor samples a batch with it and reports the batch's raw reward
    magnitudes to the balancer; once the balancer has applied the reports, ``algorithm.update``
    trains on the batches with exactly ``weights``; metrics are logged, and a checkpoint is written
    every ``checkpoint_every`` steps. With ``overlap`` on, the actors already sample step ``s + 1``
    with the pre-update policy while the learner updates (policy lag 1, recorded as ``policy_lag``).
    """

    def __init__(self, config: TrainConfig, run_dir: Path, resume: bool = False, quiet: bool = False):
        self.config = config.validate()
        self.run_dir = Path(run_dir)
        self.quiet = quiet
        rc, net = config.run, config.network
        torch.set_num_threads(rc.learner_threads)
        torch.manual_seed(rc.seed)
        self.codec = make_codec()
        resume_state = open_run_folder(self.run_dir, config, resume)
        self._owns_ray = start_ray(rc.address, num_cpus=max(2, rc.actors), log_to_driver=True)
        namespace = ray.get_runtime_context().namespace

        # Sizes come from the model and clip, as the actors will build them.
        library = motion_library(config.env)
        env = HumanoidEnv(config.env, library=library)
        actor_critic = ActorCritic(env.observation_size, env.action_size, net.policy_hidden, net.activation,
                                   net.init_log_std, learn_std=net.learn_std)
        discriminator = Discriminator(env.amp_obs_size, net.disc_hidden, net.activation)
        self.algorithm = AMPPPO(actor_critic, discriminator, config.ppo, config.amp, library.sample_amp_demos,
                                rc.seed)
        self.step, self.env_steps = 0, 0

        name = f"phased-amp-balancer-{os.getpid()}-{id(self)}"
        self.balancer = BalancerClient(
            config.balancer, name, namespace, state=resume_state["balancer"] if resume_state else None,
            metrics_port=None if rc.metrics_port is None else (0 if rc.metrics_port == 0 else rc.metrics_port + 1),
            on_restart=self._balancer_restarted)
        self.actors = [
            RolloutActor.options(name=f"{name}-actor-{i}", namespace=namespace).remote(
                actor_id=f"actor-{i}", env_config=config.env.to_dict(), num_envs=rc.envs_per_actor,
                horizon=rc.horizon, seed=rc.seed * 1000 + i, policy_hidden=net.policy_hidden,
                disc_hidden=net.disc_hidden, activation=net.activation, init_log_std=net.init_log_std,
                balancer_name=name, balancer_namespace=namespace)
            for i in range(rc.actors)]
        if resume_state is not None:
            self._restore(resume_state)

        drop_metrics_from(self.run_dir / "metrics.jsonl", self.step)
        try:
            self.metrics = RunMetrics(self.run_dir / "metrics.jsonl", metrics_port=rc.metrics_port)
        except OSError as exc:
            raise ConfigError(f"run.metrics_port = {rc.metrics_port}: cannot serve metrics there ({exc})") from exc
        self._write_endpoints()

    def _write_endpoints(self) -> None:
        self.endpoints = {"learner_metrics": self.metrics.address, "balancer_metrics": self.balancer.metrics_address()}
        write_endpoints(self.run_dir, self.endpoints)

    def _balancer_restarted(self) -> None:
        ray.get([a.reset_balancer.remote() for a in self.actors])
        self._write_endpoints()

    def _broadcast(self, weights: Weights) -> ray.ObjectRef:
        return ray.put(self.algorithm.broadcast(weights.version, self.codec))

    def _submit(self, broadcast_ref) -> list:
        return [actor.sample.remote(broadcast_ref) for actor in self.actors]

    def _collect(self, pending: list) -> tuple[list[dict], ReportAck]:
        """The decoded batches and, once the balancer has applied their reports, the last report's ack."""
        samples = ray.get(pending)
        batches = [self.codec.decode(s.trajectory, expect="trajectory") for s in samples]
        return batches, self.balancer.settle([s.report for s in samples], [s.ack for s in samples])

    def train(self, until: int | None = None) -> dict[str, Any]:
        """Run learner steps up to ``until`` (default: the configured iterations); returns the summary.

        Ctrl-C (SIGINT) does not interrupt a step: the step in progress finishes, a checkpoint is
        written, and the summary says ``interrupted``. Balancer calls happen in the same order with
        and without overlap: ``step(s)``, then the reports of batch ``s``, then ``step(s + 1)``.
        """
        cfg = self.config
        until = cfg.run.iterations if until is None else min(until, cfg.run.iterations)
        pending, next_weights = None, None
        start_time = time.perf_counter()
        last = None
        interrupted = False
        with _deferred_sigint() as stop_requested:
            while self.step < until:
                t0 = time.perf_counter()
                if pending is None:
                    weights = self.balancer.step(self.step)
                    pending = self._submit(self._broadcast(weights))
                else:
                    weights = next_weights  # published before this batch was sampled
                batches, ack = self._collect(pending)  # ack: the MAs after exactly the reports of batches <= step
                pending = None
                ends_with_save = ((self.step + 1) % cfg.run.checkpoint_every == 0 or self.step + 1 == until
                                  or stop_requested())
                if cfg.run.overlap and not ends_with_save:
                    # The actors sample step s + 1 with the pre-update policy and step s + 1's weights
                    # while the learner learns from batch s.
                    next_weights = self.balancer.step(self.step + 1)
                    pending = self._submit(self._broadcast(next_weights))
                t_learn = time.perf_counter()
                stats = self.algorithm.update(batches, weights)
                learner_seconds = time.perf_counter() - t_learn
                n = sum(b["task_rewards"].size for b in batches)
                self.env_steps += n
                dt = time.perf_counter() - t0
                record = {"step": self.step, "env_steps": self.env_steps, "w_task": weights.task,
                          "w_style": weights.style, "weights_version": weights.version, "phase": weights.phase,
                          "ma_task": ack.ma_task, "ma_style": ack.ma_style,
                          "progress": self.step / cfg.run.iterations, "env_steps_per_s": n / dt,
                          "iteration_seconds": dt, "balancer_restarts": self.balancer.restarts,
                          "sample_seconds": max(b["sample_seconds"] for b in batches),
                          "learner_seconds": learner_seconds,
                          **_episode_stats(batches), **stats}
                self.metrics.log(record, batches)
                last = record
                self.step += 1
                if not self.quiet and (self.step % cfg.run.status_every == 0 or self.step == until):
                    print(_status_line(record, cfg.run.iterations), flush=True)
                # A checkpoint is only written with nothing in flight (a quiescent system). After a
                # Ctrl-C with an overlapped batch in flight, one more step learns from it, then saves.
                if ends_with_save or (stop_requested() and pending is None):
                    self.save()
                if stop_requested() and pending is None:
                    interrupted = True
                    break
        summary = {"steps": self.step, "env_steps": self.env_steps,
                   "wall_seconds": time.perf_counter() - start_time, "final": last,
                   "endpoints": self.endpoints, "interrupted": interrupted}
        if self.step >= cfg.run.iterations and last is not None:
            write_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=2, default=float) + "\n")
        return summary

    # ------------------------------------------------------------------ checkpoints
    def save(self) -> Path:
        actor_states = ray.get([a.get_state.remote() for a in self.actors])
        state = {"step": self.step, "env_steps": self.env_steps, **self.algorithm.state_dict(),
                 "balancer": self.balancer.state_dict(), "actors": to_torch_tree(actor_states),
                 "config": self.config.to_dict()}
        return save_checkpoint(self.run_dir, state)

    def _restore(self, state: dict) -> None:
        try:
            self.algorithm.load_state_dict(state)
            actor_states = to_numpy_tree(state["actors"])
        except (KeyError, ValueError, RuntimeError, TypeError) as exc:
            raise CheckpointError(f"{self.run_dir}: checkpoint does not fit this run: {exc}") from exc
        if len(actor_states) != len(self.actors):
            raise CheckpointError(f"{self.run_dir}: checkpoint has {len(actor_states)} actors, run has "
                                  f"{len(self.actors)}")
        try:
            ray.get([a.set_state.remote(s) for a, s in zip(self.actors, actor_states)])
        except ray.exceptions.RayTaskError as exc:
            raise CheckpointError(f"{self.run_dir}: the actors' state in the checkpoint does not fit: "
                                  f"{exc.cause if hasattr(exc, 'cause') else exc}") from exc
        self.step, self.env_steps = int(state["step"]), int(state["env_steps"])

    def close(self) -> None:
        self.metrics.close()
        for actor in self.actors:
            ray.kill(actor)
        self.balancer.close()
        if self._owns_ray:
            ray.shutdown()


def _episode_stats(batches: list[dict]) -> dict[str, float]:
    """The episodes that ended in ``batches``: count, mean length, fall rate; targets reached in them."""
    eps = {k: sum(b["episodes"][k] for b in batches) for k in batches[0]["episodes"]}
    n_eps = max(eps["episodes"], 1.0)
    return {"episodes": eps["episodes"],
            "episode_length_mean": eps["length_sum"] / n_eps if eps["episodes"] else float("nan"),
            "fall_rate": eps["falls"] / n_eps if eps["episodes"] else float("nan"),
            "targets_reached": eps["targets_reached_steps"]}


@contextlib.contextmanager
def _deferred_sigint():
    """Within the block, SIGINT only sets a flag (read with the yielded function); outside the main
    thread, where handlers cannot be set, nothing changes."""
    requested = []
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return

    def handler(signum, frame):
        if requested:  # a second Ctrl-C: stop now
            raise KeyboardInterrupt
        requested.append(True)
        print("interrupt: finishing this step and writing a checkpoint (Ctrl-C again to abort)", flush=True)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield lambda: bool(requested)
    finally:
        signal.signal(signal.SIGINT, previous)


def _status_line(r: dict, total: int) -> str:
    return (f"step {r['step'] + 1:>5}/{total}  env steps {r['env_steps']:>9,}  {r['env_steps_per_s']:>6.0f}/s  "
            f"task {r['task_reward_mean']:.3f}  style {r['style_reward_mean']:.3f}  "
            f"w {r['w_task']:.3f}/{r['w_style']:.3f} (v{r['weights_version']}, {r['phase']})  "
            f"ep len {r['episode_length_mean']:.0f}  disc acc {r['disc_agent_acc']:.2f}/{r['disc_demo_acc']:.2f}")
