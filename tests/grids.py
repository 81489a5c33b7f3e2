"""One-run grid files for the tests that start `phased-amp experiment` on a single tiny run."""


def one_run_grid(iterations: int, *, horizon: int = 16, minibatch: int = 64) -> str:
    """A grid of one configuration, `baseline` (fixed 0.5 / 0.5), on walk, seed 0: its run is
    `baseline-walk-s0` under budget `smoke`, 4 envs x ``horizon`` steps a learner step."""
    return f"""name = "one-run"
description = "one tiny run"
motions = ["walk"]
seeds = [0]
eval_episodes = 1

[configurations.baseline]
settings = {{ "balancer.schedule" = "fixed" }}

[budgets.smoke]
iterations = {iterations}
settings = {{ "run.envs_per_actor" = 4, "run.horizon" = {horizon}, "ppo.minibatch_size" = {minibatch}, "amp.disc_minibatch_size" = {minibatch} }}
judge = {{ envs = 2, steps = 10, updates = 2, minibatch = 16 }}
"""
