"""The training driver: one learner process, K rollout actors and the balancer service on Ray, one run folder."""
from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path
from typing import Any

import ray
import torch

from actors.batch import motion_library
from actors.env import HumanoidEnv
from actors.process_memory import memory_of_actor, process_memory
from actors.ray_setup import ClusterUnreachable, start_ray
from balancer import BalancerError
from balancer.client import BalancerClient
from learner.amp_ppo import AMPPPO
from learner.app.checkpoint import CheckpointError, list_checkpoints, save_checkpoint, to_numpy_tree, to_torch_tree
from learner.app.config import ConfigError, TrainConfig, resolve_device
from learner.app.files import write_atomic
from learner.app.monitoring import RunMetrics, finite_number
from learner.app.rollout_pool import ActorFailure, RolloutPool, death_reason
from learner.app.run_folder import drop_metrics_from, read_resume_state, write_endpoints, write_run_folder
from learner.app.run_lock import lock_run_folder
from learner.app.stop_signals import deferred_stop_signals
from learner.app.tensorboard_log import TENSORBOARD_DIR
from nets.networks import ActorCritic, Discriminator
from protocol.messages import make_codec
from protocol.records import ReportAck, Weights


#: Seconds to wait for a process's memory figures (answered in milliseconds unless its node hangs).
_MEMORY_TIMEOUT = 10.0


class Trainer:
    """Builds the system for one run folder and runs learner steps.

    Learner step ``s``: ``weights = balancer.step(s)``; the algorithm's current version is broadcast
    (one ``ray.put``); every actor samples a batch with it and reports the batch's raw reward
    magnitudes to the balancer; once the balancer has applied the reports, ``algorithm.update``
    trains on the batches with exactly ``weights``; metrics are logged, and a checkpoint is written
    every ``checkpoint_every`` steps. With ``overlap`` on, the actors already sample step ``s + 1``
    with the pre-update policy while the learner updates (policy lag 1, recorded as ``policy_lag``).

    A rollout actor that dies (its process or its node lost) is recreated with fresh envs (seeded by
    :func:`~learner.app.rollout_pool.actor_seed`) and asked again for whatever it was doing: a lost batch
    is sampled again, so every step still trains on K batches. The replacement continues the dead actor's report numbering
    from the last batch the learner received: if the lost batch's report reached the balancer, the
    resampled batch's report is a duplicate there, so the balancer counts each trained batch once
    (keeping the moving averages of the batch it saw first). Restarts are counted
    (``actor_restarts``); more than ``run.max_actor_restarts`` within ``run.actor_restart_window``
    steps stop the run after a checkpoint (:class:`ActorFailure` if even the step cannot finish).

    Every ``run.memory_every`` steps, and at the first and last step, the record carries the resident and peak
    resident memory of this process, each rollout actor and the balancer service (``monitoring.MEMORY_KEYS``).

    From the cluster's answer to ``close`` the process holds the run folder's lock
    (:mod:`learner.app.run_lock`): a folder another process trains in is RunFolderBusy, nothing written.
    """

    def __init__(self, config: TrainConfig, run_dir: Path, resume: bool = False, quiet: bool = False):
        self.config = config.validate()
        self.run_dir = Path(run_dir)
        self.quiet = quiet
        rc, net = config.run, config.network
        torch.set_num_threads(rc.learner_threads)
        torch.manual_seed(rc.seed)
        self.device = resolve_device(rc.device)
        self.codec = make_codec()
        resume_state = read_resume_state(self.run_dir, config) if resume else None
        try:  # nothing is written to the run folder before the cluster answers
            self._owns_ray = start_ray(rc.address, num_cpus=max(2, rc.actors), log_to_driver=True,
                                       connect_timeout=rc.connect_timeout)
        except ClusterUnreachable as exc:
            raise ConfigError(str(exc)) from None
        self._folder_lock = lock_run_folder(self.run_dir)  # RunFolderBusy if another process trains there
        try:
            self._build(config, resume_state)
        except BaseException:
            self._stop_started()
            self._folder_lock.release()
            raise

    def _build(self, config: TrainConfig, resume_state: dict[str, Any] | None) -> None:
        """The part of ``__init__`` that writes the run folder, its lock held."""
        rc, net = config.run, config.network
        write_run_folder(self.run_dir, config)
        namespace = ray.get_runtime_context().namespace

        # Sizes come from the model and clip, as the actors will build them.
        library = motion_library(config.env)
        env = HumanoidEnv(config.env, library=library)
        actor_critic = ActorCritic(env.observation_size, env.action_size, net.policy_hidden, net.activation,
                                   net.init_log_std, learn_std=net.learn_std)
        discriminator = Discriminator(env.amp_obs_size, net.disc_hidden, net.activation)
        # The broadcast carries CPU arrays whatever the device (nets.networks.state_to_arrays).
        self.algorithm = AMPPPO(actor_critic.to(self.device), discriminator.to(self.device), config.ppo, config.amp,
                                library.sample_amp_demos, rc.seed)
        self.step, self.env_steps = 0, 0

        name = f"phased-amp-balancer-{os.getpid()}-{id(self)}"
        self._name, self._namespace = name, namespace
        balancer_port = rc.balancer_metrics_port
        try:  # the service starts while the rollout actors do (each takes seconds: a process, its imports)
            self.balancer = BalancerClient(config.balancer, name, namespace,
                                           state=resume_state["balancer"] if resume_state else None,
                                           metrics_port=balancer_port, on_restart=self._balancer_restarted,
                                           wait=False)
        except BalancerError as exc:  # the config is validated already: it is the checkpoint's state
            raise CheckpointError(f"{self.run_dir}: the balancer state in the checkpoint does not fit: {exc}") from None
        try:
            self.pool = RolloutPool(config, name, namespace, current_step=lambda: self.step,
                                    on_restart=self._actor_restarted)
        except ActorFailure as exc:
            raise ConfigError(f"run.actors = {rc.actors}: {exc}") from None
        try:
            self.balancer.wait_started()
        except ray.exceptions.RayActorError as exc:
            raise ConfigError(f"the balancer service did not start (its metrics port: {balancer_port}): "
                              f"{death_reason(exc)}") from None
        if resume_state is not None:
            self._restore(resume_state)

        drop_metrics_from(self.run_dir / "metrics.jsonl", self.step)
        try:
            self.metrics = RunMetrics(self.run_dir / "metrics.jsonl", metrics_port=rc.metrics_port,
                                      tensorboard_dir=self.run_dir / TENSORBOARD_DIR if rc.tensorboard else None,
                                      first_step=self.step)
        except OSError as exc:
            raise ConfigError(f"run.metrics_port = {rc.metrics_port}: cannot serve metrics there ({exc})") from exc
        self._write_endpoints()

    def _write_endpoints(self) -> None:
        self.endpoints = {"learner_metrics": self.metrics.address, "balancer_metrics": self.balancer.metrics_address()}
        write_endpoints(self.run_dir, self.endpoints)

    def _balancer_restarted(self) -> None:
        self.pool.call_all("reset_balancer")
        self._write_endpoints()

    # ------------------------------------------------------------------ rollout actors
    def _actor_restarted(self, actor_id: str) -> None:
        if getattr(self, "metrics", None) is not None:
            self.metrics.actor_restarted(actor_id)

    def actor_pids(self) -> list[int]:
        return self.pool.pids()

    def _broadcast(self, weights: Weights, step: int) -> ray.ObjectRef:
        log_std = self.config.network.log_std_at(step / self.config.run.iterations)
        # The batch of `step` is sampled with this std. Synchronously it is learnt from with it too; overlapped,
        # the update of step - 1 already runs with it (its batch's own std enters the behaviour weights).
        if log_std is not None:
            self.algorithm.set_log_std(log_std)
        return ray.put(self.algorithm.broadcast(weights.version, self.codec))

    def _submit(self, broadcast_ref) -> tuple:
        return broadcast_ref, self.pool.sample(broadcast_ref)

    def _collect(self, pending: tuple) -> tuple[list[dict], ReportAck]:
        """The decoded batches (a lost one sampled again) and, once the balancer has applied their reports,
        the last report's ack."""
        broadcast_ref, refs = pending
        samples = self.pool.gather("sample", refs, [(broadcast_ref,)] * len(refs))
        batches = [self.codec.decode(s.trajectory, expect="trajectory") for s in samples]
        self.pool.reported_seq = [int(b["seq"]) for b in batches]
        reports, acks = [s.report for s in samples], [s.ack for s in samples]
        try:
            return batches, self._balancer_call("settle", reports, acks)
        except ray.exceptions.ObjectLostError:
            # An actor died after its batch came back, and the ack it owned with it: the learner sends
            # the reports again itself (the balancer ignores those it has applied).
            acks = [self.balancer.handle.report.remote(r) for r in reports]
            return batches, self._balancer_call("settle", reports, acks)

    def _ask_memory(self) -> tuple[list, Any]:
        """Ask each rollout actor and the balancer service for its process's memory; asked between batches,
        while they are idle, so that the answers come at once."""
        balancer = self.balancer.handle.__ray_call__.remote(memory_of_actor)  # the balancer imports no actors
        return [a.memory.remote() for a in self.pool.actors], balancer

    def _memory_figures(self, asked: tuple[list, Any]) -> dict[str, Any]:
        """The record's memory figures (monitoring.MEMORY_KEYS) from the answers to :meth:`_ask_memory` and this
        process's own (the learner's); NaN (null in the record) for a process that died meanwhile."""
        actor_refs, balancer_ref = asked
        actors = [_memory_answer(ref) for ref in actor_refs]
        balancer, learner = _memory_answer(balancer_ref), process_memory()
        rss, peak = [a["rss_mb"] for a in actors], [a["peak_rss_mb"] for a in actors]
        return {"learner_rss_mb": learner["rss_mb"], "learner_peak_rss_mb": learner["peak_rss_mb"],
                "actor_rss_mb": _largest(rss), "actor_peak_rss_mb": _largest(peak),
                "actor_rss_mb_each": [finite_number(v) for v in rss],
                "actor_peak_rss_mb_each": [finite_number(v) for v in peak],
                "balancer_rss_mb": balancer["rss_mb"], "balancer_peak_rss_mb": balancer["peak_rss_mb"]}

    def _balancer_call(self, method: str, *args) -> Any:
        """A balancer client call (which restarts a lost service), tried again while the restart itself
        fails: Ray may place the new service on a node that is being lost too, and keeps the old one's
        name until it has noticed; for at most ``run.actor_start_timeout`` seconds."""
        deadline = time.monotonic() + self.config.run.actor_start_timeout
        while True:
            try:
                return getattr(self.balancer, method)(*args)
            except (ray.exceptions.RayActorError, ray.exceptions.ActorAlreadyExistsError):
                if time.monotonic() > deadline:
                    raise
                time.sleep(1.0)

    def train(self, until: int | None = None) -> dict[str, Any]:
        """Run learner steps up to ``until`` (default: the configured iterations); returns the summary.

        Ctrl-C (SIGINT) or SIGTERM does not interrupt a step: the step in progress finishes, a
        checkpoint is written, and the summary says ``interrupted`` (``signal``: its number). Too many
        actor restarts end the run the same way, with ``gave_up`` saying why. A NaN or infinity in a batch,
        or in the learner's losses, parameters or normalisers after an update, stops the run before
        anything of that step is logged or saved, with ``non_finite`` naming the first such quantity (the
        newest checkpoint stays the last good one). Balancer calls happen in
        the same order with and without overlap: ``step(s)``, then the reports of batch ``s``, then
        ``step(s + 1)``.
        """
        cfg = self.config
        until = cfg.run.iterations if until is None else min(until, cfg.run.iterations)
        first_step = self.step
        pending, next_weights = None, None
        start_time = time.perf_counter()
        last = None
        stopped_by, gave_up, non_finite = None, None, None
        with deferred_stop_signals() as stop_signal:
            try:
                while self.step < until:
                    t0 = time.perf_counter()
                    if pending is None:
                        weights = self._balancer_call("step", self.step)
                        pending = self._submit(self._broadcast(weights, self.step))
                    else:
                        weights = next_weights  # published before this batch was sampled
                    try:  # ack: the MAs after exactly the reports of batches <= step
                        batches, ack = self._collect(pending)
                    except FloatingPointError as exc:  # an actor's batch (RayTaskError takes its cause's type)
                        non_finite = str(getattr(exc, "cause", None) or exc).strip().splitlines()[-1]
                        break
                    pending = None
                    too_many_restarts = self.pool.too_many_restarts()
                    ends_with_save = ((self.step + 1) % cfg.run.checkpoint_every == 0 or self.step + 1 == until
                                      or stop_signal() is not None or too_many_restarts)
                    memory = None
                    if (self.step % cfg.run.memory_every == 0 or self.step in (first_step, until - 1)
                            or stop_signal() is not None or too_many_restarts):
                        memory = self._ask_memory()  # before the overlapped batch: the actors are idle now
                    if cfg.run.overlap and not ends_with_save:
                        # The actors sample step s + 1 with the pre-update policy and step s + 1's weights
                        # while the learner learns from batch s.
                        next_weights = self._balancer_call("step", self.step + 1)
                        pending = self._submit(self._broadcast(next_weights, self.step + 1))
                    t_learn = time.perf_counter()
                    stats = self.algorithm.update(batches, weights)
                    learner_seconds = time.perf_counter() - t_learn
                    problem = self.algorithm.first_non_finite(stats)
                    if problem is not None:  # neither logged nor saved: the last checkpoint stays the newest
                        non_finite = f"the learner's {problem} is non-finite after the update of step {self.step}"
                        break
                    n = sum(b["task_rewards"].size for b in batches)
                    self.env_steps += n
                    dt = time.perf_counter() - t0
                    record = {"step": self.step, "env_steps": self.env_steps, "w_task": weights.task,
                              "w_style": weights.style, "weights_version": weights.version, "phase": weights.phase,
                              "w_task_scheduled": weights.scheduled_task,
                              "w_style_scheduled": weights.scheduled_style,
                              "ma_task": ack.ma_task, "ma_style": ack.ma_style,
                              "progress": self.step / cfg.run.iterations, "env_steps_per_s": n / dt,
                              "iteration_seconds": dt, "balancer_restarts": self.balancer.restarts,
                              "actor_restarts": sum(self.pool.restarts), "actor_nodes": self.pool.nodes(),
                              "sample_seconds": max(b["sample_seconds"] for b in batches),
                              "learner_seconds": learner_seconds,
                              **_episode_stats(batches), **stats}
                    if memory is not None:
                        record.update(self._memory_figures(memory))
                    self.metrics.log(record, batches)
                    last = record
                    self.step += 1
                    if not self.quiet and (self.step % cfg.run.status_every == 0 or self.step == until):
                        print(_status_line(record, cfg.run.iterations), flush=True)
                    # A checkpoint is only written with nothing in flight (a quiescent system). After a
                    # Ctrl-C with an overlapped batch in flight, one more step learns from it, then saves.
                    if ends_with_save or (stop_signal() is not None and pending is None):
                        self.save()
                    if pending is None and self.pool.too_many_restarts():
                        gave_up = (f"rollout actors died {self.pool.recent_restarts()} times within "
                                   f"{cfg.run.actor_restart_window} learner steps (run.max_actor_restarts = "
                                   f"{cfg.run.max_actor_restarts}): stopped after step {self.step} with a "
                                   f"checkpoint")
                        break
                    if stop_signal() is not None and pending is None:
                        stopped_by = stop_signal()
                        break
            except ActorFailure as exc:
                saved = list_checkpoints(self.run_dir)
                gave_up = (f"{exc}: stopped at step {self.step} without a new checkpoint (the last is "
                           f"{saved[-1].name if saved else 'none'})")
        summary = {"steps": self.step, "env_steps": self.env_steps,
                   "wall_seconds": time.perf_counter() - start_time, "final": last,
                   "endpoints": self.endpoints, "interrupted": stopped_by is not None, "signal": stopped_by,
                   "gave_up": gave_up, "non_finite": non_finite, "actor_restarts": sum(self.pool.restarts)}
        if self.step >= cfg.run.iterations and last is not None and gave_up is None and non_finite is None:
            write_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=2, default=float) + "\n")
        return summary

    # ------------------------------------------------------------------ checkpoints
    def save(self) -> Path:
        actor_states = self.pool.call_all("get_state")
        state = {"step": self.step, "env_steps": self.env_steps, **self.algorithm.state_dict(),
                 "balancer": self._balancer_call("state_dict"), "actors": to_torch_tree(actor_states),
                 "actor_restarts": list(self.pool.restarts), "config": self.config.to_dict()}
        return save_checkpoint(self.run_dir, state)

    def _restore(self, state: dict) -> None:
        try:
            self.algorithm.load_state_dict(state)
            actor_states = to_numpy_tree(state["actors"])
        except (KeyError, ValueError, RuntimeError, TypeError) as exc:
            raise CheckpointError(f"{self.run_dir}: checkpoint does not fit this run: {exc}") from exc
        problem = self.algorithm.first_non_finite()
        if problem is not None:
            raise CheckpointError(f"{self.run_dir}: the checkpoint of step {state['step']} holds a non-finite "
                                  f"{problem}: it cannot be trained on")
        k = len(self.pool.actors)
        if len(actor_states) != k:
            raise CheckpointError(f"{self.run_dir}: checkpoint has {len(actor_states)} actors, run has {k}")
        restarts = [int(r) for r in state.get("actor_restarts", [0] * k)]
        if len(restarts) != k:
            raise CheckpointError(f"{self.run_dir}: checkpoint counts restarts of {len(restarts)} actors, run has {k}")
        try:
            self.pool.call_all("set_state", [(s,) for s in actor_states])
        except ray.exceptions.RayTaskError as exc:
            raise CheckpointError(f"{self.run_dir}: the actors' state in the checkpoint does not fit: "
                                  f"{exc.cause if hasattr(exc, 'cause') else exc}") from exc
        # The window of restarts starts afresh: a resumed run is an operator's new attempt.
        self.pool.restarts = [r + now for r, now in zip(restarts, self.pool.restarts)]
        self.pool.reported_seq = [int(s["seq"]) for s in actor_states]
        self.step, self.env_steps = int(state["step"]), int(state["env_steps"])

    def close(self) -> None:
        try:
            self._stop_started()
        finally:
            self._folder_lock.release()

    def _stop_started(self) -> None:
        """Stop what this trainer started (all of it after ``__init__``; what ``_build`` got to if it failed)."""
        if getattr(self, "metrics", None) is not None:
            self.metrics.close()
        if getattr(self, "pool", None) is not None:
            self.pool.kill()
        if getattr(self, "balancer", None) is not None:
            self.balancer.close()
        if self._owns_ray:
            ray.shutdown()


def _memory_answer(ref) -> dict[str, float]:
    try:
        return ray.get(ref, timeout=_MEMORY_TIMEOUT)
    except (ray.exceptions.RayActorError, ray.exceptions.GetTimeoutError):
        return {"rss_mb": math.nan, "peak_rss_mb": math.nan}


def _largest(values: list[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return max(finite) if finite else math.nan


def _episode_stats(batches: list[dict]) -> dict[str, float]:
    """The episodes that ended in ``batches``: count, mean length, fall rate; targets reached in them."""
    eps = {k: sum(b["episodes"][k] for b in batches) for k in batches[0]["episodes"]}
    n_eps = max(eps["episodes"], 1.0)
    return {"episodes": eps["episodes"],
            "episode_length_mean": eps["length_sum"] / n_eps if eps["episodes"] else float("nan"),
            "fall_rate": eps["falls"] / n_eps if eps["episodes"] else float("nan"),
            "targets_reached": eps["targets_reached_steps"]}


def _status_line(r: dict, total: int) -> str:
    return (f"step {r['step'] + 1:>5}/{total}  env steps {r['env_steps']:>9,}  {r['env_steps_per_s']:>6.0f}/s  "
            f"task {r['task_reward_mean']:.3f}  style {r['style_reward_mean']:.3f}  "
            f"w {r['w_task']:.3f}/{r['w_style']:.3f} (v{r['weights_version']}, {r['phase']})  "
            f"ep len {r['episode_length_mean']:.0f}  disc acc {r['disc_agent_acc']:.2f}/{r['disc_demo_acc']:.2f}"
            + (f"  actors on {r['actor_nodes']} node(s), {r['actor_restarts']} restart(s)"
               if r["actor_restarts"] or r["actor_nodes"] > 1 else "")
            + (f"  RSS MB learner {r['learner_rss_mb']:.0f} actors {r['actor_rss_mb']:.0f} "
               f"balancer {r['balancer_rss_mb']:.0f}" if "learner_rss_mb" in r else ""))
