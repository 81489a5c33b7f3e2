"""The run's rollout actors: created and placed, asked for batches, and recreated with fresh envs when one
dies (its process or its node lost), within a bounded number of restarts."""
from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
import ray

from actors.rollout import RolloutActor
from learner.app.config import TrainConfig


class ActorFailure(RuntimeError):
    """Rollout actors died more often than the run allows, or a recreated one could not be placed."""


class ActorDiedStarting(ActorFailure):
    """An actor died before it was up: its constructor failed, or its node was lost meanwhile."""


def actor_seed(seed: int, index: int, restarts: int) -> int:
    """The env and noise seed of actor ``index``: ``seed * 1000 + index`` at first; after its ``restarts``-th
    restart, one derived from ``(seed, index, restarts)``."""
    if restarts == 0:
        return seed * 1000 + index
    return int(np.random.SeedSequence([seed, index, restarts]).generate_state(1, np.uint64)[0] >> 1)


class RolloutPool:
    """K rollout actors named ``{name}-actor-{i}``, reporting to the balancer ``name``.

    An actor that dies is recreated (seeded by :func:`actor_seed`) and asked again for what it was doing.
    The replacement continues the dead actor's report numbering from ``reported_seq[i]``, the seq of the
    last batch the learner received from it, so the balancer counts each trained batch once.
    ``restarts[i]`` counts actor ``i``'s restarts over the run; more than ``run.max_actor_restarts``
    within ``run.actor_restart_window`` learner steps (``current_step()``) raise :class:`ActorFailure`.
    """

    def __init__(self, config: TrainConfig, name: str, namespace: str, current_step: Callable[[], int],
                 on_restart: Callable[[str], None] | None = None):
        self.config, self._name, self._namespace = config, name, namespace
        self._current_step, self._on_restart = current_step, on_restart
        k = config.run.actors
        self.restarts = [0] * k
        self.restart_steps: list[int] = []  # the learner step of each restart in this process
        self.reported_seq = [0] * k
        self.actors = [self._create(i) for i in range(k)]
        try:
            self.placements = self.wait_placed(range(k))
        except BaseException:  # no pool to close: its actors go here
            self.kill()
            raise

    def _create(self, i: int):
        rc, net = self.config.run, self.config.network
        restarts = self.restarts[i]
        options = {"name": f"{self._name}-actor-{i}" + (f"-restart-{restarts}" if restarts else ""),
                   "namespace": self._namespace}
        if rc.actors > 1:
            options["scheduling_strategy"] = "SPREAD"  # across nodes: losing one node loses fewer actors
        return RolloutActor.options(**options).remote(
            actor_id=f"actor-{i}", env_config=self.config.env.to_dict(), num_envs=rc.envs_per_actor,
            horizon=rc.horizon, seed=actor_seed(rc.seed, i, restarts), policy_hidden=net.policy_hidden,
            disc_hidden=net.disc_hidden, activation=net.activation, init_log_std=net.init_log_std,
            balancer_name=self._name, balancer_namespace=self._namespace, start_seq=self.reported_seq[i],
            sim_threads=rc.sim_threads)

    def wait_placed(self, indices) -> list[dict]:
        """The placements (pid, node) of actors ``indices``, once they are up; ActorFailure if they are not
        placed within ``run.actor_start_timeout`` or die while starting."""
        indices, timeout = list(indices), self.config.run.actor_start_timeout
        try:
            return ray.get([self.actors[i].placement.remote() for i in indices], timeout=timeout)
        except ray.exceptions.GetTimeoutError:
            raise ActorFailure(f"actor(s) {indices} not placed within {timeout:g} s (run.actor_start_timeout): "
                               f"no free CPU for them in the cluster?") from None
        except ray.exceptions.RayActorError as exc:  # died while starting: its constructor failed, or its node
            raise ActorDiedStarting(f"a rollout actor died while starting: {death_reason(exc)}") from None

    def pids(self) -> list[int]:
        return [p["pid"] for p in self.placements]

    def nodes(self) -> int:
        return len({p["node_id"] for p in self.placements})

    def recent_restarts(self) -> int:
        step = self._current_step()
        return sum(1 for s in self.restart_steps if s > step - self.config.run.actor_restart_window)

    def too_many_restarts(self) -> bool:
        return self.recent_restarts() > self.config.run.max_actor_restarts

    def replace(self, i: int, why: Exception) -> None:
        """Recreate actor ``i``, which died (``why``), with fresh envs; ActorFailure once the restarts
        within the window exceed ``run.max_actor_restarts`` by more than this step can use."""
        rc = self.config.run
        lost = self.placements[i]
        t0 = time.perf_counter()
        while True:
            if self.too_many_restarts():
                raise ActorFailure(f"actor-{i} died again ({type(why).__name__}) after {self.recent_restarts()} "
                                   f"restarts within {rc.actor_restart_window} steps "
                                   f"(run.max_actor_restarts = {rc.max_actor_restarts})")
            try:
                ray.kill(self.actors[i], no_restart=True)
            except Exception:  # already gone
                pass
            self.restarts[i] += 1
            self.restart_steps.append(self._current_step())
            self.actors[i] = self._create(i)
            try:
                self.placements[i] = self.wait_placed([i])[0]
                break
            except ActorDiedStarting as exc:  # e.g. placed on a node that is being lost: again, counted
                why = exc
        if self._on_restart is not None:
            self._on_restart(f"actor-{i}")
        print(f"actor-{i} lost on {_node_name(lost)} ({type(why).__name__}): recreated on "
              f"{_node_name(self.placements[i])} in {time.perf_counter() - t0:.1f} s with fresh envs (restart "
              f"{sum(self.restarts)}; {self.recent_restarts()} within {rc.actor_restart_window} steps, at most "
              f"{rc.max_actor_restarts}); what it was doing is asked of it again", flush=True)

    def gather(self, method: str, refs: list, args: list[tuple]) -> list:
        """``ray.get`` of each actor's call ``method(*args[i])`` (``refs[i]``, already submitted); the call of
        an actor that died is made again to its replacement."""
        results = []
        for i, ref in enumerate(refs):
            while True:
                try:
                    results.append(ray.get(ref))
                    break
                except ray.exceptions.RayActorError as exc:
                    self.replace(i, exc)
                    ref = getattr(self.actors[i], method).remote(*args[i])
        return results

    def call_all(self, method: str, args: list[tuple] | None = None) -> list[Any]:
        """Every actor's ``method(*args[i])`` (no arguments by default), dead actors replaced."""
        args = [()] * len(self.actors) if args is None else args
        return self.gather(method, [getattr(a, method).remote(*x) for a, x in zip(self.actors, args)], args)

    def sample(self, broadcast_ref) -> list:
        """Ask every actor for a batch sampled with the broadcast; the refs to gather."""
        return [actor.sample.remote(broadcast_ref) for actor in self.actors]

    def kill(self) -> None:
        for actor in self.actors:
            ray.kill(actor)


def death_reason(exc: Exception) -> str:
    """The last line of what killed an actor (its constructor's exception where there was one)."""
    cause = getattr(exc, "cause", None)
    text = str(cause if cause is not None else exc).strip()
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1].strip() if lines else type(exc).__name__


def _node_name(placement: dict) -> str:
    """``node IP (id prefix)``, the IP as the cluster knows the node."""
    node_id = placement["node_id"] or ""
    ip = next((n["NodeManagerAddress"] for n in ray.nodes() if n["NodeID"] == node_id), placement["node_ip"])
    return f"node {ip} ({node_id[:8]})"
