"""The frontier grid (experiments/frontier.toml) and its report: grid-wide settings, the frontier table
and placement sentence, and frontier.png, from per-run results of result.json's shape."""
import json
import math
from pathlib import Path

import pytest

from learner.app.config import ConfigError
from learner.app.experiments.frontier import axis_limits, dominates, frontier_figure, frontier_markdown, frontier_points
from learner.app.experiments.grid import load_grid
from learner.app.experiments.report import results_markdown, table_rows

ROOT = Path(__file__).resolve().parents[1]
FRONTIER = ROOT / "experiments" / "frontier.toml"
FIXED = {"fixed-0.2": 0.2, "fixed-0.35": 0.35, "fixed-0.5": 0.5, "fixed-0.65": 0.65, "fixed-0.8": 0.8}


def test_the_frontier_grid_runs_five_fixed_weights_and_the_phased_balancer_on_the_location_task():
    for budget, iterations, seeds in (("smoke", 6, (0,)), ("cpu", 6000, (0, 1))):
        grid = load_grid(FRONTIER, budget)
        assert grid.iterations == iterations and grid.seeds == seeds and grid.motions == ("locomotion",)
        assert grid.figures == ("frontier",) and grid.probe_episodes == (1 if budget == "smoke" else 24)
        assert [c.name for c in grid.configurations] == [*FIXED, "phased"]
        assert len(grid.runs) == 6 * len(seeds)
        for r in grid.runs:
            b, env = r.config.balancer, r.config.env
            assert (env.task_form, env.target_timeout_seconds) == ("location", 5.0)  # the grid's settings
            if r.configuration == "phased":
                assert (b.schedule, b.alpha) == ("phased", 0.9)
            else:
                assert (b.schedule, b.fixed_task_weight) == ("fixed", FIXED[r.configuration])
        assert grid.eval_episodes == (2 if budget == "smoke" else 20)


def test_grid_settings_come_before_a_configuration_s_and_bad_figures_are_refused(tmp_path):
    path = tmp_path / "grid.toml"
    text = FRONTIER.read_text()
    path.write_text(text.replace('settings = { "balancer.schedule" = "phased", "balancer.alpha" = 0.9 }',
                                 'settings = { "balancer.schedule" = "phased", "env.target_timeout_seconds" = 2.0 }'))
    grid = load_grid(path, "smoke")
    timeouts = {r.configuration: r.config.env.target_timeout_seconds for r in grid.runs}
    assert timeouts == {**{name: 5.0 for name in FIXED}, "phased": 2.0}
    path.write_text(text.replace('figures = ["frontier"]', 'figures = ["frontier", "spiral"]'))
    with pytest.raises(ConfigError, match=r"figures = \['frontier', 'spiral'\]: expected a list of \['frontier'\]"):
        load_grid(path, "smoke")
    path.write_text(text.replace('"env.task_form" = "location"', '"env.task_form" = "nosuch"'))
    with pytest.raises(ConfigError, match="run fixed-0.2-locomotion-s0.*task_form"):
        load_grid(path, "smoke")
    path.write_text(text.replace('"env.task_form" = "location"', '"task_form" = "location"'))
    with pytest.raises(ConfigError, match="settings: 'task_form' is not SECTION.FIELD"):
        load_grid(path, "smoke")


def _result(name: str, configuration: str, seed: int, pose: float, targets: float, w_task: float) -> dict:
    """A run's result.json as run_task.train_and_evaluate writes it (the fields the report reads)."""
    probe = {d: {"targets_per_episode": targets * k, "fall_rate": 0.5, "episodes": 6}
             for d, k in (("ahead", 2.0), ("side", 1.0), ("behind", 0.5))}
    return {"name": name, "configuration": configuration, "motion": "locomotion", "seed": seed, "resumed": False,
            "training": {"steps": 6000, "env_steps": 24_576_000, "train_seconds": 6000.0, "env_steps_per_s": 4096.0,
                         "disc_agent_acc_last10": 0.99, "disc_demo_acc_last10": 0.99, "disc_loss_last10": 0.2,
                         "style_reward_last10": 0.3,
                         "final_weights": {"w_task": w_task, "w_style": 1 - w_task, "w_task_scheduled": w_task,
                                           "w_style_scheduled": 1 - w_task, "phase": "adaptive"},
                         "episode_length_150_after_env_steps": None, "episode_length_270_after_env_steps": None},
            "eval": {"disc_reward": 0.4, "pose_error": pose, "pose_error_position": pose, "pose_error_rotation": pose,
                     "pose_error_joint": pose, "task_completion": {"targets_per_episode": targets,
                                                                   "no_fall_share": 0.5},
                     "targets_per_episode": targets, "no_fall_share": 0.5, "fall_rate": 0.5,
                     "forward_speed_mean": 0.8, "speed_ratio": 0.7, "episodes": 20, "direction_probe": probe}}


def _results(grid, phased: tuple[float, float], spread: float = 0.002) -> dict:
    """Fixed weights on a convex trade-off (more task weight: more targets, a higher pose error); the
    phased runs at ``phased`` (pose error, targets); the two seeds ``spread`` apart."""
    out = {}
    for spec in grid.runs:
        sign = 1 if spec.seed == 0 else -1
        if spec.configuration == "phased":
            pose, targets, w = phased[0], phased[1], 0.45
        else:
            w = FIXED[spec.configuration]
            pose, targets = 0.05 + 0.1 * w, 2.0 * w ** 0.5
        out[spec.name] = _result(spec.name, spec.configuration, spec.seed, pose + sign * spread,
                                 targets + sign * 10 * spread, w)
    return out


def test_a_dominated_balancer_is_named_dominated_with_its_dominating_fixed_weights():
    grid = load_grid(FRONTIER, "cpu")
    # fixed-0.5 has pose error 0.100, 1.41 targets: the phased point is worse on both
    results = _results(grid, phased=(0.11, 1.2))
    points = frontier_points(grid, results, "locomotion")
    assert [p.configuration for p in points] == [*FIXED, "phased"]
    phased = points[-1]
    assert phased.task_weight is None and phased.targets[2] == 2 and len(phased.runs) == 2
    assert phased.pose[0] == pytest.approx(0.11) and math.isfinite(phased.pose[1])
    assert [p.configuration for p in points if dominates(p, phased)] == ["fixed-0.5"]
    text = "\n".join(frontier_markdown(grid, results))
    assert "| fixed-0.5 | 0.50 | 2 | 1.41 ± 0.25 | 0.100 ± 0.025 | 0.50 ± 0.00 | 2.83 / 1.41 / 0.71 |" in text
    assert ("`phased` (1.20 targets per episode, pose error 0.110) is dominated: `fixed-0.5` (1.41 targets per "
            "episode, pose error 0.100) has more targets per episode and a lower pose error; its 95 % intervals "
            "overlap those of `fixed-0.5` on both axes (these seeds do not separate them).") in text
    # the seeds far closer together: the intervals separate
    text = "\n".join(frontier_markdown(grid, _results(grid, phased=(0.11, 1.2), spread=0.0001)))
    assert "is dominated: `fixed-0.5`" in text and "intervals overlap those of `fixed-0.5` on neither axis." in text


def test_a_balancer_above_the_fixed_line_lies_on_the_frontier_between_its_neighbours():
    grid = load_grid(FRONTIER, "cpu")
    # between fixed-0.5 (0.100, 1.41) and fixed-0.65 (0.115, 1.61), above the line joining them
    results = _results(grid, phased=(0.108, 1.58))
    text = "\n".join(frontier_markdown(grid, results))
    assert ("`phased` (1.58 targets per episode, pose error 0.108) lies on the frontier between `fixed-0.5` (1.41 "
            "targets per episode, pose error 0.100) and `fixed-0.65` (1.61 targets per episode, pose error 0.115), "
            "above the straight line joining them; its 95 % intervals overlap those of `fixed-0.5` and "
            "`fixed-0.65` on both axes (these seeds do not separate them).") in text
    assert "; it dominates" not in text  # every fixed weight with a higher pose error has more targets
    # better than every fixed weight on pose error, with fewer targets than the least task-heavy one
    text = "\n".join(frontier_markdown(grid, _results(grid, phased=(0.05, 0.5), spread=0.0001)))
    assert ("lies on the frontier with a lower pose error than any fixed weight, and fewer targets per episode "
            "than `fixed-0.2` (0.89 targets per episode, pose error 0.070); its 95 % intervals overlap "
            "those of `fixed-0.2` on neither axis.") in text
    # one seed each: no intervals, and it says so; fixed-0.2 and fixed-0.35 dominated by the balancer
    one = {k: v for k, v in _results(grid, phased=(0.068, 1.3)).items() if k.endswith("-s0")}
    text = "\n".join(frontier_markdown(grid, one))
    assert "| phased | phased | 1 |" in text
    assert "; it dominates `fixed-0.2` and `fixed-0.35` (more targets per episode and a lower pose error)" in text
    assert "; with one run of it or of `fixed-0.5`, there are no intervals to compare." in text
    # as many targets as the most task-heavy fixed weight, at a higher pose error: a tie, said as one
    phased = one["phased-locomotion-s0"]["eval"]
    phased["targets_per_episode"] = one["fixed-0.8-locomotion-s0"]["eval"]["targets_per_episode"]
    phased["pose_error"] = 0.2
    text = "\n".join(frontier_markdown(grid, one))
    assert ("lies on the frontier with as many targets per episode as the best fixed weight, at a higher pose "
            "error than `fixed-0.8` (1.81 targets per episode, pose error 0.132)") in text
    # no configuration reaches a target (a short run): the means cannot place it, and the sentence says why
    for r in one.values():
        r["eval"]["targets_per_episode"] = 0.0
    assert ("`phased` cannot be placed on a frontier: it and every fixed weight have the same mean targets per "
            "episode (0.00), so only the pose error tells them apart (0.200 against 0.072 to 0.132 for the fixed "
            "weights).") in "\n".join(frontier_markdown(grid, one))


def test_the_report_carries_the_frontier_section_and_draws_frontier_png(tmp_path):
    grid = load_grid(FRONTIER, "cpu")
    results = _results(grid, phased=(0.108, 1.58))
    del results["fixed-0.8-locomotion-s1"]  # a run not finished yet
    curves = {name: [{"progress": 0.5, "w_task": 0.4}, {"progress": 0.9, "w_task": 0.5}] for name in results}
    md = results_markdown(grid, table_rows(grid, results), results, {"command": "test"}, None, (),
                          frontier_markdown(grid, results, curves))
    assert md.index("## The frontier") < md.index("## Runs")
    assert "| phased | phased (applied mean 0.45) | 2 |" in md and "| fixed-0.8 | 0.80 | 1 |" in md
    assert "`frontier.png`" in md and "lies on the frontier between" in md
    path = frontier_figure(grid, results, tmp_path / "frontier.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 20_000
    # no finished run: the figure is still drawn and the section says so
    frontier_figure(grid, {}, tmp_path / "empty.png")
    assert "`phased` has no finished run with both targets per episode and pose error yet." in \
        "\n".join(frontier_markdown(grid, {}))


def test_the_figure_s_axes_span_the_runs_not_two_seed_intervals_and_stay_non_negative():
    grid = load_grid(FRONTIER, "cpu")
    results = _results(grid, phased=(0.09, 2.05))
    results["fixed-0.5-locomotion-s1"]["eval"]["targets_per_episode"] = 0.1  # seeds far apart: a wide interval
    points = frontier_points(grid, results, "locomotion")
    wide = next(p for p in points if p.configuration == "fixed-0.5")
    assert wide.targets[0] - wide.targets[1] < 0  # its 95 % interval reaches below zero
    (x0, x1), (y0, y1) = axis_limits(points)
    runs = [r for p in points for r in p.runs]
    assert x0 >= 0 and y0 >= 0
    assert all(x0 < x < x1 and y0 < y < y1 for x, y in runs)
    assert y1 < wide.targets[0] + wide.targets[1]  # the interval is cut at the axis, not spanned
    assert axis_limits(frontier_points(grid, {}, "locomotion")) is None


def test_an_experiment_folder_of_finished_runs_gets_frontier_png_and_its_section(tmp_path):
    """The runner's report on a folder of run results (no training: every run finished, the judge kept)."""
    from learner.app.experiments.run_task import curves_csv
    from learner.app.experiments.runner import run_experiment

    grid = load_grid(FRONTIER, "cpu")
    out = tmp_path / "frontier-cpu"
    results = _results(grid, phased=(0.11, 1.2))
    for name, result in results.items():
        folder = out / "runs" / name
        folder.mkdir(parents=True)
        (folder / "result.json").write_text(json.dumps(result))
        (folder / "curves.csv").write_text(curves_csv([{"step": 0, "progress": 0.0, "w_task": 0.5, "disc_loss": 0.3},
                                                       {"step": 1, "progress": 0.5, "w_task": 0.3, "disc_loss": 0.2}]))
    judge = {"locomotion": {"runs": {n: {"agent_acc": 1.0, "logit": -1.0, "reward": 0.1} for n in results},
                            "demo": {"agent_acc": 0.0, "demo_acc": 1.0, "logit": 1.0, "reward": 0.9},
                            "samples": {"per_run_scored": 120, "pooled_agent": 1440}, "settings": grid.judge}}
    (out / "judge.json").write_text(json.dumps(judge))
    lines = []
    assert run_experiment(FRONTIER, "cpu", out, command="test", log=lines.append, report_only=True) == 0, lines
    assert (out / "frontier.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert str(out / "frontier.png") in lines[-1]
    md = (out / "results.md").read_text()
    assert "| phased | phased (applied mean 0.40) | 2 |" in md and "`phased` (1.20 targets per episode" in md
    assert "is dominated: `fixed-0.5`" in md and md.index("## The frontier") < md.index("## Runs")
    assert "- every configuration: `env.task_form=location`, `env.target_timeout_seconds=5.0`\n" in md


def test_results_md_names_the_command_for_the_whole_grid_beside_a_call_that_picked_runs():
    from learner.app.experiments.report import whole_grid_command

    grid = load_grid(FRONTIER, "cpu")
    last = ("phased-amp experiment experiments/frontier.toml --budget cpu --out 'my results' "
            "--only fixed-0.8-locomotion-s0 --max-runs=1 --report-only --parallel 1")
    whole = "phased-amp experiment experiments/frontier.toml --budget cpu --out 'my results' --parallel 1"
    assert whole_grid_command(last) == whole
    md = results_markdown(grid, [], {}, {"command": last}, None)
    assert f"- command (trains or resumes every run, then writes this report): `{whole}`" in md
    assert f"- last call: `{last}`" in md
    md = results_markdown(grid, [], {}, {"command": whole}, None)
    assert "last call" not in md and whole in md
