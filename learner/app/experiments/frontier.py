"""A grid's task/imitation frontier (``figures = ["frontier"]``): per configuration, targets per episode
against pose error over its runs, where each balancer lands among the fixed task weights (results.md's
section) and ``frontier.png``."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from learner.app.experiments.grid import Grid
from learner.app.experiments.report import format_stat, metric_of
from learner.app.figure_files import pyplot, save_png
from learner.app.stats import mean_ci

POSE = ("eval", "pose_error")
TARGETS = ("eval", "targets_per_episode")
FALLS = ("eval", "fall_rate")
PROBE_DIRECTIONS = ("ahead", "side", "behind")

Stat = tuple[float, float, int]  # mean_ci's (mean, 95 % half-width, n)


@dataclass(frozen=True)
class Point:
    """One configuration on one motion: its runs' (pose error, targets per episode) and their means."""
    configuration: str
    schedule: str
    #: The fixed schedule's task weight; None for a balancer (ema, phased).
    task_weight: float | None
    runs: tuple[tuple[float, float], ...]
    pose: Stat
    targets: Stat
    fall_rate: Stat
    #: The steering probe's targets per episode per direction (empty without a probe).
    probe: dict[str, Stat] = field(default_factory=dict)
    #: The mean task weight a balancer applied over training, over its runs (None without curves).
    applied_task_weight: float | None = None

    @property
    def fixed(self) -> bool:
        return self.task_weight is not None

    @property
    def measured(self) -> bool:
        return math.isfinite(self.pose[0]) and math.isfinite(self.targets[0])


def frontier_points(grid: Grid, results: Mapping[str, Mapping[str, Any]], motion: str,
                    curves: Mapping[str, Sequence[Mapping[str, Any]]] | None = None) -> list[Point]:
    """The points of ``motion``: one per configuration that trains runs of its own (aliases left out),
    fixed weights first in task-weight order, then the balancers in grid order."""
    points = []
    for c in grid.configurations:
        if c.same_as:
            continue
        specs = grid.runs_of(c.name, motion)
        if not specs:
            continue
        balancer = specs[0].config.balancer
        fixed = balancer.schedule == "fixed"
        done = [results[s.name] for s in specs if s.name in results]
        pairs = tuple((p, t) for r in done
                      if (p := metric_of(r, POSE)) is not None and (t := metric_of(r, TARGETS)) is not None)
        probe = {}
        for direction in PROBE_DIRECTIONS:
            values = [v for r in done
                      if (v := metric_of(r, ("eval", "direction_probe", direction, "targets_per_episode"))) is not None]
            if values:
                probe[direction] = mean_ci(values)
        applied = None
        if not fixed and curves:
            weights = [row["w_task"] for s in specs for row in curves.get(s.name, ())
                       if isinstance(row.get("w_task"), (int, float)) and math.isfinite(row["w_task"])]
            applied = sum(weights) / len(weights) if weights else None
        weight = balancer.fixed_task_weight if fixed else None
        if fixed and c.task_weight_from:  # each run's weight was derived when it started: read what it applied
            taken = [w for r in done if (w := metric_of(r, ("training", "final_weights", "w_task"))) is not None]
            weight = sum(taken) / len(taken) if taken else None
        points.append(Point(c.name, balancer.schedule, weight, pairs,
                            mean_ci([p for p, _ in pairs]), mean_ci([t for _, t in pairs]),
                            mean_ci([metric_of(r, FALLS) for r in done]), probe, applied))
    order = {p.configuration: i for i, p in enumerate(points)}
    return sorted(points, key=lambda p: (not p.fixed, p.task_weight or 0.0, order[p.configuration]))


def dominates(a: Point, b: Point) -> bool:
    """Whether ``a``'s means are better on both axes: more targets per episode and a lower pose error."""
    return a.targets[0] > b.targets[0] and a.pose[0] < b.pose[0]


def _overlap(a: Stat, b: Stat) -> bool | None:
    """Whether two 95 % intervals overlap; None where one has none (a single run)."""
    if not (math.isfinite(a[1]) and math.isfinite(b[1])):
        return None
    return abs(a[0] - b[0]) <= a[1] + b[1]


def _where(p: Point) -> str:
    return f"`{p.configuration}` ({p.targets[0]:.2f} targets per episode, pose error {p.pose[0]:.3f})"


def _names(points: Sequence[Point]) -> str:
    names = [f"`{p.configuration}`" for p in points]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _intervals(b: Point, others: Sequence[Point]) -> str:
    """The clause on whether ``b``'s 95 % intervals overlap those of ``others``, and on which axes."""
    kinds: dict[str, list[Point]] = {"both": [], "pose": [], "targets": [], "apart": [], "none": []}
    for o in others:
        on_pose, on_targets = _overlap(b.pose, o.pose), _overlap(b.targets, o.targets)
        kind = ("none" if on_pose is None or on_targets is None else "both" if on_pose and on_targets
                else "pose" if on_pose else "targets" if on_targets else "apart")
        kinds[kind].append(o)
    words = {"both": "overlap those of {} on both axes (these seeds do not separate them)",
             "pose": "overlap those of {} on pose error only",
             "targets": "overlap those of {} on targets per episode only",
             "apart": "overlap those of {} on neither axis"}
    parts = [words[k].format(_names(v)) for k, v in kinds.items() if v and k != "none"]
    text = "; its 95 % intervals " + ", ".join(parts) if parts else ""
    if kinds["none"]:
        text += f"; with one run of it or of {_names(kinds['none'])}, there are no intervals to compare"
    return text


def placement(b: Point, points: Sequence[Point]) -> str:
    """One sentence: where the balancer point ``b`` lands among the fixed-weight points (from the means)."""
    name = f"`{b.configuration}`"
    if not b.measured:
        return f"{name} has no finished run with both targets per episode and pose error yet."
    fixed = [p for p in points if p.fixed and p.measured]
    if not fixed:
        return f"{name} has no fixed-weight configuration with finished runs to be compared with."
    if all(p.targets[0] == b.targets[0] for p in fixed):
        poses = sorted(p.pose[0] for p in fixed)
        return (f"{name} cannot be placed on a frontier: it and every fixed weight have the same mean targets "
                f"per episode ({b.targets[0]:.2f}), so only the pose error tells them apart ({b.pose[0]:.3f} "
                f"against {poses[0]:.3f} to {poses[-1]:.3f} for the fixed weights).")
    above = [p for p in fixed if dominates(p, b)]
    if above:
        return (f"{name} ({b.targets[0]:.2f} targets per episode, pose error {b.pose[0]:.3f}) is dominated: "
                + ", ".join(_where(p) for p in above)
                + f" {'has' if len(above) == 1 else 'each have'} more targets per episode and a lower pose error"
                + _intervals(b, above) + ".")
    below = [p for p in fixed if dominates(b, p)]
    front = [p for p in fixed if p not in below and not any(dominates(q, p) for q in fixed)]
    better_imitation = [p for p in front if p.pose[0] < b.pose[0]]
    more_targets = [p for p in front if p.pose[0] >= b.pose[0] and p.targets[0] > b.targets[0]]
    left = max(better_imitation, key=lambda p: p.pose[0], default=None)
    right = min(more_targets, key=lambda p: p.pose[0], default=None)
    text = f"{name} ({b.targets[0]:.2f} targets per episode, pose error {b.pose[0]:.3f}) lies on the frontier"
    if left and right:
        span = right.pose[0] - left.pose[0]
        line = left.targets[0] + (right.targets[0] - left.targets[0]) * (b.pose[0] - left.pose[0]) / span \
            if span > 0 else max(left.targets[0], right.targets[0])
        side = "above" if b.targets[0] > line else "below" if b.targets[0] < line else "on"
        text += (f" between {_where(left)} and {_where(right)}, {side} the straight line joining them")
    elif left:
        most = "as many targets per episode as the best fixed weight" \
            if any(p.targets[0] == b.targets[0] for p in fixed) else "more targets per episode than any fixed weight"
        text += f" with {most}, at a higher pose error than {_where(left)}"
    elif right:
        least = "a pose error as low as the lowest fixed weight's" \
            if any(p.pose[0] == b.pose[0] for p in fixed) else "a lower pose error than any fixed weight"
        text += f" with {least}, and fewer targets per episode than {_where(right)}"
    else:
        text += ", ahead of every fixed weight (none has more targets per episode or a lower pose error)"
    if below:
        text += f"; it dominates {_names(below)} (more targets per episode and a lower pose error)"
    return text + _intervals(b, [p for p in (left, right) if p] or below) + "."


def frontier_markdown(grid: Grid, results: Mapping[str, Mapping[str, Any]],
                      curves: Mapping[str, Sequence[Mapping[str, Any]]] | None = None) -> list[str]:
    """results.md's frontier section: per motion, the table of the points and one placement sentence per
    balancer configuration."""
    lines = ["", "## The frontier: targets per episode against pose error (`frontier.png`)", "",
             "Per configuration, the mean ± 95 % interval over its runs; a point dominates another when its "
             "means have both more targets per episode and a lower pose error.", ""]
    by_motion = {m: frontier_points(grid, results, m, curves) for m in grid.motions}
    probe = any(p.probe for points in by_motion.values() for p in points)
    for motion, points in by_motion.items():
        if len(grid.motions) > 1:
            lines += [f"### {motion}", ""]
        head = ("| configuration | task weight | runs | targets per episode | pose error | fall rate |"
                + (" probe ahead / side / behind |" if probe else ""))
        lines += [head, "|" + "---|" * (head.count("|") - 1)]
        for p in points:
            if p.fixed:
                weight = f"{p.task_weight:.2f}"
            else:
                weight = p.schedule + (f" (applied mean {p.applied_task_weight:.2f})"
                                       if p.applied_task_weight is not None else "")
            row = (f"| {p.configuration} | {weight} | {p.targets[2]} | "
                   f"{format_stat(p.targets[0], p.targets[1], 2)} | {format_stat(p.pose[0], p.pose[1])} | "
                   f"{format_stat(p.fall_rate[0], p.fall_rate[1], 2)} |")
            if probe:
                row += " " + " / ".join(format_stat(p.probe[d][0], digits=2) if d in p.probe else "-"
                                        for d in PROBE_DIRECTIONS) + " |"
            lines.append(row)
        balancers = [p for p in points if not p.fixed]
        if balancers:
            lines += [""] + [placement(b, points) for b in balancers]
        lines.append("")
    return lines


def frontier_figure(grid: Grid, results: Mapping[str, Mapping[str, Any]], path: Path) -> Path:
    """``frontier.png``: per motion, pose error (x) against targets per episode (y), a small marker per
    run and per configuration its mean with 95 % intervals on both axes, the fixed-weight means joined in
    task-weight order and the balancers drawn apart."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(grid.motions), figsize=(7.5 * len(grid.motions), 5.6), squeeze=False)
    cmap = plt.get_cmap("viridis")
    for ax, motion in zip(axes.flat, grid.motions):
        points = frontier_points(grid, results, motion)
        fixed = [p for p in points if p.fixed and p.measured]
        if len(fixed) > 1:
            ax.plot([p.pose[0] for p in fixed], [p.targets[0] for p in fixed], color="0.6", linestyle="--",
                    linewidth=1, zorder=1, label="fixed weights, in task-weight order")
        for i, p in enumerate(points):
            if p.fixed:
                color, marker, size, z = cmap(0.1 + 0.8 * p.task_weight), "o", 7, 3
                label = f"{p.configuration} (task {p.task_weight:.2f} / style {1 - p.task_weight:.2f})"
            else:
                color, marker, size, z = "tab:red", "*", 16, 4
                label = f"{p.configuration} (balancer: {p.schedule} schedule)"
            if p.runs:
                ax.scatter([r[0] for r in p.runs], [r[1] for r in p.runs], s=30 if p.fixed else 60, color=color,
                           alpha=0.6, marker=marker, zorder=2, linewidths=0)
            if not p.measured:
                continue
            ax.errorbar(p.pose[0], p.targets[0], xerr=_half(p.pose), yerr=_half(p.targets), fmt=marker,
                        color=color, markersize=size, capsize=3, elinewidth=1.2, zorder=z, label=label,
                        markeredgecolor="k" if not p.fixed else color)
            # neighbours in task-weight order take alternate sides, level with their own marker, so
            # close means neither print their names over each other nor beside the other's marker
            right = i % 2 == 0
            ax.annotate(p.configuration, (p.pose[0], p.targets[0]), textcoords="offset points",
                        xytext=((8, 0) if right else (-8, 0)) if p.fixed else (-8, 9),
                        ha="left" if p.fixed and right else "right", va="center" if p.fixed else "baseline",
                        fontsize=8,
                        fontweight="normal" if p.fixed else "bold", color="k", zorder=5,
                        bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.75})
        limits = axis_limits(points)
        if limits:
            ax.set_xlim(*limits[0])
            ax.set_ylim(*limits[1])
        ax.set_xlabel("pose error against the nearest clip frame (lower is better, \u2190)")
        ax.set_ylabel("targets reached per episode (higher is better, \u2191)")
        ax.set_title(f"{motion}: small markers one run each; means with 95 % intervals (cut at the axes)",
                     fontsize=10)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="best")
        else:
            ax.text(0.5, 0.5, "no finished run yet", ha="center", va="center", transform=ax.transAxes)
    fig.suptitle(f"{grid.name}, budget {grid.budget}: the task/imitation frontier ({len(results)} of "
                 f"{len(grid.runs)} runs; better is up and to the left)", fontsize=11)
    fig.tight_layout()
    out = save_png(fig, path, dpi=110)
    plt.close(fig)
    return out


def axis_limits(points: Sequence[Point], margin: float = 0.12) -> tuple[tuple[float, float], ...] | None:
    """((x0, x1), (y0, y1)) spanning every run and mean with ``margin`` of the span on each side, never
    below 0 (neither axis can be negative); None without a run. Intervals are left out: with two seeds a
    95 % t interval reaches 12.7 standard errors either side and would shrink the runs to a dot."""
    xs = [r[0] for p in points for r in p.runs] + [p.pose[0] for p in points if p.measured]
    ys = [r[1] for p in points for r in p.runs] + [p.targets[0] for p in points if p.measured]
    if not xs:
        return None

    def span(values: list[float], least: float) -> tuple[float, float]:
        low, high = min(values), max(values)
        pad = max(margin * (high - low), least)
        return max(0.0, low - pad), high + pad

    return span(xs, 0.01), span(ys, 0.25)


def _half(stat: Stat) -> float:
    return stat[1] if math.isfinite(stat[1]) else 0.0
