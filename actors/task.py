"""The target-location task: reach a point on the ground while staying up. Pure numpy functions (leading
dimensions broadcast: one env or N), with plain-float twins for one env. Two reward forms (``env.task_form``):

``amp`` (the AMP paper, Peng et al. 2021):  r = 0.7 exp(-0.5 d^2) + 0.3 exp(-max(0, v* - u.v)^2)
``location`` (ASE's location task, Peng et al. 2022):
    r = 0.5 exp(-0.5 d^2) + 0.4 exp(-4 max(0, v* - u.v)^2) [0 when u.v <= 0] + 0.1 max(0, u.f),
    with the velocity and facing terms 1 within d^2 < 0.5 m^2 (on the target, standing still is right).

d: horizontal distance root -> target, u: unit vector root -> target, v: root horizontal velocity,
f: the root's heading direction, v*: target speed. When d is (numerically) zero, u is undefined and the
velocity term is taken as 1 (the character is on the target).
"""
from __future__ import annotations

import math

import numpy as np

from motions.rotations import to_heading_frame

#: Size of the task observation: the target's (x, y) in the character's heading frame.
TASK_OBS_SIZE = 2

POSITION_WEIGHT = 0.7
VELOCITY_WEIGHT = 0.3
POSITION_SCALE = 0.5  # exp(-POSITION_SCALE * d^2)
_EPS = 1e-9


def task_reward(root_xy, root_vel_xy, target_xy, v_star) -> np.ndarray:
    """r_task for horizontal root position/velocity (..., 2), target (..., 2) and speed v* (...)."""
    return reward_and_distance(root_xy, root_vel_xy, target_xy, v_star)[0]


def reward_and_distance(root_xy, root_vel_xy, target_xy, v_star) -> tuple[np.ndarray, np.ndarray]:
    """(r_task, d): the reward of task_reward and the horizontal distance d to the target.

    Written with few numpy calls (the env calls it every control step for all its envs, where each call
    costs more than its arithmetic)."""
    delta = np.subtract(target_xy, root_xy, dtype=float)
    sq = delta * delta
    d2 = sq[..., 0] + sq[..., 1]
    dist = np.sqrt(d2)
    along = delta * root_vel_xy
    towards = along[..., 0] + along[..., 1]  # |d| (u.v)
    away = dist > _EPS
    if away.all():
        shortfall = np.maximum(v_star - towards / dist, 0.0)
        vel_term = np.exp(-shortfall * shortfall)
    else:  # on the target: u undefined, the velocity term is 1 there
        shortfall = np.maximum(v_star - towards / np.where(away, dist, 1.0), 0.0)
        vel_term = np.where(away, np.exp(-shortfall * shortfall), 1.0)
    return POSITION_WEIGHT * np.exp(-POSITION_SCALE * d2) + VELOCITY_WEIGHT * vel_term, dist


#: The task reward forms (``env.task_form``), see the module docstring.
TASK_FORMS = ("amp", "location")
LOCATION_WEIGHTS = (0.5, 0.4, 0.1)  # position, velocity, facing
LOCATION_VELOCITY_SCALE = 4.0
LOCATION_NEAR_SQ = 0.5  # m^2: within it the velocity and facing terms are 1


def location_reward_and_distance(root_xy, root_vel_xy, target_xy, v_star, cos_heading, sin_heading
                                 ) -> tuple[np.ndarray, np.ndarray]:
    """(r_task, d) of the ``location`` form; the heading as its cosine and sine (...)."""
    delta = np.subtract(target_xy, root_xy, dtype=float)
    d2 = delta[..., 0] ** 2 + delta[..., 1] ** 2
    dist = np.sqrt(d2)
    inv = 1.0 / np.maximum(dist, _EPS)
    speed_towards = (delta[..., 0] * root_vel_xy[..., 0] + delta[..., 1] * root_vel_xy[..., 1]) * inv
    shortfall = np.maximum(v_star - speed_towards, 0.0)
    vel_term = np.where(speed_towards > 0.0, np.exp(-LOCATION_VELOCITY_SCALE * shortfall * shortfall), 0.0)
    facing = np.maximum((delta[..., 0] * cos_heading + delta[..., 1] * sin_heading) * inv, 0.0)
    near = d2 < LOCATION_NEAR_SQ
    vel_term = np.where(near, 1.0, vel_term)
    facing = np.where(near, 1.0, facing)
    w_pos, w_vel, w_face = LOCATION_WEIGHTS
    return w_pos * np.exp(-POSITION_SCALE * d2) + w_vel * vel_term + w_face * facing, dist


def place_target(root_xy, heading, u_distance, u_angle,
                 distance_range: tuple[float, float], angle_range: tuple[float, float]) -> np.ndarray:
    """Targets (..., 2) from uniforms u in [0, 1): distance and direction (relative to the heading)
    uniform in their ranges. The env draws the uniforms from each env's own generator."""
    dist = distance_range[0] + np.asarray(u_distance, dtype=float) * (distance_range[1] - distance_range[0])
    angle = heading + angle_range[0] + np.asarray(u_angle, dtype=float) * (angle_range[1] - angle_range[0])
    root_xy = np.asarray(root_xy, dtype=float)
    out = np.empty(np.broadcast_shapes(root_xy.shape[:-1], np.shape(dist), np.shape(angle)) + (2,))
    out[..., 0] = root_xy[..., 0] + dist * np.cos(angle)
    out[..., 1] = root_xy[..., 1] + dist * np.sin(angle)
    return out


def place_target_scalar(root_x: float, root_y: float, heading: float, u_distance: float, u_angle: float,
                        distance_range: tuple[float, float], angle_range: tuple[float, float]) -> tuple[float, float]:
    """place_target for one env in plain floats (numpy's per-call cost dominates at this size)."""
    dist = distance_range[0] + u_distance * (distance_range[1] - distance_range[0])
    angle = heading + angle_range[0] + u_angle * (angle_range[1] - angle_range[0])
    return root_x + dist * math.cos(angle), root_y + dist * math.sin(angle)


def heading_frame_scalar(dx: float, dy: float, heading: float) -> tuple[float, float]:
    """motions.rotations.to_heading_frame for one (dx, dy) in plain floats."""
    c, s = math.cos(heading), math.sin(heading)
    return c * dx + s * dy, c * dy - s * dx


def target_in_heading_frame(root_xy, heading, target_xy) -> np.ndarray:
    """The target relative to the root, rotated by -heading (x forward, y left), shape (..., 2)."""
    delta = np.asarray(target_xy, dtype=float) - np.asarray(root_xy, dtype=float)
    return to_heading_frame(delta, np.cos(heading), np.sin(heading))
