"""The evaluation episodes seen from above: root paths with their targets (reached, replaced, open) as small
multiples (``eval_paths.png``, the direction probe's ``eval_probe_paths.png``) and their compact sidecar."""
from __future__ import annotations

import gzip
import json
import math
from pathlib import Path
from typing import Any, Mapping, Sequence

from learner.app.figure_files import pyplot, save_png
from learner.app.files import write_atomic

#: How a target of an episode ended: reached (counted), replaced unreached by the timeout, or still open
#: when the episode ended.
TARGET_STATUSES = ("reached", "replaced", "open")
COLUMNS = 5
_FACE = {"reached": "tab:green", "replaced": "tab:red", "open": "none"}
_EDGE = {"reached": "darkgreen", "replaced": "darkred", "open": "0.35"}


def path_files(out: Path) -> dict[str, Path]:
    """Where the paths of an evaluation written to ``out`` (e.g. ``RUN/eval.json``) go: ``data`` (the
    sidecar, ``RUN/eval_paths.json.gz``), ``figure`` (``RUN/eval_paths.png``) and ``probe_figure``
    (``RUN/eval_probe_paths.png``), named after ``out``'s stem."""
    out = Path(out)
    stem = out.name[:-len(".json")] if out.name.endswith(".json") else out.name
    return {"data": out.with_name(f"{stem}_paths.json.gz"), "figure": out.with_name(f"{stem}_paths.png"),
            "probe_figure": out.with_name(f"{stem}_probe_paths.png")}


def write_paths_data(path: Path, paths: Mapping[str, Any]) -> Path:
    """``paths`` as compact gzipped JSON (non-finite numbers become null), written atomically."""
    text = json.dumps(paths, separators=(",", ":"), allow_nan=False, default=_json_default)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return write_atomic(Path(path), gzip.compress(text.encode(), mtime=0))


def read_paths_data(path: Path) -> dict[str, Any]:
    with gzip.open(path, "rt") as f:
        return json.load(f)


def _json_default(obj: Any) -> Any:
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def episode_title(episode: Mapping[str, Any]) -> str:
    """``2 targets, fell, default pose``: targets reached, whether it fell, how it started."""
    n = sum(t["status"] == "reached" for t in episode["targets"])
    parts = [f"{n} target{'s' if n != 1 else ''}"]
    if episode.get("fell"):
        parts.append("unstable" if episode.get("unstable") else "fell")
    parts.append("default pose" if episode.get("default_pose") else "clip start")
    return ", ".join(parts)


def _finite_points(points: Sequence[Sequence[Any]]) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for x, y in points
            if x is not None and y is not None and math.isfinite(x) and math.isfinite(y)]


def _draw_episode(ax, episode: Mapping[str, Any], radius: float, number: int) -> None:
    from matplotlib.patches import Circle

    points = _finite_points([episode["start"], *episode["path"]])
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    for i, target in enumerate(episode["targets"], start=1):
        tx, ty = target["xy"]
        status = target["status"]
        ax.add_patch(Circle((tx, ty), radius, facecolor=_FACE[status], edgecolor=_EDGE[status],
                            alpha=0.45 if status != "open" else 1.0, linewidth=1.2,
                            linestyle="--" if status == "open" else "-", zorder=1))
        ax.text(tx, ty, str(i), ha="center", va="center", fontsize=7, zorder=4)
        xs += [tx - radius, tx + radius]
        ys += [ty - radius, ty + radius]
    if len(points) > 1:
        ax.plot([p[0] for p in points], [p[1] for p in points], color="tab:blue", linewidth=1.2, zorder=2)
    if points:
        ax.plot(*points[0], marker="o", color="black", markersize=5, zorder=3)
        heading = episode.get("start_heading")
        if heading is not None and math.isfinite(heading):
            tip = (points[0][0] + 0.5 * math.cos(heading), points[0][1] + 0.5 * math.sin(heading))
            ax.annotate("", xy=tip, xytext=points[0], zorder=3,
                        arrowprops=dict(arrowstyle="->", color="black", linewidth=1.2))
            xs.append(tip[0])
            ys.append(tip[1])
        if episode.get("fell"):
            ax.plot(*points[-1], marker="x", color="red", markersize=9, markeredgewidth=2.2, zorder=5)
    if xs:
        # a square view of at least 1 m around everything drawn, so panels keep a readable scale
        cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
        half = max(max(xs) - min(xs), max(ys) - min(ys), 1.0) / 2 * 1.1
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
    ax.set_aspect("equal", adjustable="box")
    ax.set_title(f"#{number}: {episode_title(episode)}", fontsize=8)
    ax.tick_params(labelsize=6)
    ax.grid(True, alpha=0.3)


def draw_paths(groups: Sequence[tuple[str | None, Sequence[Mapping[str, Any]]]], out_png: Path, *, title: str,
               radius: float, columns: int = COLUMNS) -> Path:
    """Draw ``groups`` of episodes (label, episodes; each group starts a new row, up to ``columns`` panels
    a row, a labelled group's label on its first panel) into ``out_png``, one equal-aspect panel per
    episode (m, world x right, y up): the root path from its start (dot), the targets as circles of the
    reach ``radius`` numbered in order, reached ones green, replaced ones red, the open one hollow, a fall
    as a red x at the path's end. Returns ``out_png``."""
    plt = pyplot()

    groups = [(label, list(episodes)) for label, episodes in groups if episodes]
    ncols = max(1, min(int(columns), max((len(e) for _, e in groups), default=1)))
    rows = [(label, row_eps, start) for label, episodes in groups
            for start in range(0, len(episodes), ncols) for row_eps in [episodes[start:start + ncols]]]
    nrows = max(1, len(rows))
    fig, axes = plt.subplots(nrows, ncols, figsize=(max(2.9 * ncols, 7.0), 2.9 * nrows + 0.8), squeeze=False)
    try:
        for r, (label, row_eps, start) in enumerate(rows):
            for c in range(ncols):
                ax = axes[r][c]
                if c >= len(row_eps):
                    ax.set_visible(False)
                    continue
                _draw_episode(ax, row_eps[c], radius, start + c + 1)
                if c == 0 and label and start == 0:
                    ax.set_ylabel(label, fontsize=11, fontweight="bold")
        if not rows:
            axes[0][0].set_visible(False)
        fig.suptitle(f"{title}\nroot paths from above (m) from the start (dot, arrow: heading); targets in order:\n"
                     f"green reached, red replaced unreached (timeout), hollow open at the end; x: fell", fontsize=9)
        fig.tight_layout()
        out_png = Path(out_png)
        out_png.parent.mkdir(parents=True, exist_ok=True)
        save_png(fig, out_png, dpi=90)
    finally:
        plt.close(fig)
    return out_png


def write_eval_paths(out: Path, episodes: Sequence[Mapping[str, Any]], *, run_name: str, step: int,
                     radius: float, probe: Mapping[str, Sequence[Mapping[str, Any]]] | None = None) -> list[Path]:
    """The sidecar and figure(s) of an evaluation written to ``out`` (see :func:`path_files`); a probe
    figure left by an earlier evaluation with a probe is removed when this one has none. Returns the
    figures drawn."""
    files = path_files(out)
    data = {"run": run_name, "step": int(step), "target_reached_radius": float(radius),
            "episodes": list(episodes), **({"direction_probe": dict(probe)} if probe else {})}
    write_paths_data(files["data"], data)
    drawn = [draw_paths([(None, episodes)], files["figure"], title=f"{run_name}, step {step}: "
                        f"{len(episodes)} evaluation episodes", radius=radius)]
    if probe:
        n = max(len(e) for e in probe.values())
        drawn.append(draw_paths(list(probe.items()), files["probe_figure"], radius=radius,
                                columns=max(COLUMNS, min(n, 8)),
                                title=f"{run_name}, step {step}: direction probe, {n} episodes a direction, "
                                      f"every target ahead / to the side / behind"))
    else:
        files["probe_figure"].unlink(missing_ok=True)
    return drawn
