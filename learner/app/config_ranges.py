"""The sensible range of every numeric setting of a run, declared once here and checked by
``TrainConfig.validate`` (each section's own checks cover types and relations between its fields)."""
from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, NamedTuple

#: The most seconds a run waits for a cluster or an actor: a week.
_WEEK = 7 * 24 * 3600.0
_INT_LIMIT = 2**53 - 1  # what the balancer keeps exactly (balancer.config.INT_LIMIT)


class Range(NamedTuple):
    """Inclusive bounds of one setting (of each element, for a tuple-valued one); None is allowed
    where the field's default may be None."""

    low: float
    high: float
    why: str = ""


#: ``section.field`` -> its range. The PD ranges are where the humanoid under random actions stays
#: numerically stable at 120 Hz (with EnvConfig's check that damping keeps up with stiffness); the
#: optimiser ranges are far outside any useful value, so that only a
#: typo (1e308) is refused, before it turns the networks into NaN.
RANGES: dict[str, Range] = {
    # run
    "run.iterations": Range(1, 10**8),
    "run.actors": Range(1, 4096),
    "run.envs_per_actor": Range(1, 65_536),
    "run.horizon": Range(1, 100_000),
    "run.seed": Range(0, 2**32 - 1),
    "run.metrics_port": Range(0, 65_534),
    "run.checkpoint_every": Range(1, 10**8),
    "run.learner_threads": Range(1, 1024),
    "run.sim_threads": Range(1, 1024),
    "run.status_every": Range(1, 10**8),
    "run.memory_every": Range(1, 10**8),
    "run.max_actor_restarts": Range(0, 10**6),
    "run.actor_restart_window": Range(1, 10**8),
    "run.connect_timeout": Range(0.001, _WEEK, "seconds"),
    "run.actor_start_timeout": Range(0.001, _WEEK, "seconds"),
    # env
    "env.control_hz": Range(1, 1000, "Hz"),
    "env.sim_hz": Range(1, 10_000, "Hz"),
    "env.episode_seconds": Range(0.01, 3600, "seconds"),
    "env.default_pose_share": Range(0, 1),
    "env.rsi_grid_hz": Range(1, 10_000, "Hz"),
    "env.fall_height": Range(0, 2, "m; the pelvis stands at about 0.9 m"),
    "env.termination_grace_steps": Range(0, 10**6, "control steps"),
    "env.target_distance": Range(0, 100, "m"),
    "env.target_angle": Range(-2 * math.pi, 2 * math.pi, "rad"),
    "env.target_reached_radius": Range(0.001, 100, "m"),
    "env.target_speed": Range(0, 20, "m/s"),
    "env.target_timeout_seconds": Range(0, 3600, "seconds; 0 = never"),
    "env.action_scale": Range(0.01, 2, "of each joint's half range; above 1 the PD targets leave the joint range"),
    "env.pd_kp_scale": Range(0, 2, "of the MJCF's stiffness, and at most twice pd_kd_scale"),
    "env.pd_kd_scale": Range(0.5, 10, "of the MJCF's damping"),
    "env.amp_num_frames": Range(1, 64, "frames"),
    "env.reset_lift_margin": Range(0, 1, "m"),
    # network
    "network.policy_hidden": Range(1, 16_384, "units per layer"),
    "network.disc_hidden": Range(1, 16_384, "units per layer"),
    "network.init_log_std": Range(-20, 2, "log of the action std in normalised units"),
    "network.final_log_std": Range(-20, 2, "log of the action std in normalised units"),
    # ppo
    "ppo.clip_eps": Range(0, 1),
    "ppo.epochs": Range(1, 1000),
    "ppo.minibatch_size": Range(1, 2**24),
    "ppo.actor_lr": Range(1e-9, 1),
    "ppo.critic_lr": Range(1e-9, 1),
    "ppo.value_loss_coef": Range(0, 1e3),
    "ppo.entropy_coef": Range(0, 1),
    "ppo.max_grad_norm": Range(1e-6, 1e6),
    "ppo.gamma": Range(0, 1),
    "ppo.lam": Range(0, 1),
    "ppo.value_clip_eps": Range(0, 100),
    "ppo.bound_loss_coef": Range(0, 1e4),
    "ppo.action_bound": Range(0.01, 100),
    "ppo.target_kl": Range(1e-6, 100),
    "ppo.adam_eps": Range(1e-12, 1),
    "ppo.max_behaviour_weight": Range(1, 1e3),
    "ppo.desired_kl": Range(1e-6, 100),
    "ppo.actor_lr_range": Range(1e-9, 1),
    # amp
    "amp.disc_lr": Range(1e-9, 1),
    "amp.gp_weight": Range(0, 1e4),
    "amp.logit_reg_weight": Range(0, 1e3),
    "amp.weight_decay": Range(0, 1),
    "amp.replay_size": Range(1, 10**7, "transitions"),
    "amp.replay_fraction": Range(0, 1),
    "amp.disc_minibatch_size": Range(1, 2**24),
    "amp.disc_epochs": Range(1, 1000),
    "amp.max_grad_norm": Range(1e-6, 1e6),
    "amp.adam_betas": Range(0, 1),
    # balancer
    "balancer.alpha": Range(0, 1),
    "balancer.w_min": Range(1e-6, 1e6),
    "balancer.w_max": Range(1e-6, 1e6),
    "balancer.warmup_end": Range(0, 1),
    "balancer.transition_end": Range(0, 1),
    "balancer.update_interval": Range(1, _INT_LIMIT),
    "balancer.total_steps": Range(1, _INT_LIMIT),
    "balancer.fixed_task_weight": Range(0, 1),
    "balancer.max_actor_id_chars": Range(1, _INT_LIMIT),
    "balancer.max_actors": Range(1, _INT_LIMIT),
    "balancer.max_count": Range(1, _INT_LIMIT),
    "balancer.max_seq": Range(1, _INT_LIMIT),
    "balancer.max_seq_jump": Range(1, _INT_LIMIT),
    "balancer.max_message_bytes": Range(1, _INT_LIMIT),
    "balancer.max_magnitude": Range(1e-6, 1e30, "largest mean |r| a report may carry"),
}


def numeric_fields(section: Any) -> list[str]:
    """The fields of a section dataclass whose value is a number or a tuple of numbers (None aside)."""
    names = []
    for f in dataclasses.fields(section):
        value = getattr(section, f.name)
        values = value if isinstance(value, tuple) else (value,)
        if values and all(_is_number(v) for v in values if v is not None) and any(v is not None for v in values):
            names.append(f.name)
    return names


def out_of_range(section_name: str, section: Any) -> str | None:
    """The message for the first numeric field of ``section`` outside its declared range (or that has
    none), else None."""
    for name in numeric_fields(section):
        key = f"{section_name}.{name}"
        value = getattr(section, name)
        bounds = RANGES.get(key)
        if bounds is None:
            return f"{key} = {value!r}: no range is declared for this setting (learner/app/config_ranges.py)"
        for v in value if isinstance(value, tuple) else (value,):
            if v is not None and not (bounds.low <= v <= bounds.high):
                unit = f" ({bounds.why})" if bounds.why else ""
                return f"{key} = {value!r}: expected {_text(bounds.low)} .. {_text(bounds.high)}{unit}"
    return None


def _is_number(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _text(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)
