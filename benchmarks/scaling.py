"""Benchmark of scaling out: the default preset's training env steps/s with 1, 2 and 4 rollout actors on this
machine (the batch kept at 4,096 transitions), and with 2 actors on a 2-node Ray cluster started here."""
from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import ray

from actors.ray_setup import start_ray
from learner.app.config import TrainConfig, preset_config
from learner.app.monitoring import read_metrics

ACTOR_COUNTS = (1, 2, 4)
BATCH_ENVS = 64  # envs per step over all actors: envs_per_actor = BATCH_ENVS // actors
HORIZON = 64
SKIP = 2  # the first steps: actors' first batches (cold caches) and the one synchronous step
STEPS_PER_SECOND = 2  # measured learner steps per second of --seconds
CLUSTER_ACTORS = 2
NODE_START_TIMEOUT = 90.0


def available_cores() -> int:
    return len(os.sched_getaffinity(0))


def sim_threads_for(actors: int, cores: int) -> int:
    """Physics threads per actor so that actors x threads = ``cores`` where possible (at least 1)."""
    return max(1, cores // actors)


def steady_rate(records: list[dict[str, Any]], skip: int = SKIP) -> float:
    """Env steps per second over the records after the first ``skip`` and before the last (the last step
    ends with a checkpoint, so nothing is sampled during its update)."""
    steady = records[skip:-1]
    if not steady:
        raise ValueError(f"{len(records)} metrics records: need more than {skip + 1} for a steady-state rate")
    before = records[skip - 1]["env_steps"] if skip > 0 else 0
    return (steady[-1]["env_steps"] - before) / sum(r["iteration_seconds"] for r in steady)


def _train(tmp: Path, name: str, actors: int, envs_per_actor: int, horizon: int, sim_threads: int,
           measured_steps: int, address: str | None = None) -> list[dict[str, Any]]:
    """The metrics records of one uninterrupted train() call (a checkpoint only at its end)."""
    iterations = SKIP + measured_steps + 1
    run_dir = tmp / name
    cfg = preset_config("default", iterations=iterations, out=str(run_dir), actors=actors,
                        envs_per_actor=envs_per_actor, horizon=horizon, sim_threads=sim_threads,
                        checkpoint_every=iterations, address=address, tensorboard=False)
    return train_records(cfg, run_dir)


def train_records(config: TrainConfig, run_dir: Path) -> list[dict[str, Any]]:
    """Train ``config`` in ``run_dir`` with a quiet Trainer, closed whatever happens; its metrics records."""
    from learner.app.trainer import Trainer

    trainer = Trainer(config, run_dir, quiet=True)
    try:
        trainer.train()
    finally:
        trainer.close()
    return read_metrics(run_dir / "metrics.jsonl")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class LocalCluster:
    """A head and a second node started with ``ray start --block`` on this machine, on loopback, each with
    ``cpus`` CPUs and its own temp dir; :meth:`stop` ends exactly the processes it started."""

    def __init__(self, cpus: int, ray_bin: Path | None = None):
        from actors.ray_setup import ray_system_config

        ray_bin = ray_bin or Path(sys.executable).parent / "ray"
        self.root = Path(tempfile.mkdtemp(prefix="ray-scale-", dir="/tmp"))  # short: Ray's socket paths
        self.port = _free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.procs: list[subprocess.Popen] = []
        env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
        common = ["--node-ip-address=127.0.0.1", f"--num-cpus={cpus}", "--disable-usage-stats",
                  "--min-worker-port=0", "--max-worker-port=0", "--block"]
        head = [str(ray_bin), "start", "--head", f"--port={self.port}", "--include-dashboard=false",
                f"--ray-client-server-port={_free_port()}", f"--system-config={json.dumps(ray_system_config())}"]
        second = [str(ray_bin), "start", f"--address={self.address}"]
        try:
            for name, cmd in (("head", head), ("node2", second)):
                (self.root / name).mkdir()
                log = open(self.root / f"{name}.log", "wb")
                self.procs.append(subprocess.Popen(
                    cmd + common + [f"--dashboard-agent-listen-port={_free_port()}",
                                    f"--temp-dir={self.root / name}"],
                    stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True))
                log.close()
        except BaseException:
            self.stop()
            raise

    def log_tail(self) -> str:
        lines = []
        for log in sorted(self.root.glob("*.log")):
            lines += [f"{log.stem}: {line}" for line in log.read_text(errors="replace").splitlines()[-3:]]
        return " | ".join(lines)

    def join(self, count: int, timeout: float) -> None:
        """Join the cluster from this process (Ray must not run here yet) and wait until ``count`` nodes
        are alive."""
        if not start_ray(self.address, connect_timeout=timeout):
            raise RuntimeError("Ray already runs in this process: cannot join the benchmark's cluster")
        deadline = time.monotonic() + timeout
        while (alive := sum(n["Alive"] for n in ray.nodes())) < count:
            exited = any(p.poll() is not None for p in self.procs)
            if exited or time.monotonic() > deadline:
                raise RuntimeError(f"{alive} of {count} nodes up after {timeout:g} s"
                                   f"{' (a ray start exited)' if exited else ''}: {self.log_tail()}")
            time.sleep(0.5)

    def stop(self) -> None:
        """SIGTERM to each ``ray start --block`` (it stops its node's processes), then SIGKILL to whatever
        is left in its process group."""
        import signal

        for proc in reversed(self.procs):
            if proc.poll() is None:
                proc.terminate()
        for proc in reversed(self.procs):
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                pass
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            proc.wait()
        shutil.rmtree(self.root, ignore_errors=True)


def cluster_figures(tmp: Path, envs_per_actor: int, horizon: int, sim_threads: int, measured_steps: int,
                    ray_bin: Path | None = None) -> dict[str, Any]:
    """The 2-actor setting on a 2-node cluster of ``sim_threads`` CPUs per node started here (so each node
    holds one actor); a cluster that does not start is a string figure, ``scaling_cluster_error``."""
    cluster, joined = None, False
    try:
        cluster = LocalCluster(sim_threads, ray_bin)
        joined = not ray.is_initialized()
        cluster.join(2, NODE_START_TIMEOUT)
        records = _train(tmp, "cluster", CLUSTER_ACTORS, envs_per_actor, horizon, sim_threads, measured_steps,
                         address=cluster.address)
        return {"scaling_cluster_2_nodes_env_steps_per_s": steady_rate(records),
                "scaling_cluster_2_nodes_actor_nodes": min(r["actor_nodes"] for r in records),
                "scaling_cluster_2_nodes_cpus_per_node": sim_threads}
    except Exception as exc:  # reported as a figure: the local figures stand without it
        return {"scaling_cluster_error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"}
    finally:
        if joined and ray.is_initialized():
            ray.shutdown()
        if cluster is not None:
            cluster.stop()


def run_benchmark(seconds: float = 2.0, actor_counts: tuple[int, ...] = ACTOR_COUNTS, batch_envs: int = BATCH_ENVS,
                  horizon: int = HORIZON, cluster: bool = True, cores: int | None = None) -> dict[str, Any]:
    """Flat dict. For each actor count K: ``scaling_K_actors_env_steps_per_s`` (the default preset's training
    env steps/s, a real Trainer, overlap on, steady-state steps of its metrics.jsonl: the first SKIP and the
    last, checkpointing, step left out), ``scaling_K_actors_over_1`` (against 1 actor) and
    ``scaling_K_actors_sim_threads`` (physics threads per actor: cores // K, at least 1). The batch stays
    ``batch_envs`` x ``horizon`` (envs_per_actor = batch_envs // K). With ``cluster``, the 2-actor setting on
    a 2-node Ray cluster started on this machine (``scaling_cluster_2_nodes_*``, ``actor_nodes`` from the
    records), or ``scaling_cluster_error``. ``2 x seconds`` measured learner steps per setting (at least 3).
    The learner runs in this process on one thread beside the actors, as in a real run."""
    cores = cores or available_cores()
    measured_steps = max(3, math.ceil(STEPS_PER_SECOND * seconds))
    figures: dict[str, Any] = {"scaling_cores": cores, "scaling_batch_transitions": batch_envs * horizon,
                               "scaling_measured_steps": measured_steps}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        # One local Ray for the local settings (each Trainer joins it), with CPUs for the largest.
        started = start_ray(num_cpus=max([2] + [k * sim_threads_for(k, cores) for k in actor_counts]))
        try:
            for k in actor_counts:
                threads = sim_threads_for(k, cores)
                records = _train(tmp, f"actors-{k}", k, batch_envs // k, horizon, threads, measured_steps)
                figures[f"scaling_{k}_actors_sim_threads"] = threads
                figures[f"scaling_{k}_actors_env_steps_per_s"] = steady_rate(records)
        finally:
            if started:
                ray.shutdown()
        if cluster:
            figures.update(cluster_figures(tmp, batch_envs // CLUSTER_ACTORS, horizon,
                                           sim_threads_for(CLUSTER_ACTORS, cores), measured_steps))
    one = figures.get("scaling_1_actors_env_steps_per_s")
    if one:
        for k in actor_counts:
            figures[f"scaling_{k}_actors_over_1"] = figures[f"scaling_{k}_actors_env_steps_per_s"] / one
        if "scaling_cluster_2_nodes_env_steps_per_s" in figures:
            figures["scaling_cluster_2_nodes_over_1"] = figures["scaling_cluster_2_nodes_env_steps_per_s"] / one
    return figures
