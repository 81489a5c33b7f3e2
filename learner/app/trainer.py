"""The training driver: one learner process, K rollout actors and the balancer service on Ray.

Data flow of one learner step ``s`` (synchronous mode):

1. ``weights = balancer.step(s)``: the balancer's published (w_task, w_style) for this step.
2. One ``broadcast`` (policy, discriminator, normalisers, weights; all versioned) is encoded and
   ``ray.put`` once; every actor samples ``horizon`` steps of its envs with it, sends its raw reward
   magnitudes straight to the balancer, and returns a ``trajectory`` batch.
3. ``r_total = w_task * r_task + w_style * r_style`` with exactly ``weights`` (kept in
   ``self.last_combination`` so tests can check the very numbers multiplied) -> GAE -> PPO update.
4. Discriminator update: agent AMP observations of the batch vs demonstrations from ``motions``.
5. Normalisers updated, metrics logged, a checkpoint every ``checkpoint_every`` steps.

With ``overlap`` on, the actors already sample step ``s + 1`` with the pre-update policy while the
learner updates (policy lag 1, recorded as ``policy_lag``).
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import ray
import torch

import motions
from protocol.messages import encode_broadcast, make_codec, report_of_batch
from nets.networks import ActorCritic, Discriminator, state_to_arrays
from nets.normalizer import RunningNormalizer
from actors.rollout import RolloutActor, ray_system_config
from protocol.messages import decode_weights, encode_report
from balancer.service import start_balancer
from learner.amp import AMPDiscriminatorTrainer
from learner.app.checkpoint import (CheckpointError, latest_checkpoint, load_checkpoint, save_checkpoint,
                                to_numpy_tree, to_torch_tree)
from learner.app.config import ConfigError, TrainConfig
from learner.app.monitoring import RunMetrics, read_metrics
from learner.ppo import PPO
from learner.storage import RolloutStorage


class Trainer:
    """Builds the system for one run folder and runs learner steps (see module docstring)."""

    def __init__(self, config: TrainConfig, run_dir: Path, resume: bool = False, quiet: bool = False):
        self.config = config.validate()
        self.run_dir = Path(run_dir)
        self.quiet = quiet
        rc = config.run
        torch.set_num_threads(rc.learner_threads)
        torch.manual_seed(rc.seed)
        self.rng = np.random.default_rng(rc.seed)
        self.generator = torch.Generator().manual_seed(rc.seed)
        self.codec = make_codec()

        resume_state = None
        if resume:
            resume_state = load_checkpoint(latest_checkpoint(self.run_dir))
            _check_same_run(TrainConfig.from_dict(resume_state["config"]), config, self.run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        config.save(self.run_dir / "config.json")

        if not ray.is_initialized():
            os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
            if rc.address:
                ray.init(address=rc.address, log_to_driver=True)
            else:
                # address="local": always a fresh single-node Ray of our own, even where a `ray start`
                # cluster runs on this machine (joining one is what --address is for).
                ray.init(address="local", num_cpus=max(2, rc.actors), include_dashboard=False, log_to_driver=True,
                         configure_logging=False, _system_config=ray_system_config())
            self._owns_ray = True
        else:
            self._owns_ray = False
        self.namespace = ray.get_runtime_context().namespace

        # Sizes come from the model and clip, as the actors will build them.
        self.library = motions.MotionLibrary(list(config.env.motions), amp_num_frames=config.env.amp_num_frames,
                                             amp_dt=config.env.control_dt)
        sizes = self._probe_sizes()
        self.obs_size, self.action_size, self.amp_obs_size = sizes
        net = config.network
        self.actor_critic = ActorCritic(self.obs_size, self.action_size, net.policy_hidden, net.activation,
                                        net.init_log_std, learn_std=net.learn_std)
        self.discriminator = Discriminator(self.amp_obs_size, net.disc_hidden, net.activation)
        self.ppo = PPO(self.actor_critic, config.ppo)
        self.amp = AMPDiscriminatorTrainer(self.discriminator, config.amp)
        self.obs_norm = RunningNormalizer(self.obs_size)
        self.amp_norm = RunningNormalizer(self.amp_obs_size)
        self.step = 0
        self.env_steps = 0
        self.policy_version = 0
        self._norm_by_version: dict[int, tuple[dict, dict]] = {}
        self.last_combination: dict[str, Any] = {}

        balancer_name = f"phased-amp-balancer-{os.getpid()}-{id(self)}"
        self._balancer_name = balancer_name
        self._balancer_metrics_port = None if rc.metrics_port is None else (
            0 if rc.metrics_port == 0 else rc.metrics_port + 1)
        self._balancer_state = resume_state["balancer"] if resume_state else None
        self.balancer_restarts = 0
        self._journal: list[tuple[str, Any]] = []  # balancer calls since _balancer_state was taken
        self.balancer = self._start_balancer()
        self.actors = [
            RolloutActor.options(name=f"{balancer_name}-actor-{i}", namespace=self.namespace).remote(
                actor_id=f"actor-{i}", env_config=config.env.to_dict(), num_envs=rc.envs_per_actor,
                horizon=rc.horizon, seed=rc.seed * 1000 + i, policy_hidden=net.policy_hidden,
                disc_hidden=net.disc_hidden, activation=net.activation, init_log_std=net.init_log_std,
                style_form=config.amp.form, balancer_name=balancer_name, balancer_namespace=self.namespace)
            for i in range(rc.actors)]
        if resume_state is not None:
            self._restore(resume_state)

        # A resumed run forgets metrics logged after its checkpoint; a fresh one those of a run that died
        # before its first checkpoint (step 0: all).
        _drop_metrics_from(self.run_dir / "metrics.jsonl", self.step)
        try:
            self.metrics = RunMetrics(self.run_dir / "metrics.jsonl", metrics_port=rc.metrics_port)
        except OSError as exc:
            raise ConfigError(f"run.metrics_port = {rc.metrics_port}: cannot serve metrics there ({exc})") from exc
        self._write_endpoints()

    # ------------------------------------------------------------------ set-up helpers
    def _probe_sizes(self) -> tuple[int, int, int]:
        from actors.env import HumanoidEnv

        env = HumanoidEnv(self.config.env, library=self.library)
        return env.observation_size, env.action_size, env.amp_obs_size

    def _broadcast(self, weights) -> ray.ObjectRef:
        obs_state, amp_state = self.obs_norm.state_dict(), self.amp_norm.state_dict()
        self._norm_by_version[self.policy_version] = (obs_state, amp_state)
        for v in [v for v in self._norm_by_version if v < self.policy_version - 2]:
            del self._norm_by_version[v]
        return ray.put(encode_broadcast(
            self.codec, policy=state_to_arrays(self.actor_critic), disc=state_to_arrays(self.discriminator),
            obs_norm_state=obs_state,
            amp_norm_state=amp_state, policy_version=self.policy_version, disc_version=self.policy_version,
            weights_version=weights.version, w_task=weights.task, w_style=weights.style))

    def _submit(self, broadcast_ref) -> list:
        return [actor.sample.remote(broadcast_ref) for actor in self.actors]

    def _write_endpoints(self) -> None:
        self.endpoints = {"learner_metrics": self.metrics.address,
                          "balancer_metrics": ray.get(self.balancer.metrics_address.remote())}
        (self.run_dir / "endpoints.json").write_text(json.dumps(self.endpoints, indent=2) + "\n")

    def _start_balancer(self):
        return start_balancer(self.config.balancer, name=self._balancer_name, namespace=self.namespace,
                              metrics_port=self._balancer_metrics_port, state=self._balancer_state)

    def _restart_balancer(self, why: Exception) -> None:
        """The balancer actor died: start it again from the state it had after the last learner step
        and point the actors at the new one. Reports are deduplicated, so re-sending is safe."""
        self.balancer_restarts += 1
        print(f"balancer service lost ({type(why).__name__}); restarting it from step {self.step}'s state",
              flush=True)
        try:
            ray.kill(self.balancer)
        except Exception:  # already gone
            pass
        self.balancer = self._start_balancer()
        ray.get([a.reset_balancer.remote() for a in self.actors])
        self._write_endpoints()
        for method, arg in self._journal:  # what the lost balancer had been told since the state was taken
            ray.get(getattr(self.balancer, method).remote(arg))

    def _balancer_get(self, method: str, *args):
        try:
            return ray.get(getattr(self.balancer, method).remote(*args))
        except ray.exceptions.RayActorError as exc:
            self._restart_balancer(exc)
            return ray.get(getattr(self.balancer, method).remote(*args))

    def _collect(self, pending: list) -> list[dict]:
        results = ray.get(pending)
        batches = [self.codec.decode(data, expect="trajectory") for data, _ in results]
        # The actors' reports, as they sent them (same actor id and seq), kept so that a restarted
        # balancer can be told again; its deduplication applies each at most once.
        reports = [encode_report(report_of_batch(b)) for b in batches]
        try:
            ray.get([ack for _, ack in results if ack is not None])  # reports applied before the next step
        except ray.exceptions.RayActorError as exc:
            # The reports went to a balancer that is gone. If the current one is alive (already
            # restarted while this batch was sampled), re-sending is enough.
            try:
                ray.get(self.balancer.ping.remote())
            except ray.exceptions.RayActorError:
                self._restart_balancer(exc)
            ray.get([self.balancer.report.remote(r) for r in reports])
        self._journal.extend(("report", r) for r in reports)
        return batches

    # ------------------------------------------------------------------ one learner step
    def _learn(self, batches: list[dict], weights) -> dict[str, float]:
        cfg = self.config
        cat = lambda key: np.concatenate([b[key] for b in batches], axis=1)  # noqa: E731  (T, N_total, ...)
        task, style = cat("task_rewards"), cat("style_rewards")
        total = weights.task * task + weights.style * style
        batch_version = batches[0]["policy_version"]
        obs_state, amp_state = self._norm_by_version[batch_version]
        obs_norm, amp_norm = RunningNormalizer(self.obs_size), RunningNormalizer(self.amp_obs_size)
        obs_norm.load_state_dict(obs_state)
        amp_norm.load_state_dict(amp_state)

        obs = cat("obs")
        storage = RolloutStorage.from_arrays(
            obs=obs_norm.normalize(obs), actions=cat("actions"), log_probs=cat("log_probs"), values=cat("values"),
            rewards=total, terminated=cat("terminated"), truncated=cat("truncated"),
            final_values=cat("final_values"), last_values=np.concatenate([b["last_values"] for b in batches]))
        self.last_combination = {"step": self.step, "w_task": weights.task, "w_style": weights.style,
                                 "weights_version": weights.version,
                                 "trained_rewards": storage.rewards.numpy().copy()}  # what PPO saw
        storage.compute_returns(cfg.ppo.gamma, cfg.ppo.lam)
        ppo_stats = self.ppo.update(storage, self.generator)

        amp_obs = cat("amp_obs").reshape(-1, self.amp_obs_size)
        demos = self.library.sample_amp_demos(self.rng, len(amp_obs))
        disc_stats = self.amp.update(amp_norm.normalize(amp_obs), amp_norm.normalize(demos), self.generator)

        self.obs_norm.update(obs.reshape(-1, self.obs_size))
        self.amp_norm.update(np.concatenate([amp_obs, demos]))
        self.policy_version += 1

        eps = {k: sum(b["episodes"][k] for b in batches) for k in batches[0]["episodes"]}
        n_eps = max(eps["episodes"], 1.0)
        return {
            "task_reward_mean": float(task.mean()), "style_reward_mean": float(style.mean()),
            "total_reward_mean": float(total.mean()),
            "disc_loss": disc_stats["disc_loss"], "disc_agent_acc": disc_stats["disc_agent_acc"],
            "disc_demo_acc": disc_stats["disc_demo_acc"], "grad_penalty": disc_stats["grad_penalty"],
            "policy_loss": ppo_stats["policy_loss"], "value_loss": ppo_stats["value_loss"],
            "approx_kl": ppo_stats["approx_kl"], "clip_fraction": ppo_stats["clip_fraction"],
            "action_std": ppo_stats["std"], "explained_variance": ppo_stats["explained_variance"],
            "episodes": eps["episodes"],
            "episode_length_mean": eps["length_sum"] / n_eps if eps["episodes"] else float("nan"),
            "fall_rate": eps["falls"] / n_eps if eps["episodes"] else float("nan"),
            "targets_reached": eps["targets_reached_steps"],
            "policy_lag": float(self.policy_version - 1 - batch_version),
        }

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
                    weights = self._balancer_step(self.step)
                    pending = self._submit(self._broadcast(weights))
                else:
                    weights = next_weights  # published before this batch was sampled
                batches = self._collect(pending)
                pending = None
                bal = self._balancer_get("stats")  # the MAs after exactly the reports of batches <= step
                self._balancer_state = self._balancer_get("state_dict")
                self._journal = []
                ends_with_save = ((self.step + 1) % cfg.run.checkpoint_every == 0 or self.step + 1 == until
                                  or stop_requested())
                if cfg.run.overlap and not ends_with_save:
                    # The actors sample step s + 1 with the pre-update policy and step s + 1's weights
                    # while the learner learns from batch s.
                    next_weights = self._balancer_step(self.step + 1)
                    pending = self._submit(self._broadcast(next_weights))
                stats = self._learn(batches, weights)
                n = sum(b["task_rewards"].size for b in batches)
                self.env_steps += n
                dt = time.perf_counter() - t0
                record = {"step": self.step, "env_steps": self.env_steps, "w_task": weights.task,
                          "w_style": weights.style, "weights_version": weights.version, "phase": weights.phase,
                          "ma_task": bal["ma_task"], "ma_style": bal["ma_style"],
                          "progress": self.step / cfg.run.iterations, "env_steps_per_s": n / dt,
                          "iteration_seconds": dt, "balancer_restarts": self.balancer_restarts,
                          "sample_seconds": max(b["sample_seconds"] for b in batches), **stats}
                self.metrics.log(record)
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
            (self.run_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
        return summary

    def _balancer_step(self, step: int):
        weights = decode_weights(self._balancer_get("step", step))
        self._journal.append(("step", step))
        return weights

    # ------------------------------------------------------------------ checkpoints
    def save(self) -> Path:
        actor_states = ray.get([a.get_state.remote() for a in self.actors])
        state = {
            "step": self.step, "env_steps": self.env_steps, "policy_version": self.policy_version,
            "ppo": self.ppo.state_dict(), "amp": to_torch_tree(self.amp.state_dict()),
            "obs_norm": to_torch_tree(self.obs_norm.state_dict()),
            "amp_norm": to_torch_tree(self.amp_norm.state_dict()),
            "balancer": self._balancer_get("state_dict"),
            "actors": to_torch_tree(actor_states),
            "rng": {"numpy": self.rng.bit_generator.state, "torch": self.generator.get_state()},
            "config": self.config.to_dict(),
        }
        return save_checkpoint(self.run_dir, state)

    def _restore(self, state: dict) -> None:
        try:
            self.ppo.load_state_dict(state["ppo"])
            amp_state = dict(state["amp"])
            if "replay" in amp_state:
                amp_state["replay"] = to_numpy_tree(amp_state["replay"])
            self.amp.load_state_dict(amp_state)
            self.obs_norm.load_state_dict(to_numpy_tree(state["obs_norm"]))
            self.amp_norm.load_state_dict(to_numpy_tree(state["amp_norm"]))
            self.rng.bit_generator.state = state["rng"]["numpy"]
            self.generator.set_state(state["rng"]["torch"])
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
        self.policy_version = int(state["policy_version"])

    def close(self) -> None:
        self.metrics.close()
        for actor in self.actors:
            ray.kill(actor)
        ray.kill(self.balancer)
        if self._owns_ray:
            ray.shutdown()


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


def _drop_metrics_from(path: Path, step: int) -> None:
    """On resume, forget metrics of steps the checkpoint does not cover (logged after it, before a crash)."""
    if not path.exists():
        return
    kept = [r for r in read_metrics(path) if r.get("step", 0) < step]
    tmp = path.with_suffix(".jsonl.tmp")
    tmp.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in kept))
    tmp.replace(path)


# Run settings that may differ between a run and its resumption (where and how it is watched).
_RESUMABLE_RUN_FIELDS = ("address", "metrics_port", "status_every", "out")


def _check_same_run(saved: TrainConfig, current: TrainConfig, run_dir: Path) -> None:
    a, b = saved.to_dict(), current.to_dict()
    for d in (a, b):
        for key in _RESUMABLE_RUN_FIELDS:
            d["run"].pop(key, None)
    if a != b:
        diff = sorted(f"{section}.{k}" for section in a for k in a[section] if isinstance(a[section], dict)
                      and a[section].get(k) != b.get(section, {}).get(k))
        raise CheckpointError(f"{run_dir}: --resume with a configuration that differs from the checkpoint's "
                              f"in {diff or 'its sections'}")


def _status_line(r: dict, total: int) -> str:
    return (f"step {r['step'] + 1:>5}/{total}  env steps {r['env_steps']:>9,}  {r['env_steps_per_s']:>6.0f}/s  "
            f"task {r['task_reward_mean']:.3f}  style {r['style_reward_mean']:.3f}  "
            f"w {r['w_task']:.3f}/{r['w_style']:.3f} (v{r['weights_version']}, {r['phase']})  "
            f"ep len {r['episode_length_mean']:.0f}  disc acc {r['disc_agent_acc']:.2f}/{r['disc_demo_acc']:.2f}")
