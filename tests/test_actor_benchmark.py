"""The actor benchmark (`phased-amp bench actors`): it measures the default preset's actor, its figures
are consistent with each other, and the physics replay takes only valid recorded states. Speed itself
is not asserted (the machine running the suite is shared)."""
import numpy as np
import pytest

from benchmarks import actors as benchmark
from benchmarks.physics import PhysicsReplay
from actors.sim_model import prepare_model
from actors.env_config import EnvConfig


def test_physics_replay_rejects_states_of_the_wrong_size():
    model = prepare_model(EnvConfig())
    with pytest.raises(ValueError, match="states must be"):
        PhysicsReplay(model, np.zeros((4, 3)), substeps=4)
    with pytest.raises(ValueError, match="states must be"):
        PhysicsReplay(model, np.zeros((0, 10)), substeps=4)


def test_actor_benchmark_figures_are_consistent(ray_local):
    r = benchmark.run_benchmark(seconds=0.3, rounds=2)
    assert all(isinstance(v, float) and np.isfinite(v) for v in r.values())
    n, substeps = benchmark.NUM_ENVS, EnvConfig().substeps
    physics_s = n * substeps / r["physics_actor_states_mj_steps_per_s"]
    assert r["physics_ms_per_control_step"] == pytest.approx(physics_s * 1e3)
    assert r["limit_control_steps_per_s"] == pytest.approx(n / (physics_s + r["net_ms_per_control_step"] / 1e3))
    assert r["actor_efficiency_random_action_states"] == pytest.approx(
        r["actor_control_steps_per_s"] / r["limit_random_action_states_control_steps_per_s"])
    # Medians of per-round ratios lie within their rounds' range.
    assert r["actor_efficiency_min"] <= r["actor_efficiency"] <= r["actor_efficiency_max"]
    assert r["scaling_2_actors_min"] <= r["scaling_2_actors"] <= r["scaling_2_actors_max"]
    assert r["rounds"] == 2
    # How fast the actor is against the limit is the benchmark's figure to read, not a bound to assert:
    # short rounds on a shared machine are too noisy for one.
    assert r["actor_efficiency"] > 0 and r["actor_physics_ms_per_control_step"] > 0
