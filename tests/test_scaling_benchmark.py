"""`bench scaling` (training env steps/s with 1, 2, 4 actors and on a 2-node cluster), `bench runs_at_once`
(one run alone against two training together) and `bench projection`
(the paper budget's wall time on N nodes from measured rates): the arithmetic by hand, the parts at tiny sizes."""
import math
from pathlib import Path

import pytest

from benchmarks.projection import projected_seconds, projection
from benchmarks.scaling import cluster_figures, sim_threads_for, steady_rate


def test_projected_seconds_by_hand():
    # learner 4 s a step, one actor samples the step's batch in 2 s, 10,000 steps
    assert projected_seconds(4.0, 2.0, nodes=1) == pytest.approx(60_000)           # 10,000 x (4 + 2)
    assert projected_seconds(4.0, 2.0, nodes=2) == pytest.approx(50_000)           # 10,000 x (4 + 1)
    assert projected_seconds(4.0, 2.0, nodes=8) == pytest.approx(42_500)           # 10,000 x (4 + 0.25)
    assert projected_seconds(4.0, 2.0, nodes=1, overlapped=True) == pytest.approx(40_000)  # max(4, 2)
    # sampling-bound: learner 1 s, sampling 8 s
    assert projected_seconds(1.0, 8.0, nodes=2, overlapped=True) == pytest.approx(40_000)  # max(1, 4)
    assert projected_seconds(1.0, 8.0, nodes=8, overlapped=True) == pytest.approx(10_000)  # max(1, 1)
    assert projected_seconds(1.0, 8.0, nodes=4, steps=100) == pytest.approx(300)          # 100 x (1 + 2)


def test_projection_figures_are_hours_per_node_count():
    figures = projection("paper", 4.0, 2.0, nodes=(1, 4))
    assert figures == pytest.approx({"projection_paper_1_nodes_sync_hours": 60_000 / 3600,
                                     "projection_paper_1_nodes_overlapped_hours": 40_000 / 3600,
                                     "projection_paper_4_nodes_sync_hours": 45_000 / 3600,
                                     "projection_paper_4_nodes_overlapped_hours": 40_000 / 3600})


@pytest.mark.parametrize("args", [(4.0, 2.0, 0), (-1.0, 2.0, 1), (4.0, -2.0, 1)])
def test_projected_seconds_refuses_impossible_input(args):
    with pytest.raises(ValueError, match="nodes"):
        projected_seconds(*args)


def test_steady_rate_leaves_out_the_first_steps_and_the_checkpointing_last():
    records = [{"env_steps": 100 * (i + 1), "iteration_seconds": s} for i, s in enumerate([9.0, 5.0, 1.0, 1.0, 2.0, 7.0])]
    # steps 2, 3, 4: 300 env steps in 4 s
    assert steady_rate(records, skip=2) == pytest.approx(75.0)
    assert steady_rate(records, skip=0) == pytest.approx(500 / 18.0)
    with pytest.raises(ValueError, match="6 metrics records"):
        steady_rate(records, skip=5)


def test_sim_threads_fill_the_cores_where_possible():
    assert [sim_threads_for(k, 2) for k in (1, 2, 4)] == [2, 1, 1]
    assert [sim_threads_for(k, 16) for k in (1, 2, 4)] == [16, 8, 4]


def test_scaling_part_at_tiny_sizes(ray_local, tmp_path):
    from benchmarks.scaling import run_benchmark

    figures = run_benchmark(seconds=0.1, actor_counts=(1, 2), batch_envs=4, horizon=8, cluster=False, cores=2)
    assert figures["scaling_batch_transitions"] == 32 and figures["scaling_measured_steps"] == 3
    assert figures["scaling_1_actors_sim_threads"] == 2 and figures["scaling_2_actors_sim_threads"] == 1
    for k in (1, 2):
        rate = figures[f"scaling_{k}_actors_env_steps_per_s"]
        assert math.isfinite(rate) and rate > 0
    assert figures["scaling_1_actors_over_1"] == 1.0
    assert figures["scaling_2_actors_over_1"] == pytest.approx(
        figures["scaling_2_actors_env_steps_per_s"] / figures["scaling_1_actors_env_steps_per_s"])
    assert not any(k.startswith("scaling_cluster") for k in figures)


def test_a_cluster_that_does_not_start_is_a_string_figure(tmp_path):
    before = set(Path("/tmp").glob("ray-scale-*"))
    figures = cluster_figures(tmp_path, envs_per_actor=2, horizon=8, sim_threads=1, measured_steps=3,
                              ray_bin=tmp_path / "no-such-ray")
    assert list(figures) == ["scaling_cluster_error"]
    assert figures["scaling_cluster_error"].startswith("FileNotFoundError: ") and "no-such-ray" in figures["scaling_cluster_error"]
    assert set(Path("/tmp").glob("ray-scale-*")) == before  # its temp dir is gone


def test_projection_part_at_tiny_sizes():
    from benchmarks.projection import run_benchmark

    figures = run_benchmark(seconds=0.05, presets=("default",))
    learner_s = figures["projection_default_learner_seconds_per_step"]
    sampling_s = figures["projection_default_sampling_seconds_per_step_1_actor"]
    assert learner_s > 0 and sampling_s > 0 and figures["projection_default_broadcast_mb"] > 0
    assert figures["projection_default_batch_transitions"] == 4096
    assert figures["projection_default_8_nodes_sync_hours"] == pytest.approx(
        10_000 * (learner_s + sampling_s / 8) / 3600)
    assert figures["projection_default_2_nodes_overlapped_hours"] == pytest.approx(
        10_000 * max(learner_s, sampling_s / 2) / 3600)


def test_the_bf16_update_difference_is_zero_for_fp32_and_measured_for_bf16():
    import torch

    from benchmarks.learner import _sizes, update_difference
    from learner.app.config import preset_config

    cfg = preset_config("default", iterations=10).with_settings(
        ["run.envs_per_actor=4", "run.horizon=8", "ppo.minibatch_size=16", "amp.disc_minibatch_size=16"])
    sizes = _sizes(cfg)
    fp32 = update_difference(cfg, sizes, None)
    assert fp32["policy"] == 0.0 and fp32["discriminator"] == 0.0  # the same start and order: no spread
    assert fp32["policy_reshuffled"] > 0 and fp32["discriminator_reshuffled"] > 0  # another order: some
    bf16 = update_difference(cfg, sizes, torch.bfloat16)
    assert set(bf16) == set(fp32) and all(0 < v < 100 for v in bf16.values()), bf16
    assert bf16["policy_reshuffled"] == fp32["policy_reshuffled"]  # the reference does not depend on dtype


def test_runs_at_once_part_at_tiny_sizes(ray_local):
    from benchmarks.runs_at_once import run_benchmark

    figures = run_benchmark(seconds=0.1, settings=((1, 2), (2, 1)), envs_per_actor=4, horizon=8)
    assert figures["runs_at_once_measured_steps"] == 3 and figures["runs_at_once_batch_transitions"] == 32
    alone, pair = figures["runs_at_once_1_sim_threads_2_env_steps_per_s"], figures["runs_at_once_2_sim_threads_1_env_steps_per_s"]
    each = [figures[f"runs_at_once_2_sim_threads_1_run_{i}_env_steps_per_s"] for i in (0, 1)]
    assert all(math.isfinite(r) and r > 0 for r in [alone, *each])
    assert pair == pytest.approx(sum(each))  # the throughput is the runs' rates together
    assert figures["runs_at_once_1_sim_threads_2_over_alone"] == 1.0
    assert figures["runs_at_once_2_sim_threads_1_over_alone"] == pytest.approx(pair / alone)
