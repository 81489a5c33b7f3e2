"""The physics / env throughput benchmark runs and reports consistent flat floats, the Gymnasium vector
API's figures beside the raw batch's (speed itself is not asserted here: the machine running the suite is
shared)."""
import pytest

from benchmarks.physics import run_benchmark


def test_benchmark_figures_are_consistent():
    r = run_benchmark(seconds=0.4)
    for key in ("physics_mj_steps_per_s", "physics_control_steps_per_s_limit", "env_control_steps_per_s",
                "env_overhead_fraction"):
        assert isinstance(r[key], float)
    assert all(isinstance(v, float) for v in r.values())
    assert r["physics_mj_steps_per_s"] > 1000
    assert r["physics_control_steps_per_s_limit"] == pytest.approx(r["physics_mj_steps_per_s"] / 4)
    assert r["env_overhead_fraction"] == pytest.approx(
        1 - r["env_control_steps_per_s"] / r["physics_control_steps_per_s_limit"])
    assert 0 < r["env_control_steps_per_s"] < 1.2 * r["physics_control_steps_per_s_limit"]
    # The vector figures: the env is the Gymnasium vector env, measured beside the raw batch and a SyncVectorEnv.
    api, raw, sync = (r[f"vector_{k}_control_steps_per_cpu_s"] for k in ("api", "raw_batch", "sync_single_envs"))
    assert min(api, raw, sync) > 0
    assert r["vector_api_over_raw_batch"] == pytest.approx(api / raw)
    assert r["vector_sync_over_batched"] == pytest.approx(sync / api)
    # In CPU time the env cannot beat the engine it runs on (it does the same work and more); the bound is
    # loose because 0.4 s samples on a shared machine move by tens of percent (1.25 seen under load): it
    # catches a figure that counts the wrong steps, not a slow env.
    assert r["vector_api_over_raw_batch"] < 2.0
