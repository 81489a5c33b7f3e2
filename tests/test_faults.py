"""Fault tolerance on a real Ray: a rollout actor SIGKILLed mid-run is recreated and its batch sampled
again, with every transition counted once by the learner, PPO and the balancer; actors that keep dying
stop the run with a checkpoint; a report the learner never received is not counted twice."""
import os
import signal
import statistics
import time

import ray

from learner.app import config as config_module
from learner.app.checkpoint import latest_checkpoint, load_checkpoint
from learner.app.cli import main
from learner.app.config import preset_config
from learner.app.monitoring import read_metrics
from learner.app.trainer import Trainer
from protocol.messages import decode_weights

# Synchronous sampling: the kills below are timed by the step whose batch is asked for, which with overlap
# (the default) is asked for during the step before.
SMALL = dict(envs_per_actor=4, horizon=16, update_interval=2, overlap=False)


def _kill_at(trainer: Trainer, step: int, actor: int) -> dict:
    """SIGKILL actor ``actor``'s process right after step ``step``'s batches were asked for (mid-sample)."""
    submit, killed = trainer._submit, {}

    def submit_then_kill(broadcast_ref):
        pending = submit(broadcast_ref)
        if trainer.step == step and not killed:
            killed.update(pid=trainer.actor_pids()[actor], at=time.perf_counter())
            os.kill(killed["pid"], signal.SIGKILL)
        return pending

    trainer._submit = submit_then_kill
    return killed


def _record_updates(trainer: Trainer) -> list:
    """What PPO trained on, per update: (actor_id, seq, transitions) of each batch."""
    update, seen = trainer.algorithm.update, []

    def recording_update(batches, weights):
        seen.append([(b["actor_id"], b["seq"], b["task_rewards"].size) for b in batches])
        return update(batches, weights)

    trainer.algorithm.update = recording_update
    return seen


def test_a_killed_actor_is_recreated_and_every_transition_counted_once(ray_local, tmp_path, capsys):
    iterations, per_batch = 8, SMALL["envs_per_actor"] * SMALL["horizon"]
    cfg = preset_config("default", iterations=iterations, actors=2, checkpoint_every=100, seed=4,
                        out=str(tmp_path / "run"), **SMALL)
    trainer = Trainer(cfg, tmp_path / "run")
    try:
        first_pids = trainer.actor_pids()
        killed = _kill_at(trainer, step=3, actor=1)
        updates = _record_updates(trainer)
        summary = trainer.train()
        stats = ray.get(trainer.balancer.handle.stats.remote())
        registry = trainer.metrics.registry
        restarts_total = registry.get_sample_value("phased_amp_learner_actor_restarts_total")
        per_actor = [registry.get_sample_value("phased_amp_actor_restarts_total", {"actor": f"actor-{i}"})
                     for i in range(2)]
        new_pids = trainer.actor_pids()
    finally:
        trainer.close()
    out = capsys.readouterr().out
    assert killed and killed["pid"] == first_pids[1]
    assert new_pids[0] == first_pids[0] and new_pids[1] != first_pids[1]
    assert summary["steps"] == iterations and summary["gave_up"] is None and summary["actor_restarts"] == 1
    assert "actor-1 lost on node" in out and "recreated on node" in out
    assert "1 restart(s)" in out.splitlines()[-1]  # the status line says so

    records = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert [r["step"] for r in records] == list(range(iterations))  # each step once
    assert [r["actor_restarts"] for r in records] == [0, 0, 0] + [1] * (iterations - 3)
    assert restarts_total == 1.0 and per_actor == [0.0, 1.0]
    # The learner, PPO and the balancer count the same transitions: every update trained on both
    # actors' batches, each report number once, and the lost batch was sampled again, not skipped.
    assert summary["env_steps"] == records[-1]["env_steps"] == iterations * 2 * per_batch
    assert [sorted(a for a, _, _ in u) for u in updates] == [["actor-0", "actor-1"]] * iterations
    assert sum(n for u in updates for _, _, n in u) == summary["env_steps"]
    for actor in ("actor-0", "actor-1"):
        assert [seq for u in updates for a, seq, _ in u if a == actor] == list(range(1, iterations + 1))
    assert stats["reports_accepted"] == 2 * iterations
    assert stats["transitions_reported"] == summary["env_steps"]
    assert stats["reports_missing"] == 0
    assert load_checkpoint(latest_checkpoint(tmp_path / "run"))["actor_restarts"] == [0, 1]
    normal = statistics.median(r["iteration_seconds"] for r in records if r["step"] != 3)
    print(f"\nkilled actor-1 (pid {killed['pid']}) mid-sample at step 3: step 3 took "
          f"{records[3]['iteration_seconds']:.2f} s (median step {normal:.2f} s), {per_batch} transitions "
          f"resampled, 0 lost")


def test_with_overlap_an_actor_killed_sampling_the_next_batch_is_recreated_and_nothing_is_counted_twice(
        ray_local, tmp_path):
    """Overlapped sampling (the default preset's): the kill lands while step 3's update runs and the actors
    sample step 4's batch; the recreated actor samples that batch again with the policy it was asked for."""
    iterations, per_batch = 8, SMALL["envs_per_actor"] * SMALL["horizon"]
    cfg = preset_config("default", iterations=iterations, actors=2, checkpoint_every=100, seed=4,
                        out=str(tmp_path / "run"), **{**SMALL, "overlap": True})
    trainer = Trainer(cfg, tmp_path / "run", quiet=True)
    try:
        first_pids = trainer.actor_pids()
        killed = _kill_at(trainer, step=3, actor=0)
        updates = _record_updates(trainer)
        summary = trainer.train()
        stats = ray.get(trainer.balancer.handle.stats.remote())
        new_pids = trainer.actor_pids()
    finally:
        trainer.close()
    assert killed and killed["pid"] == first_pids[0] and new_pids[0] != first_pids[0]
    assert summary["steps"] == iterations and summary["gave_up"] is None and summary["actor_restarts"] == 1
    records = read_metrics(tmp_path / "run" / "metrics.jsonl")
    assert [r["step"] for r in records] == list(range(iterations))
    assert [r["actor_restarts"] for r in records] == [0] * 4 + [1] * (iterations - 4)  # found at step 4
    assert all(r["policy_lag"] == 1 for r in records[1:])  # still overlapped after the restart
    assert summary["env_steps"] == iterations * 2 * per_batch
    for actor in ("actor-0", "actor-1"):
        assert [seq for u in updates for a, seq, _ in u if a == actor] == list(range(1, iterations + 1))
    assert stats["reports_accepted"] == 2 * iterations and stats["reports_missing"] == 0
    assert stats["transitions_reported"] == summary["env_steps"]


def test_a_report_whose_batch_never_reached_the_learner_is_not_counted_twice(ray_local, tmp_path):
    """The actor reported a batch to the balancer and died before the learner got it: its replacement
    numbers its reports from the last batch the learner received, so the resampled batch's report is a
    duplicate and the balancer's count stays that of the trained batches."""
    cfg = preset_config("default", iterations=5, actors=2, checkpoint_every=100, seed=6,
                        out=str(tmp_path / "run"), **SMALL)
    trainer = Trainer(cfg, tmp_path / "run", quiet=True)
    try:
        trainer.train(until=2)
        weights = decode_weights(ray.get(trainer.balancer.handle.latest.remote()))
        orphan = ray.get(trainer.pool.actors[0].sample.remote(trainer._broadcast(weights, trainer.step)))
        assert ray.get(orphan.ack).outcome == "accepted"  # applied by the balancer, never trained on
        os.kill(trainer.actor_pids()[0], signal.SIGKILL)
        summary = trainer.train()
        stats = ray.get(trainer.balancer.handle.stats.remote())
    finally:
        trainer.close()
    assert summary["steps"] == 5 and summary["actor_restarts"] == 1
    assert stats["reports_accepted"] == 2 * 5
    assert stats["reports_duplicate"] == 1
    assert stats["transitions_reported"] == summary["env_steps"] == 5 * 2 * 4 * 16


def test_actors_that_keep_dying_stop_the_run_with_a_checkpoint(ray_local, tmp_path, monkeypatch, capsys):
    # run.max_actor_restarts = 0: the first death still finishes its step, then the run checkpoints and
    # stops with exit status 3.
    preset = config_module.preset_config

    def no_restarts_allowed(*args, **kwargs):
        cfg = preset(*args, **kwargs)
        cfg.run.max_actor_restarts = 0
        return cfg

    monkeypatch.setattr(config_module, "preset_config", no_restarts_allowed)
    init = Trainer.__init__

    def init_then_arm(self, *args, **kwargs):
        init(self, *args, **kwargs)
        _kill_at(self, step=2, actor=0)

    monkeypatch.setattr(Trainer, "__init__", init_then_arm)
    out = tmp_path / "run"
    rc = main(["train", "--iterations", "10", "--actors", "2", "--envs-per-actor", "4", "--horizon", "16",
               "--no-overlap", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 3, err
    lines = [line for line in err.splitlines() if line.startswith("phased-amp train:")]
    assert len(lines) == 1 and "run.max_actor_restarts = 0" in lines[0] and "checkpoint" in lines[0]
    assert [r["step"] for r in read_metrics(out / "metrics.jsonl")] == [0, 1, 2]
    assert latest_checkpoint(out).name == "step-0000003.pt"
    assert load_checkpoint(latest_checkpoint(out))["actor_restarts"] == [1, 0]
    assert not (out / "summary.json").exists()


def test_a_step_that_cannot_finish_stops_without_a_new_checkpoint(ray_local, tmp_path):
    """run.max_actor_restarts = 0 and the replacement dies too, before the step could finish: the run
    stops at once (no checkpoint of a half-sampled step), saying so."""
    cfg = preset_config("default", iterations=6, actors=2, checkpoint_every=100, seed=8, out=str(tmp_path / "run"),
                        **SMALL)
    cfg.run.max_actor_restarts = 0
    trainer = Trainer(cfg, tmp_path / "run", quiet=True)
    try:
        _kill_at(trainer, step=2, actor=1)
        wait_placed, replacements = trainer.pool.wait_placed, []

        def placed_then_killed(indices):
            placements = wait_placed(indices)
            replacements.append(placements[0]["pid"])
            os.kill(placements[0]["pid"], signal.SIGKILL)
            return placements

        trainer.pool.wait_placed = placed_then_killed
        summary = trainer.train()
    finally:
        trainer.close()
    assert len(replacements) == 1  # one restart tried (the step may use it), none after
    assert summary["steps"] == 2 and summary["actor_restarts"] == 1
    assert "actor-1 died again" in summary["gave_up"] and "run.max_actor_restarts = 0" in summary["gave_up"]
    assert "without a new checkpoint (the last is none)" in summary["gave_up"]
    assert [r["step"] for r in read_metrics(tmp_path / "run" / "metrics.jsonl")] == [0, 1]
    assert not (tmp_path / "run" / "checkpoints").exists()


def test_a_balancer_restart_that_fails_is_tried_again(ray_local, tmp_path):
    """The balancer is lost, and so is the service restarted for it (as when Ray places it on a node that is
    being lost too): the learner restarts it once more and the run goes on, every report counted once."""
    cfg = preset_config("default", iterations=5, actors=1, checkpoint_every=100, seed=9, out=str(tmp_path / "run"),
                        **SMALL)
    trainer = Trainer(cfg, tmp_path / "run", quiet=True)
    try:
        trainer.train(until=2)
        start, starts = trainer.balancer._start, []

        def start_one_that_dies_at_once(**kwargs):
            handle = start(**kwargs)
            starts.append(handle)
            if len(starts) == 1:
                ray.kill(handle, no_restart=True)
            return handle

        trainer.balancer._start = start_one_that_dies_at_once
        ray.kill(trainer.balancer.handle, no_restart=True)
        summary = trainer.train()
        stats = ray.get(trainer.balancer.handle.stats.remote())
    finally:
        trainer.close()
    assert len(starts) >= 2 and trainer.balancer.restarts >= 2
    assert summary["steps"] == 5
    assert stats["reports_accepted"] == 5 and stats["transitions_reported"] == summary["env_steps"]


def test_an_actor_that_dies_while_starting_is_one_clear_error(ray_local, tmp_path, monkeypatch):
    import pytest

    from learner.app import rollout_pool
    from learner.app.config import ConfigError

    class _WorkerThatCannotStart:  # defined here, so that Ray ships it by value to the worker
        def __init__(self, **kwargs):
            raise RuntimeError("no MuJoCo on this node (simulated)")

        def placement(self):  # never reached: the constructor fails
            return {}

    monkeypatch.setattr(rollout_pool, "RolloutActor", ray.remote(num_cpus=1, max_restarts=0)(_WorkerThatCannotStart))
    cfg = preset_config("default", iterations=2, actors=1, envs_per_actor=4, horizon=16, out=str(tmp_path / "run"))
    with pytest.raises(ConfigError, match=r"died while starting: .*no MuJoCo on this node \(simulated\)"):
        Trainer(cfg, tmp_path / "run", quiet=True)
