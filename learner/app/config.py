"""The one configuration object of a training run (dataclass sections), its presets and its validation;
saved as ``config.json`` in every run folder."""
from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from actors.env_config import EnvConfig
from balancer import BalancerConfig
from learner.amp import AMPConfig
from learner.app.config_ranges import out_of_range
from learner.app.files import write_atomic
from learner.ppo import PPOConfig
from nets.networks import ACTIVATIONS
from protocol.records_io import from_plain_dict, to_plain_dict

PRESETS = ("default", "paper")
#: Seeds are 0 .. 2**32 - 1: the actors' torch generators are seeded with ``seed * 1000 + actor``, which
#: must stay within torch's 64-bit seed range.
MAX_SEED = 2**32 - 1
#: The neck hinges: every shipped clip holds the neck still, so the default preset leaves it out of the
#: discriminator's input (a policy's neck never is exactly still, and the discriminator would tell by it).
NECK = ("neck_x", "neck_y", "neck_z")


#: Run fields that say where a run is hosted and watched and how it handles failures, not what it
#: computes: a resumed run, an evaluated or exported one and an experiment's run folder may differ in them.
HOSTING_FIELDS = ("out", "address", "metrics_port", "tensorboard", "status_every", "connect_timeout", "device",
                  "sim_threads", "actor_start_timeout", "max_actor_restarts", "actor_restart_window",
                  "learner_placement", "memory_every")


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field."""


@dataclass
class NetworkConfig:
    """Sizes of the policy/value MLPs and the discriminator (hidden layers)."""
    policy_hidden: tuple[int, ...] = (256, 256)
    disc_hidden: tuple[int, ...] = (256, 256)
    activation: str = "relu"
    # AMP (IsaacGymEnvs) samples with a fixed, small std: exp(-2.9) = 0.055 of the normalised PD target
    # range. A large learnable std (e.g. exp(-1) = 0.37) makes the motion so jittery that the
    # discriminator separates it at once and the style reward carries no signal.
    init_log_std: float = -2.9
    learn_std: bool = False
    # A fixed std that decays: log std moves linearly from init_log_std to final_log_std over the run's
    # iterations (None: constant). The discriminator sees the noise's jitter in every sampled batch.
    final_log_std: float | None = None

    def __post_init__(self):
        self.policy_hidden = tuple(self.policy_hidden)
        self.disc_hidden = tuple(self.disc_hidden)
        for name in ("policy_hidden", "disc_hidden"):
            sizes = getattr(self, name)
            if not sizes or not all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in sizes):
                raise ConfigError(f"network.{name} = {sizes!r}: expected positive integer layer sizes")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"network.activation = {self.activation!r}: expected one of {sorted(ACTIVATIONS)}")
        if not isinstance(self.learn_std, bool):
            raise ConfigError(f"network.learn_std = {self.learn_std!r}: expected true or false")
        if not math.isfinite(self.init_log_std):
            raise ConfigError(f"network.init_log_std = {self.init_log_std!r}: expected a finite number")
        if self.final_log_std is not None:
            if (not isinstance(self.final_log_std, (int, float)) or isinstance(self.final_log_std, bool)
                    or not math.isfinite(self.final_log_std)):
                raise ConfigError(f"network.final_log_std = {self.final_log_std!r}: expected a finite number or null")
            if self.learn_std:
                raise ConfigError("network.final_log_std is a schedule for a fixed std: it cannot be combined "
                                  "with network.learn_std = true")

    def log_std_at(self, progress: float) -> float | None:
        """The scheduled log std at ``progress`` (0 .. 1 of the run's iterations); None if it is not scheduled."""
        if self.final_log_std is None:
            return None
        p = min(max(progress, 0.0), 1.0)
        return self.init_log_std + p * (self.final_log_std - self.init_log_std)


@dataclass
class RunConfig:
    """What to run and where: sizes of the distributed sampling, counters, output and cluster."""
    motion: str = "walk"
    iterations: int = 300
    # The field defaults are the paper preset's sampling; the default preset sets 64 envs x 64 steps.
    # On more cores, raise --actors.
    actors: int = 1
    envs_per_actor: int = 32
    horizon: int = 32
    seed: int = 0
    out: str = "runs/walk-phased"
    address: str | None = None
    metrics_port: int | None = None
    # TensorBoard event files of metrics.jsonl's fields in DIR/tensorboard/ (learner/app/tensorboard_log.py).
    tensorboard: bool = True
    overlap: bool = False
    checkpoint_every: int = 25
    learner_threads: int = 1
    # Threads stepping each actor's envs (mujoco.batch), inside the one CPU an actor asks Ray for (as torch's
    # threads in a one-CPU actor): with one actor per core, set 1. The envs step independently, so the
    # results do not depend on it.
    sim_threads: int = 2
    status_every: int = 1
    # Learner steps between records of the processes' resident memory (learner, each actor, balancer); the
    # first and last step of a run always carry them.
    memory_every: int = 50
    # A dead rollout actor is recreated and its batch sampled again; more than max_actor_restarts
    # restarts within actor_restart_window learner steps stop the run with a checkpoint.
    max_actor_restarts: int = 3
    actor_restart_window: int = 100
    # Seconds to reach the cluster at --address, and to place a (re)created actor.
    connect_timeout: float = 30.0
    actor_start_timeout: float = 120.0
    # The learner's networks: auto (CUDA where this process sees one), cpu, cuda or cuda:N. Actors stay on CPUs.
    device: str = "auto"
    # Where the learner runs: auto (as a Ray task on a GPU node when the learner wants CUDA and this
    # process has none, else here), driver (here) or cluster (a Ray task wherever Ray places it).
    learner_placement: str = "auto"

    def __post_init__(self):
        for name in ("iterations", "actors", "envs_per_actor", "horizon", "checkpoint_every",
                     "learner_threads", "sim_threads", "status_every", "actor_restart_window",
                     "memory_every"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"run.{name} = {v!r}: expected an integer >= 1")
        v = self.max_actor_restarts
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ConfigError(f"run.max_actor_restarts = {v!r}: expected an integer >= 0")
        for name in ("connect_timeout", "actor_start_timeout"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not (math.isfinite(v) and v > 0):
                raise ConfigError(f"run.{name} = {v!r}: expected a number of seconds > 0")
        if not isinstance(self.device, str) or not re.fullmatch(r"auto|cpu|cuda(:\d+)?", self.device):
            raise ConfigError(f"run.device = {self.device!r}: expected auto, cpu, cuda or cuda:N")
        if self.learner_placement not in ("auto", "driver", "cluster"):
            raise ConfigError(f"run.learner_placement = {self.learner_placement!r}: expected auto, driver or cluster")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or not 0 <= self.seed <= MAX_SEED:
            raise ConfigError(f"run.seed = {self.seed!r}: expected an integer 0 .. {MAX_SEED}")
        if not isinstance(self.motion, str) or not self.motion:
            raise ConfigError(f"run.motion = {self.motion!r}: expected a shipped motion name, a clip file or "
                              f"a dataset file")
        if self.metrics_port is not None and not (0 <= self.metrics_port <= 65534):
            raise ConfigError(f"run.metrics_port = {self.metrics_port!r}: expected 0..65534 (0 = any free port)")
        if not isinstance(self.tensorboard, bool):
            raise ConfigError(f"run.tensorboard = {self.tensorboard!r}: expected true or false")

    @property
    def transitions_per_iteration(self) -> int:
        return self.actors * self.envs_per_actor * self.horizon

    @property
    def balancer_metrics_port(self) -> int | None:
        """The balancer service serves its metrics on the learner's port + 1 (0: any free port; None: none)."""
        return self.metrics_port + 1 if self.metrics_port else self.metrics_port


@dataclass
class TrainConfig:
    """Everything a run needs. Sections are the parts' own config types."""
    preset: str = "default"
    run: RunConfig = field(default_factory=RunConfig)
    env: EnvConfig = field(default_factory=EnvConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    ppo: PPOConfig = field(default_factory=PPOConfig)
    amp: AMPConfig = field(default_factory=AMPConfig)
    balancer: BalancerConfig = field(default_factory=BalancerConfig)

    def validate(self) -> "TrainConfig":
        """Every numeric setting within its declared range (config_ranges.RANGES), and cross-section
        checks (each section validated itself when it was built)."""
        if self.preset not in PRESETS:
            raise ConfigError(f"preset = {self.preset!r}: expected one of {PRESETS}")
        for name in ("run", "env", "network", "ppo", "amp", "balancer"):
            problem = out_of_range(name, getattr(self, name))
            if problem:
                raise ConfigError(problem)
        batch = self.run.envs_per_actor * self.run.horizon
        if batch > self.balancer.max_count:
            raise ConfigError(f"run.envs_per_actor x run.horizon = {batch}: one actor's batch is over "
                              f"balancer.max_count = {self.balancer.max_count}, whose reports the balancer refuses")
        if tuple(self.env.motions) != (self.run.motion,):
            raise ConfigError(f"env.motions = {self.env.motions!r} does not match run.motion = {self.run.motion!r}")
        if self.balancer.total_steps != self.run.iterations:
            raise ConfigError(f"balancer.total_steps = {self.balancer.total_steps} must equal run.iterations "
                              f"= {self.run.iterations} (training progress = step / total steps)")
        if self.ppo.minibatch_size > self.run.transitions_per_iteration:
            raise ConfigError(f"ppo.minibatch_size = {self.ppo.minibatch_size} exceeds the transitions per "
                              f"iteration ({self.run.transitions_per_iteration} = actors x envs x horizon)")
        return self

    # ---------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        return {
            "preset": self.preset,
            "run": to_plain_dict(self.run),
            "env": self.env.to_dict(),
            "network": to_plain_dict(self.network),
            "ppo": to_plain_dict(self.ppo),
            "amp": to_plain_dict(self.amp),
            "balancer": self.balancer.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainConfig":
        if not isinstance(data, Mapping):
            raise ConfigError(f"config must be a JSON object, got {type(data).__name__}")
        known = {"preset", "run", "env", "network", "ppo", "amp", "balancer"}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"config: unknown section(s) {unknown}")
        try:
            return cls(
                preset=data.get("preset", "default"),
                run=from_plain_dict(RunConfig, data.get("run", {}), "config.run", ConfigError),
                env=EnvConfig.from_dict(data.get("env", {})),
                network=from_plain_dict(NetworkConfig, data.get("network", {}), "config.network", ConfigError),
                ppo=from_plain_dict(PPOConfig, data.get("ppo", {}), "config.ppo", ConfigError),
                amp=from_plain_dict(AMPConfig, data.get("amp", {}), "config.amp", ConfigError),
                balancer=BalancerConfig.from_dict(data.get("balancer", {})),
            ).validate()
        except ConfigError:
            raise
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"config: {exc}") from exc

    def with_settings(self, settings: Sequence[str]) -> "TrainConfig":
        """A copy with ``SECTION.FIELD=VALUE`` settings applied (VALUE is JSON, else taken as a string),
        e.g. ``env.mirror_clips=true`` or ``amp.gp_weight=20``; validated like a loaded config.json."""
        data = self.to_dict()
        for setting in settings:
            key, sep, text = setting.partition("=")
            section, dot, name = key.strip().partition(".")
            if not sep or not dot or not name:
                raise ConfigError(f"--set {setting!r}: expected SECTION.FIELD=VALUE, e.g. amp.gp_weight=20")
            if section not in data or not isinstance(data[section], dict):
                raise ConfigError(f"--set {setting!r}: no config section {section!r} "
                                  f"(sections: {', '.join(k for k, v in data.items() if isinstance(v, dict))})")
            if name not in data[section]:
                raise ConfigError(f"--set {setting!r}: config.{section} has no field {name!r}")
            try:
                data[section][name] = json.loads(text)
            except json.JSONDecodeError:
                data[section][name] = text
        return TrainConfig.from_dict(data)

    def save(self, path: Path) -> None:
        write_atomic(path, json.dumps(self.to_dict(), indent=2, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: Path) -> "TrainConfig":
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{path}: cannot read config: {exc}") from exc
        return cls.from_dict(data)


def resolve_device(name: str) -> str:
    """The torch device ``run.device`` names in this process: ``auto`` is ``cuda`` where a CUDA device is
    visible, else ``cpu``; ConfigError for a CUDA device this process does not have."""
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        index = int(name.partition(":")[2] or 0)
        if not torch.cuda.is_available() or index >= torch.cuda.device_count():
            raise ConfigError(f"run.device = {name!r}: no such CUDA device here (torch sees "
                              f"{torch.cuda.device_count()}; built with CUDA: {torch.version.cuda or 'no'})")
    return name


def differing_fields(a: TrainConfig, b: TrainConfig, ignore_run: tuple[str, ...] = ()) -> list[str]:
    """The ``section.field`` names where ``a`` and ``b`` differ, leaving out the run fields ``ignore_run``."""
    da, db = a.to_dict(), b.to_dict()
    names = []
    for section in sorted(set(da) | set(db)):
        va, vb = da.get(section), db.get(section)
        if isinstance(va, dict) and isinstance(vb, dict):
            skip = ignore_run if section == "run" else ()
            names += [f"{section}.{k}" for k in sorted(set(va) | set(vb))
                      if k not in skip and va.get(k) != vb.get(k)]
        elif va != vb:
            names.append(section)
    return names


def preset_config(name: str = "default", **run_overrides: Any) -> TrainConfig:
    """The named preset with run-section overrides (iterations, actors, motion, ...), validated.

    ``paper``: the seed paper's settings: 2 x 1024 networks, lr 2e-4 actor / 1e-3 critic, clip 0.2,
    discount 0.95, a 100,000-transition AMP replay buffer, minibatch 32, weights refreshed every 100
    steps. ``default``: the recipe that learns on a 2-core CPU (docs/recipe.md): 2 x 256 networks,
    4,096 transitions per update (64 envs x 64 steps), discount 0.99, KL-bounded PPO with an action
    bounds loss, one discriminator step per update (LSGAN, gradient penalty 10, lr 5e-5), the neck left
    out of the discriminator's input.
    """
    if name not in PRESETS:
        raise ConfigError(f"preset = {name!r}: expected one of {PRESETS}")
    try:
        return _preset(name, **run_overrides)
    except ConfigError:
        raise
    except (TypeError, ValueError) as exc:  # a section's own validation (EnvConfig, BalancerConfig, ...)
        raise ConfigError(str(exc)) from exc


def _preset(name: str, **run_overrides: Any) -> TrainConfig:
    schedule = run_overrides.pop("schedule", "phased")
    alpha = run_overrides.pop("alpha", 0.9)
    update_interval = run_overrides.pop("update_interval", 100)
    if name == "paper":
        run = RunConfig(**run_overrides)
        env = EnvConfig(motions=(run.motion,))
        network = NetworkConfig(policy_hidden=(1024, 1024), disc_hidden=(1024, 1024))
        ppo = PPOConfig(clip_eps=0.2, actor_lr=2e-4, critic_lr=1e-3, gamma=0.95, minibatch_size=32)
        amp = AMPConfig(replay_size=100_000, disc_minibatch_size=32)
    else:  # the recipe measured on a 2-core CPU: docs/recipe.md
        run = RunConfig(**{"envs_per_actor": 64, "horizon": 64, "overlap": True, **run_overrides})
        env = EnvConfig(motions=(run.motion,), amp_excluded_joints=NECK)
        network = NetworkConfig()
        batch = run.transitions_per_iteration
        ppo = PPOConfig(clip_eps=0.2, actor_lr=1.5e-4, critic_lr=5e-4, gamma=0.99, lam=0.95, epochs=1,
                        minibatch_size=min(1024, batch), bound_loss_coef=10.0, desired_kl=0.02)
        amp = AMPConfig(form="lsgan", gp_weight=10.0, disc_lr=5e-5, disc_epochs=1, replay_size=100_000,
                        disc_minibatch_size=min(4096, batch))
    balancer = BalancerConfig(schedule=schedule, alpha=alpha, update_interval=update_interval,
                              total_steps=run.iterations)
    return TrainConfig(preset=name, run=run, env=env, network=network, ppo=ppo, amp=amp,
                       balancer=balancer).validate()
