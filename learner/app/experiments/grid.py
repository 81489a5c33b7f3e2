"""An experiment grid from its TOML file: configurations x motions x seeds at one budget, as the list of
runs (each a validated TrainConfig) the runner trains. The file's keys: experiments/README.md."""
from __future__ import annotations

import json
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from learner.app.config import PRESETS, ConfigError, TrainConfig, preset_config

#: The budgets the shipped grids define; a grid file may define others (``[budgets.NAME]``).
BUDGETS = ("smoke", "cpu", "paper")
_BUDGET_NAME = re.compile(r"[A-Za-z0-9_-]+")
_GRID_KEYS = {"name", "description", "preset", "motions", "seeds", "eval_episodes", "probe_episodes",
              "configurations", "budgets", "judge", "settings", "figures"}
#: The figures a grid may ask for beside figure1.png and weights.png (``figures = [...]``).
FIGURES = ("frontier",)
_CONFIGURATION_KEYS = {"description", "settings", "same_as", "paper_disc_reward", "task_weight_from", "motions"}
_BUDGET_KEYS = {"iterations", "preset", "motions", "seeds", "configurations", "settings", "eval_episodes",
                "probe_episodes", "judge", "description"}
JUDGE_DEFAULTS = {"envs": 16, "steps": 200, "updates": 2000, "minibatch": 4096, "lr": 1e-4, "gp_weight": 10.0,
                  "hidden": [256, 256]}


@dataclass(frozen=True)
class Configuration:
    """One named configuration: config settings (``SECTION.FIELD`` -> value) on top of the preset, or an
    alias (``same_as``) of another that this system runs identically."""
    name: str
    description: str
    settings: dict[str, Any]
    same_as: str | None = None
    paper_disc_reward: dict[str, float] = field(default_factory=dict)
    #: A fixed-weight control's source: its runs on a motion train at the mean task weight this
    #: configuration's runs on that motion applied after the transition (derived_weight.py).
    task_weight_from: str | None = None
    #: The only motions it runs on (None: every motion of the budget).
    motions: tuple[str, ...] | None = None


@dataclass(frozen=True)
class RunSpec:
    """One run of the grid: its folder name under ``OUT/runs`` and its complete config."""
    name: str
    configuration: str
    motion: str
    seed: int
    config: TrainConfig


@dataclass(frozen=True)
class Grid:
    """A grid at one budget: its configurations (aliases included), the motions, seeds and runs."""
    name: str
    description: str
    budget: str
    iterations: int
    #: The preset every run starts from (the budget's, else the grid's).
    preset: str
    configurations: tuple[Configuration, ...]
    motions: tuple[str, ...]
    seeds: tuple[int, ...]
    eval_episodes: int
    judge: dict[str, Any]
    runs: tuple[RunSpec, ...]
    source: dict[str, Any]
    #: Episodes per direction of each run's steering probe (learner.app.evaluate.direction_probe); 0 = none.
    probe_episodes: int = 0
    #: The extra figures (and their results.md sections) the grid asks for: names in FIGURES.
    figures: tuple[str, ...] = ()

    def configuration(self, name: str) -> Configuration:
        return next(c for c in self.configurations if c.name == name)

    def motions_of(self, configuration: str) -> tuple[str, ...]:
        """The budget's motions the configuration runs on (an alias's: its target's)."""
        return _motions_of(self.configuration(configuration), {c.name: c for c in self.configurations},
                           self.motions)

    def runs_of(self, configuration: str, motion: str) -> list[RunSpec]:
        """The runs a configuration's results come from (an alias's: its target's)."""
        target = self.configuration(configuration).same_as or configuration
        return [r for r in self.runs if r.configuration == target and r.motion == motion]


def default_parallel(cpus: float, runs: Sequence[RunSpec]) -> int:
    """How many of ``runs`` ``phased-amp experiment`` trains at once on ``cpus`` CPUs unless told
    (``--parallel``): the CPUs over the most actors any of them has (each actor holds one)."""
    return max(1, int(cpus) // max((spec.config.run.actors for spec in runs), default=1))


def _fail(path: Path, what: str) -> ConfigError:
    return ConfigError(f"{path}: {what}")


def _check_keys(path: Path, where: str, table: Any, allowed: set[str]) -> dict:
    if not isinstance(table, dict):
        raise _fail(path, f"{where} must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise _fail(path, f"{where}: unknown key(s) {unknown} (allowed: {sorted(allowed)})")
    return table


def _int_list(path: Path, where: str, value: Any) -> tuple[int, ...]:
    if (not isinstance(value, list) or not value
            or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in value)):
        raise _fail(path, f"{where} = {value!r}: expected a non-empty list of integers >= 0")
    if len(set(value)) != len(value):
        raise _fail(path, f"{where} = {value!r}: seeds repeat")
    return tuple(value)


def _str_list(path: Path, where: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, str) and v for v in value):
        raise _fail(path, f"{where} = {value!r}: expected a non-empty list of names")
    if len(set(value)) != len(value):
        raise _fail(path, f"{where} = {value!r}: names repeat")
    return tuple(value)


def _settings(path: Path, where: str, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise _fail(path, f"{where} must be a table of \"SECTION.FIELD\" = value, got {type(value).__name__}")
    for key in value:
        if key.count(".") != 1:
            raise _fail(path, f"{where}: {key!r} is not SECTION.FIELD (e.g. \"balancer.alpha\")")
    return dict(value)


def _as_setting_strings(settings: Mapping[str, Any]) -> list[str]:
    return [f"{key}={json.dumps(value)}" for key, value in settings.items()]


def read_grid_file(path: Path) -> dict[str, Any]:
    """The TOML file's tables (ConfigError naming the file for a missing or malformed one)."""
    path = Path(path)
    try:
        return tomllib.loads(path.read_text())
    except OSError as exc:
        raise _fail(path, f"cannot read the experiment file: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise _fail(path, f"not valid TOML: {exc}") from None


def _motions_of(c: Configuration, by_name: Mapping[str, Configuration], motions: tuple[str, ...]) -> tuple[str, ...]:
    own = by_name[c.same_as].motions if c.same_as else c.motions
    return tuple(m for m in motions if own is None or m in own)


def _natural(path: Path, where: str, value: Any, least: int, meaning: str = "") -> int:
    if not isinstance(value, int) or isinstance(value, bool) or value < least:
        raise _fail(path, f"{where} = {value!r}: expected an integer >= {least}{meaning}")
    return value


def load_grid(path: Path, budget: str, data: dict[str, Any] | None = None) -> Grid:
    """The grid of the TOML file at ``path`` at ``budget``, every run's config built and validated
    (preset, then the grid's settings, the configuration's, then the budget's; ConfigError naming the
    problem)."""
    path = Path(path)
    data = read_grid_file(path) if data is None else data
    _check_keys(path, "the file", data, _GRID_KEYS)
    b = _budget_table(path, data, budget)
    preset = b.get("preset", data.get("preset", "default"))
    if preset not in PRESETS:
        where = f"[budgets.{budget}] preset" if "preset" in b else "preset"
        raise _fail(path, f"{where} = {preset!r}: expected one of {PRESETS}")
    raw = _check_keys(path, "[configurations]", data.get("configurations", {}), set(data.get("configurations", {})))
    if not raw:
        raise _fail(path, "has no [configurations.NAME] tables")
    configurations = [_configuration(path, name, table, raw) for name, table in raw.items()]
    motions = _str_list(path, f"[budgets.{budget}] motions", b.get("motions", data.get("motions", ["walk"])))
    selected = _selected(path, budget, b, configurations, motions)
    seeds = _int_list(path, f"[budgets.{budget}] seeds", b.get("seeds", data.get("seeds", [0])))
    iterations = _natural(path, f"[budgets.{budget}] iterations", b.get("iterations"), 1)
    episodes = _natural(path, "eval_episodes", b.get("eval_episodes", data.get("eval_episodes", 20)), 1)
    probe = _natural(path, "probe_episodes", b.get("probe_episodes", data.get("probe_episodes", 0)), 0,
                     " (0 = no direction probe)")
    judge = {**JUDGE_DEFAULTS, **_check_keys(path, "[judge]", data.get("judge", {}), set(JUDGE_DEFAULTS)),
             **_check_keys(path, f"[budgets.{budget}] judge", b.get("judge", {}), set(JUDGE_DEFAULTS))}
    settings = (_settings(path, "settings", data.get("settings", {})),
                _settings(path, f"[budgets.{budget}] settings", b.get("settings", {})))
    figures = data.get("figures", [])
    if not isinstance(figures, list) or not all(isinstance(f, str) for f in figures) or set(figures) - set(FIGURES):
        raise _fail(path, f"figures = {figures!r}: expected a list of {list(FIGURES)}")
    runs = _runs(path, preset, iterations, seeds, motions, selected, *settings)
    return Grid(name=str(data.get("name", path.stem)), description=str(data.get("description", "")),
                budget=budget, iterations=iterations, preset=preset, configurations=tuple(selected), motions=motions,
                seeds=seeds, eval_episodes=episodes, judge=judge, runs=tuple(runs), source=data,
                probe_episodes=probe, figures=tuple(dict.fromkeys(figures)))


def _budget_table(path: Path, data: dict[str, Any], budget: str) -> dict[str, Any]:
    """The ``[budgets.NAME]`` table of ``budget``, every budget's name and keys checked."""
    budgets = data.get("budgets", {})
    _check_keys(path, "[budgets]", budgets, set(budgets))
    for name, table in budgets.items():
        if not _BUDGET_NAME.fullmatch(name):
            raise _fail(path, f"[budgets.{name}]: a budget name is letters, digits, '-' and '_'")
        _check_keys(path, f"[budgets.{name}]", table, _BUDGET_KEYS)
    if budget not in budgets:
        raise _fail(path, f"has no [budgets.{budget}] table (it has: {', '.join(budgets) or 'none'})")
    return budgets[budget]


def _configuration(path: Path, name: str, table: Any, raw: dict[str, Any]) -> Configuration:
    """``[configurations.NAME]``, its references to the others (``raw``) checked."""
    where = f"[configurations.{name}]"
    table = _check_keys(path, where, table, _CONFIGURATION_KEYS)
    same_as = table.get("same_as")
    if same_as is not None and (same_as not in raw or same_as == name or raw[same_as].get("same_as")):
        raise _fail(path, f"{where} same_as = {same_as!r}: expected another configuration that is not itself "
                          f"an alias")
    if same_as is not None and ({"settings", "task_weight_from", "motions"} & set(table)):
        raise _fail(path, f"{where}: an alias (same_as) has no settings of its own")
    source = table.get("task_weight_from")
    if source is not None and (source not in raw or source == name or raw[source].get("same_as")
                               or raw[source].get("task_weight_from")):
        raise _fail(path, f"{where} task_weight_from = {source!r}: expected another configuration that is "
                          f"neither an alias nor itself takes its weight from one")
    paper = table.get("paper_disc_reward", {})
    if not isinstance(paper, dict) or not all(isinstance(v, (int, float)) for v in paper.values()):
        raise _fail(path, f"{where} paper_disc_reward = {paper!r}: expected motion = number")
    return Configuration(name, str(table.get("description", "")),
                         _settings(path, f"{where} settings", table.get("settings", {})),
                         same_as, {k: float(v) for k, v in paper.items()}, source,
                         _str_list(path, f"{where} motions", table["motions"]) if "motions" in table else None)


def _selected(path: Path, budget: str, b: dict[str, Any], configurations: list[Configuration],
              motions: tuple[str, ...]) -> list[Configuration]:
    """The configurations the budget runs: those it names (else all) that run on one of its motions, each
    with the alias target and weight source it needs."""
    by_name = {c.name: c for c in configurations}
    chosen = _str_list(path, f"[budgets.{budget}] configurations", b.get("configurations", list(by_name)))
    missing = [c for c in chosen if c not in by_name]
    if missing:
        raise _fail(path, f"[budgets.{budget}] configurations: no such configuration(s) {missing}")
    selected = [c for c in configurations if c.name in chosen]
    lacking = sorted({c.same_as for c in selected if c.same_as and c.same_as not in chosen})
    if lacking:
        raise _fail(path, f"[budgets.{budget}] configurations: an alias needs its target too: add {lacking}")
    lacking = sorted({c.task_weight_from for c in selected if c.task_weight_from and c.task_weight_from not in chosen})
    if lacking:
        raise _fail(path, f"[budgets.{budget}] configurations: a configuration with task_weight_from needs "
                          f"its source too: add {lacking}")
    idle = [c.name for c in selected if not _motions_of(c, by_name, motions)]
    if idle and "configurations" in b:
        raise _fail(path, f"[budgets.{budget}] configurations: {idle} run on none of its motions {list(motions)}")
    selected = [c for c in selected if c.name not in idle]
    for c in selected:
        if c.task_weight_from:
            covered = _motions_of(by_name[c.task_weight_from], by_name, motions)
            uncovered = [m for m in _motions_of(c, by_name, motions) if m not in covered]
            if uncovered:
                raise _fail(path, f"[configurations.{c.name}] task_weight_from = {c.task_weight_from!r}: "
                                  f"{c.task_weight_from} has no runs on {uncovered} to take the weight from")
    return selected


def _runs(path: Path, preset: str, iterations: int, seeds: tuple[int, ...], motions: tuple[str, ...],
          selected: list[Configuration], grid_settings: dict[str, Any],
          budget_settings: dict[str, Any]) -> list[RunSpec]:
    """Every run of the selected configurations (aliases have none of their own), each config built from
    the preset and the grid's, configuration's and budget's settings in that order."""
    by_name = {c.name: c for c in selected}
    runs = []
    # Seed-major order: an interrupted grid has compared every configuration on the first seeds.
    for seed in seeds:
        for c in (c for c in selected if not c.same_as):
            for motion in _motions_of(c, by_name, motions):
                name = f"{c.name}-{motion}-s{seed}"
                try:
                    config = preset_config(preset, motion=motion, iterations=iterations, seed=seed,
                                           out=f"runs/{name}")
                    config = config.with_settings(_as_setting_strings({**grid_settings, **c.settings,
                                                                       **budget_settings}))
                except ConfigError as exc:
                    raise _fail(path, f"run {name}: {exc}") from None
                if c.task_weight_from and config.balancer.schedule != "fixed":
                    raise _fail(path, f"run {name}: task_weight_from sets a fixed weight, but its schedule is "
                                      f"{config.balancer.schedule!r} (set \"balancer.schedule\" = \"fixed\")")
                runs.append(RunSpec(name, c.name, motion, seed, config))
    return runs
