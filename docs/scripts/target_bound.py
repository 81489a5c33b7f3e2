"""Recipe analysis: how many targets per episode could any walker reach on the env's target draw? A
unicycle that always moves at speed v and turns towards its target at up to w deg/s, on the same draw as
the env (distance, direction, reach radius, timeout, episode length, control rate), beside how fast the
dataset's clips turn and, given an eval's paths, how fast a policy walks and turns.

python docs/scripts/target_bound.py [--run RUN_DIR] [--speed 0.8,0.9,1.2] [--turn-rate 45,90,180]
    [--timeout SECONDS] [--motion locomotion] [--paths RUN/eval_paths.json.gz] [--episodes 20000] [--probe]
"""
from __future__ import annotations

import argparse
import gzip
import json
import math
from pathlib import Path

import dataclasses

import numpy as np

from actors.env_config import EnvConfig
from learner.app.evaluate import PROBE_DISTANCE, PROBE_SECTORS
from motions.dataset import load_motions
from motions.rotations import heading_angle


def targets_per_episode(speed: float, turn_rate_deg: float, env: EnvConfig, timeout: float,
                        episodes: int, seed: int = 0) -> float:
    """Mean targets reached per episode by the unicycle (heading at the start uniform, targets drawn
    relative to the heading as the env draws them; one control step per integration step)."""
    rng = np.random.default_rng(seed)
    dt, steps = 1.0 / env.control_hz, int(round(env.episode_seconds * env.control_hz))
    max_turn = math.radians(turn_rate_deg) * dt
    timeout_steps = int(round(timeout * env.control_hz))
    xy, heading = np.zeros((episodes, 2)), rng.uniform(-math.pi, math.pi, episodes)

    def draw(idx):
        d = rng.uniform(*env.target_distance, idx.size)
        a = heading[idx] + rng.uniform(*env.target_angle, idx.size)
        return xy[idx] + np.stack([d * np.cos(a), d * np.sin(a)], axis=1)

    everyone = np.arange(episodes)
    target, since, reached = draw(everyone), np.zeros(episodes, int), np.zeros(episodes, int)
    for _ in range(steps):
        delta = target - xy
        bearing = np.arctan2(delta[:, 1], delta[:, 0])
        error = (bearing - heading + math.pi) % (2 * math.pi) - math.pi
        heading += np.clip(error, -max_turn, max_turn)
        xy += speed * dt * np.stack([np.cos(heading), np.sin(heading)], axis=1)
        since += 1
        hit = np.linalg.norm(target - xy, axis=1) < env.target_reached_radius
        reached += hit
        replace = hit | (since >= timeout_steps) if timeout_steps else hit
        idx = np.flatnonzero(replace)
        if idx.size:
            target[idx], since[idx] = draw(idx), 0
    return float(reached.mean())


def windowed_turn_rates(heading: np.ndarray, rate_hz: float, window: float = 1.0) -> np.ndarray:
    """|heading change| over every ``window``-second stretch, in deg/s (heading unwrapped, rad)."""
    n = max(1, int(round(window * rate_hz)))
    unwrapped = np.unwrap(heading)
    return np.degrees(np.abs(unwrapped[n:] - unwrapped[:-n])) / window


def clip_turning(motion: str) -> list[dict]:
    rows = []
    for clip in load_motions([motion]).clips:
        rates = windowed_turn_rates(heading_angle(clip.qpos[:, 3:7]), clip.fps)
        rows.append({"clip": clip.name, "speed": clip.speed, "turn_p50": float(np.percentile(rates, 50)),
                     "turn_p95": float(np.percentile(rates, 95)), "turn_max": float(rates.max())})
    return rows


def policy_motion(paths_file: Path, control_hz: int) -> dict:
    """Speed and 1-s turn rates of the root's direction of travel over an eval's episodes (paths sidecar)."""
    with gzip.open(paths_file, "rt") as f:
        episodes = json.load(f)["episodes"]
    speeds, rates = [], []
    for e in episodes:
        points = np.array([p for p in e["path"] if p[0] is not None], dtype=float)
        if len(points) < control_hz + 2:
            continue
        step = np.diff(points, axis=0)
        speeds.append(np.linalg.norm(step, axis=1).mean() * control_hz)
        rates.append(windowed_turn_rates(np.arctan2(step[:, 1], step[:, 0]), control_hz))
    rates = np.concatenate(rates)
    return {"speed": float(np.mean(speeds)), "turn_p50": float(np.percentile(rates, 50)),
            "turn_p95": float(np.percentile(rates, 95)), "turn_max": float(rates.max())}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", help="take the target draw from this run's config.json (default: EnvConfig's)")
    p.add_argument("--speed", default="0.8,0.9,1.2", help="walker speeds, m/s")
    p.add_argument("--turn-rate", default="45,90,180", help="turn rates, deg/s")
    p.add_argument("--timeout", type=float, default=None,
                   help="target timeout in s (default: the run's, 0 = never); also printed without one")
    p.add_argument("--motion", default="locomotion", help="dataset whose clips' turning to print")
    p.add_argument("--paths", help="an eval's eval_paths.json.gz: the policy's own speed and turning")
    p.add_argument("--episodes", type=int, default=20000)
    p.add_argument("--probe", action="store_true", help="also the bound in eval's direction probe (2-3 m)")
    args = p.parse_args()

    env = EnvConfig()
    if args.run:
        env = EnvConfig(**{k: tuple(v) if isinstance(v, list) else v
                           for k, v in json.loads((Path(args.run) / "config.json").read_text())["env"].items()})
    timeouts = sorted({env.target_timeout_seconds if args.timeout is None else args.timeout, 0.0}, reverse=True)
    print(f"target draw: {env.target_distance[0]:g}-{env.target_distance[1]:g} m, "
          f"{math.degrees(env.target_angle[0]):.0f} to {math.degrees(env.target_angle[1]):.0f} deg, radius "
          f"{env.target_reached_radius:g} m, {env.episode_seconds:g} s episodes")
    print("clips (turn rate over 1-s windows, deg/s):")
    for r in clip_turning(args.motion):
        print(f"  {r['clip']:<28} speed {r['speed']:.2f} m/s  turn median {r['turn_p50']:5.1f}  "
              f"95 % {r['turn_p95']:5.1f}  max {r['turn_max']:5.1f}")
    if args.paths:
        r = policy_motion(Path(args.paths), env.control_hz)
        print(f"policy ({args.paths}): speed {r['speed']:.2f} m/s  turn median {r['turn_p50']:.1f}  "
              f"95 % {r['turn_p95']:.1f}  max {r['turn_max']:.1f} deg/s")
    print("unicycle bound, targets per episode:")
    for timeout in timeouts:
        for v in (float(s) for s in args.speed.split(",")):
            cells = [f"{float(w):g} deg/s {targets_per_episode(v, float(w), env, timeout, args.episodes):.2f}"
                     for w in args.turn_rate.split(",")]
            print(f"  timeout {timeout:g} s, {v:g} m/s: " + "   ".join(cells))
    if args.probe:
        print("unicycle bound in the direction probe (targets 2-3 m, no timeout), targets per episode:")
        for direction, sectors in PROBE_SECTORS.items():
            for v in (float(s) for s in args.speed.split(",")):
                cells = []
                for w in (float(x) for x in args.turn_rate.split(",")):
                    per_sector = [targets_per_episode(v, w, dataclasses.replace(
                        env, target_distance=PROBE_DISTANCE, target_angle=(math.radians(lo), math.radians(hi))),
                        0.0, args.episodes) for lo, hi in sectors]
                    cells.append(f"{w:g} deg/s {np.mean(per_sector):.2f}")
                print(f"  {direction:<6} {v:g} m/s: " + "   ".join(cells))


if __name__ == "__main__":
    main()
