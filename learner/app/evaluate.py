"""Evaluation of a trained run: roll its policy out and score style, pose error and task completion
(``eval.json``)."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from actors.env import HumanoidEnv
from actors.env_config import EnvConfig
from nets.networks import ActorCritic, Discriminator
from nets.normalizer import RunningNormalizer
from learner.app.checkpoint import CheckpointError, load_latest_checkpoint
from learner.app.config import HOSTING_FIELDS, ConfigError, NetworkConfig, TrainConfig, differing_fields
from learner.app.files import write_json_atomic
from learner.app.stats import mean_ci
from motions.errors import MotionError
from motions.pose_error import PoseErrorMetric
from motions.rotations import heading_angle

EVAL_FILE = "eval.json"
START_MODES = ("alternate", "env")


# ---------------------------------------------------------------------------------------------------
# Loading a run
# ---------------------------------------------------------------------------------------------------

@dataclass
class RunArtifacts:
    """What :func:`load_run` restores from a run folder (networks in eval mode, CPU)."""

    run_dir: Path
    config: TrainConfig
    checkpoint: Path
    step: int
    env_steps: int
    env: HumanoidEnv
    actor_critic: ActorCritic
    discriminator: Discriminator
    obs_norm: RunningNormalizer
    amp_norm: RunningNormalizer


def load_run_config(run_dir: Path) -> TrainConfig:
    """``RUN/config.json`` as a TrainConfig; CheckpointError naming the file if missing or invalid."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file (not a run folder written by `phased-amp train`?)")
    try:
        return TrainConfig.load(path)
    except ConfigError as exc:
        msg = str(exc)
        raise CheckpointError(msg if str(path) in msg else f"{path}: invalid run config: {msg}") from exc


def _numpy_norm_state(state: Any, path: Path, name: str) -> dict:
    if not isinstance(state, Mapping) or not {"mean", "var", "count"} <= set(state):
        raise CheckpointError(f"{path}: checkpoint entry {name!r} is not a normaliser state")
    conv = lambda v: v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else v  # noqa: E731
    return {k: conv(state[k]) for k in ("mean", "var", "count")}


def load_run(run_dir: Path, seed: int | None = None) -> RunArtifacts:
    """Config, latest checkpoint, env, networks and normalisers of a run folder.

    Every problem (no config.json, no checkpoint, a corrupt checkpoint, a config.json that differs from
    the configuration saved in the checkpoint, a clip that does not load, weights that do not fit the
    config) is a :class:`~learner.app.checkpoint.CheckpointError` naming the file.
    """
    run_dir = Path(run_dir)
    config = load_run_config(run_dir)
    path, state = load_latest_checkpoint(run_dir, policy_ok=True)  # a broken newest one is skipped
    check_config_matches_checkpoint(config, state["config"], run_dir / "config.json", path)
    try:
        env = HumanoidEnv(config.env)
    except MotionError as exc:
        raise CheckpointError(f"{run_dir / 'config.json'}: env.motions: {exc}") from exc
    net = config.network
    actor_critic = ActorCritic(env.observation_size, env.action_size, net.policy_hidden, net.activation,
                               net.init_log_std)
    discriminator = Discriminator(env.amp_obs_size, net.disc_hidden, net.activation)
    obs_norm = RunningNormalizer(env.observation_size)
    amp_norm = RunningNormalizer(env.amp_obs_size)
    try:
        actor_critic.load_state_dict(state["ppo"]["actor_critic"])
        discriminator.load_state_dict(state["amp"]["discriminator"])
        obs_norm.load_state_dict(_numpy_norm_state(state["obs_norm"], path, "obs_norm"))
        amp_norm.load_state_dict(_numpy_norm_state(state["amp_norm"], path, "amp_norm"))
        step, env_steps = int(state["step"]), int(state["env_steps"])
    except CheckpointError:
        raise
    except (KeyError, TypeError, ValueError, RuntimeError) as exc:
        raise CheckpointError(f"{path}: checkpoint does not fit {run_dir / 'config.json'}: "
                              f"{type(exc).__name__}: {exc}") from exc
    actor_critic.eval()
    discriminator.eval()
    return RunArtifacts(run_dir=run_dir, config=config, checkpoint=path, step=step, env_steps=env_steps,
                        env=env, actor_critic=actor_critic, discriminator=discriminator,
                        obs_norm=obs_norm, amp_norm=amp_norm)


def check_config_matches_checkpoint(config: TrainConfig, saved: Any, config_path: Path, checkpoint: Path) -> None:
    """CheckpointError unless ``config`` (config.json) is the configuration the checkpoint was trained with
    (``saved``, the checkpoint's own copy), apart from where the run was watched."""
    try:
        trained = TrainConfig.from_dict(saved)
    except ConfigError as exc:
        raise CheckpointError(f"{checkpoint}: the configuration saved in the checkpoint is invalid: {exc}") from exc
    changed = differing_fields(trained, config, ignore_run=HOSTING_FIELDS)
    if changed:
        raise CheckpointError(f"{config_path} differs from the configuration {checkpoint.name} was trained with "
                              f"in {', '.join(changed)} (the policy is scored under the settings it was trained "
                              f"with: restore config.json)")


def untrained_policy(env: HumanoidEnv, network: NetworkConfig | None = None, seed: int = 0) -> ActorCritic:
    """A randomly initialised ActorCritic for ``env`` (torch seeded with ``seed``): the baseline policy."""
    net = NetworkConfig() if network is None else network
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        ac = ActorCritic(env.observation_size, env.action_size, net.policy_hidden, net.activation,
                         net.init_log_std)
    return ac.eval()


# ---------------------------------------------------------------------------------------------------
# Rolling out and scoring
# ---------------------------------------------------------------------------------------------------

def evaluate_policy(actor_critic: ActorCritic, env: HumanoidEnv | EnvConfig, *,
                    obs_norm: RunningNormalizer | None = None,
                    discriminator: Discriminator | None = None,
                    amp_norm: RunningNormalizer | None = None, style_form: str = "lsgan",
                    episodes: int = 10, seed: int = 0, deterministic: bool = True,
                    pose_metric: PoseErrorMetric | None = None, max_steps: int | None = None,
                    starts: str = "alternate", measure_pose: bool = True) -> dict[str, Any]:
    """Run ``episodes`` full episodes of ``actor_critic`` in ``env`` and return the metrics dict.

    ``env``: a HumanoidEnv (reset here with ``seed``) or an EnvConfig to build one from.
    ``obs_norm`` / ``amp_norm``: normalisers applied before the policy / the discriminator (None: the
    raw observation). ``discriminator`` None: ``disc_reward`` is None. ``pose_metric``: default one
    built on the env's motion clips. ``max_steps``: optional cap on the control steps of one episode
    (below the env's time limit; an episode cut by it counts as not fallen). ``starts``: "alternate"
    (even episodes from a random reference-clip state, odd ones from the default standing pose) or "env"
    (the env's own draw). ``measure_pose`` False: the pose error figures are None (no search).

    Returns (episodes run one after another in one env, seeded once with ``seed``):
    ``disc_reward`` (mean per-step style reward of the discriminator, None without one); ``pose_error`` and
    its ``_position`` / ``_rotation`` / ``_joint`` parts (mean over the states after each control step of
    the nearest-reference pose error of ``motions.pose_error``); ``task_completion`` with
    ``targets_per_episode`` and ``no_fall_share`` (also flattened to top-level keys, beside
    ``targets_per_episode_ci95``, the half-width of its 95 % t interval over the episodes); ``fall_rate`` (share
    of episodes that terminated, numerically unstable ones also counted in ``unstable_episodes``);
    ``episode_length_mean`` (control steps), ``episode_return_mean`` (summed r_task), ``task_reward_mean``,
    ``steps``, ``episodes``, ``seed`` and ``deterministic`` (mean action, else sampled with a generator
    seeded with ``seed``); ``forward_speed_mean`` (root velocity along the heading, m/s, over every
    step), ``clip_speed`` (the clips' mean speed) and their ratio ``speed_ratio``; with alternating starts,
    ``from_reference`` and ``from_default_pose`` hold each half's fall rate and episode length;
    ``episode_paths``, one dict per episode seen from above (coordinates in m rounded to the millimetre,
    None where the state blew up): ``start`` (root x, y after the reset), ``start_heading`` (rad),
    ``path`` (root x, y after every control step), ``targets`` in order (``xy``, ``status`` "reached",
    "replaced" (unreached, by the timeout) or "open" at the end, and for the first two the ``step`` it
    ended on), ``targets_reached``, ``fell`` (terminated), ``unstable``, ``default_pose``, ``steps``. It is
    large: :func:`evaluate_run` writes it beside eval.json, not into it.
    """
    if int(episodes) < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if starts not in START_MODES:
        raise ValueError(f"starts must be one of {START_MODES}, got {starts!r}")
    env = HumanoidEnv(env) if isinstance(env, EnvConfig) else env
    if actor_critic.obs_size != env.observation_size or actor_critic.action_size != env.action_size:
        raise ValueError(f"policy sizes (obs {actor_critic.obs_size}, action {actor_critic.action_size}) do not "
                         f"fit the env (obs {env.observation_size}, action {env.action_size})")
    if discriminator is not None and discriminator.amp_obs_size != env.amp_obs_size:
        raise ValueError(f"discriminator input {discriminator.amp_obs_size} != env amp_obs_size {env.amp_obs_size}")
    metric = None
    if measure_pose:
        metric = pose_metric if pose_metric is not None else PoseErrorMetric(env.library.source_clips, env.model)
    generator = None if deterministic else torch.Generator().manual_seed(int(seed))
    was_training = actor_critic.training
    actor_critic.eval()

    lengths, returns, targets, unstable_eps = [], [], [], 0
    qpos_frames, qvel_frames, amp_frames, task_rewards, fell, paths = [], [], [], [], [], []
    for episode in range(int(episodes)):
        options = {"default_pose": bool(episode % 2)} if starts == "alternate" else None
        obs, info = env.reset(seed=int(seed) if episode == 0 else None, options=options)
        start = env.data.qpos
        path = _EpisodePath(start[:2], float(heading_angle(start[None, 3:7])[0]), info)
        steps, ret = 0, 0.0
        while True:
            x = obs[None] if obs_norm is None else obs_norm.normalize(obs[None])
            action, _, _ = actor_critic.act(torch.as_tensor(x, dtype=torch.float32),
                                            deterministic=deterministic, generator=generator)
            obs, reward, terminated, truncated, info = env.step(action[0].numpy())
            steps += 1
            ret += reward
            task_rewards.append(reward)
            data = env.data
            qpos_frames.append(data.qpos.copy())
            qvel_frames.append(data.qvel[:2].copy())
            amp_frames.append(info["amp_obs"])
            path.step(data.qpos[:2], info)
            if terminated or truncated or (max_steps is not None and steps >= max_steps):
                break
        lengths.append(steps)
        returns.append(ret)
        targets.append(info["targets_reached"])
        fell.append(bool(terminated))
        unstable_eps += int(info["unstable"])
        paths.append(path.finish(info, bool(terminated)))
    if was_training:
        actor_critic.train()

    qpos = np.stack(qpos_frames)
    finite = np.isfinite(qpos).all(axis=1)  # an exploded final state has no meaningful pose
    pose = metric.batch(qpos[finite]) if metric is not None and finite.any() else None
    disc_reward = None
    if discriminator is not None:
        amp = np.nan_to_num(np.stack(amp_frames), nan=0.0, posinf=0.0, neginf=0.0)
        amp = torch.as_tensor(amp, dtype=torch.float32)
        disc_reward = float(discriminator.style_reward(amp, style_form, normalizer=amp_norm).mean())

    heading = heading_angle(qpos[:, 3:7])
    vel = np.stack(qvel_frames)
    forward = np.nan_to_num(vel[:, 0] * np.cos(heading) + vel[:, 1] * np.sin(heading))
    clip_speed = float(np.mean([c.speed for c in env.library.clips]))
    n = int(episodes)
    fall_rate = sum(fell) / n
    no_fall_share = 1.0 - fall_rate
    targets_per_episode = float(np.mean(targets))
    mean = lambda key: float(pose[key].mean()) if pose is not None else None  # noqa: E731
    return {
        "disc_reward": disc_reward,
        "style_form": style_form if discriminator is not None else None,
        "pose_error": mean("total"),
        "pose_error_position": mean("position"),
        "pose_error_rotation": mean("rotation"),
        "pose_error_joint": mean("joint"),
        "task_completion": {"targets_per_episode": targets_per_episode, "no_fall_share": no_fall_share},
        "targets_per_episode": targets_per_episode,
        "targets_per_episode_ci95": mean_ci(targets)[1],
        "no_fall_share": no_fall_share,
        "fall_rate": fall_rate,
        "unstable_episodes": unstable_eps,
        "episode_length_mean": float(np.mean(lengths)),
        "episode_return_mean": float(np.mean(returns)),
        "task_reward_mean": float(np.mean(task_rewards)),
        "steps": int(len(task_rewards)),
        "episodes": n,
        "seed": int(seed),
        "deterministic": bool(deterministic),
        "forward_speed_mean": float(forward.mean()),
        "clip_speed": clip_speed,
        "speed_ratio": float(forward.mean()) / clip_speed if clip_speed > 0 else None,
        "starts": starts,
        **({"from_reference": _half(lengths[0::2], fell[0::2]), "from_default_pose": _half(lengths[1::2], fell[1::2])}
           if starts == "alternate" else {}),
        "episode_paths": paths,
    }


def _mm(value: float) -> float | None:
    """A coordinate rounded to the millimetre; None where the state blew up."""
    value = float(value)
    return round(value, 3) if math.isfinite(value) else None


def ended_target(previous_xy, info: Mapping[str, Any]) -> str | None:
    """How the target of ``previous_xy`` ended at the env step that returned ``info``: "reached",
    "replaced" (it moved without a reach: the timeout replaced it, uncounted), or None (still the target)."""
    if info["target_reached"]:
        return "reached"
    if not np.array_equal(np.asarray(info["target_xy"], dtype=float), np.asarray(previous_xy, dtype=float),
                          equal_nan=True):
        return "replaced"
    return None


class _EpisodePath:
    """The top-down record of one evaluation episode: its root (x, y) after every control step and every
    target it had, with how that target ended (see learner.app.paths_figure.TARGET_STATUSES)."""

    def __init__(self, root_xy, heading: float, info: Mapping[str, Any]):
        self.start = [_mm(v) for v in root_xy]
        self.heading = _mm(heading)
        self.default_pose = bool(info["default_pose"])
        self.points: list[list[float | None]] = []
        self.targets: list[dict[str, Any]] = [{"xy": [_mm(v) for v in info["target_xy"]]}]
        self._target = np.array(info["target_xy"], dtype=float)

    def step(self, root_xy, info: Mapping[str, Any]) -> None:
        self.points.append([_mm(v) for v in root_xy])
        status = ended_target(self._target, info)
        if status is not None:
            self.targets[-1].update(status=status, step=len(self.points))
            self.targets.append({"xy": [_mm(v) for v in info["target_xy"]]})
            self._target = np.array(info["target_xy"], dtype=float)

    def finish(self, info: Mapping[str, Any], terminated: bool) -> dict[str, Any]:
        self.targets[-1]["status"] = "open"
        return {"start": self.start, "start_heading": self.heading, "path": self.points, "targets": self.targets,
                "targets_reached": int(info["targets_reached"]), "fell": terminated,
                "unstable": bool(info["unstable"]), "default_pose": self.default_pose, "steps": len(self.points)}


def _half(lengths: list[int], fell: list[bool]) -> dict[str, Any]:
    """Fall rate and mean episode length of some of the episodes (None where there are none)."""
    if not lengths:
        return {"episodes": 0, "fall_rate": None, "episode_length_mean": None}
    return {"episodes": len(lengths), "fall_rate": float(np.mean(fell)), "episode_length_mean": float(np.mean(lengths))}


#: The direction probe's sectors: target directions (degrees, relative to the heading, left positive) at
#: PROBE_DISTANCE; every new target of a probe episode is drawn in its episode's sector again.
PROBE_SECTORS = {"ahead": ((-15.0, 15.0),), "side": ((75.0, 105.0), (-105.0, -75.0)),
                 "behind": ((165.0, 195.0),)}
PROBE_DISTANCE = (2.0, 3.0)


def direction_probe(run: RunArtifacts, episodes: int = 6, seed: int = 0,
                    directions: Sequence[str] | None = None) -> dict[str, dict[str, Any]]:
    """Targets per episode when every target lies ahead, to the side (left and right, half the episodes
    each) or behind at 2-3 m: whether the policy steers or only walks where its clips walk. Deterministic
    policy, ``episodes`` per direction, the run's own env otherwise; no pose error. Each direction has
    ``targets_per_episode`` with ``targets_per_episode_ci95`` (95 % t half-width over its episodes: 6
    episodes leave about +-0.4), ``fall_rate``, ``episodes`` and its ``episode_paths`` (see
    :func:`evaluate_policy`). ``directions``: some of PROBE_SECTORS' names only (None: all)."""
    out = {}
    for direction, sectors in PROBE_SECTORS.items():
        if directions is not None and direction not in directions:
            continue
        counts = [episodes // len(sectors) + (i < episodes % len(sectors)) for i in range(len(sectors))]
        reached, falls, paths = [], [], []
        for (low, high), n in zip(sectors, counts):
            if n == 0:
                continue
            env = HumanoidEnv(dataclasses.replace(run.config.env, target_distance=PROBE_DISTANCE,
                                                  target_angle=(math.radians(low), math.radians(high))))
            r = evaluate_policy(run.actor_critic, env, obs_norm=run.obs_norm, episodes=n, seed=seed,
                                measure_pose=False)
            reached.append(r["targets_per_episode"] * n)
            falls.append(r["fall_rate"] * n)
            paths += r["episode_paths"]
        out[direction] = {"targets_per_episode": sum(reached) / episodes,
                          "targets_per_episode_ci95": mean_ci([p["targets_reached"] for p in paths])[1],
                          "fall_rate": sum(falls) / episodes, "episodes": episodes, "episode_paths": paths}
    return out


def with_target_timeout(run: RunArtifacts, seconds: float | None) -> RunArtifacts:
    """``run`` with its env (and config) replacing an unreached target after ``seconds`` (0: never; None:
    the run's own ``env.target_timeout_seconds``, ``run`` itself)."""
    if seconds is None or seconds == run.config.env.target_timeout_seconds:
        return run
    env_config = dataclasses.replace(run.config.env, target_timeout_seconds=float(seconds))
    return dataclasses.replace(run, config=dataclasses.replace(run.config, env=env_config),
                               env=HumanoidEnv(env_config))


def evaluate_run(run_dir: Path, episodes: int = 20, seed: int = 0, deterministic: bool = True,
                 out: Path | None = None, probe_episodes: int = 0, paths: bool = True,
                 target_timeout: float | None = 0.0) -> dict[str, Any]:
    """Evaluate the latest checkpoint of ``run_dir`` (see :func:`evaluate_policy`); writes ``out`` (default
    ``RUN/eval.json``) atomically and returns the same dict (with ``step``, ``env_steps``, ``checkpoint``,
    ``motions``, and with ``probe_episodes`` > 0 the :func:`direction_probe` under ``direction_probe``),
    without the episodes' paths: ``paths`` True writes those beside ``out`` instead, as a gzipped JSON
    sidecar and figures (``RUN/eval_paths.json.gz``, ``eval_paths.png``, with a probe
    ``eval_probe_paths.png``; learner.app.paths_figure).

    ``target_timeout``: seconds after which an unreached target is replaced during the evaluation; 0 (the
    default) keeps every target until it is reached, the task itself, so that a run trained with
    ``env.target_timeout_seconds`` (a training device) is scored like any other; None uses the run's own.
    A run trained with a timeout and scored without also gets ``with_training_timeout``: its targets per
    episode and fall rate with that timeout (same episodes and seed, no pose error).

    Raises CheckpointError naming the file for a missing / invalid config.json or checkpoint.
    """
    trained = load_run(Path(run_dir))
    run = with_target_timeout(trained, target_timeout)
    timeout = run.config.env.target_timeout_seconds
    result = evaluate_policy(run.actor_critic, run.env, obs_norm=run.obs_norm, discriminator=run.discriminator,
                             amp_norm=run.amp_norm, style_form=run.config.amp.form, episodes=episodes,
                             seed=seed, deterministic=deterministic)
    result.update({"step": run.step, "env_steps": run.env_steps, "checkpoint": run.checkpoint.name,
                   "motions": list(run.config.env.motions), "target_timeout_seconds": timeout,
                   "training_target_timeout_seconds": trained.config.env.target_timeout_seconds})
    if run is not trained and trained.config.env.target_timeout_seconds > 0:
        cut = evaluate_policy(trained.actor_critic, trained.env, obs_norm=trained.obs_norm, episodes=episodes,
                              seed=seed, deterministic=deterministic, measure_pose=False)
        result["with_training_timeout"] = {"targets_per_episode": cut["targets_per_episode"],
                                           "fall_rate": cut["fall_rate"]}
    episode_paths = result.pop("episode_paths")
    probe_paths = None
    if probe_episodes > 0:
        result["direction_probe"] = direction_probe(run, probe_episodes, seed)
        probe_paths = {d: p.pop("episode_paths") for d, p in result["direction_probe"].items()}
    out = run.run_dir / EVAL_FILE if out is None else Path(out)
    write_json_atomic(out, result)
    if paths:
        from learner.app.paths_figure import write_eval_paths

        write_eval_paths(out, episode_paths, run_name=run.run_dir.resolve().name, step=run.step,
                         radius=run.config.env.target_reached_radius, probe=probe_paths)
    return result

