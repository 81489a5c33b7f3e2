"""The `phased-amp` command line: the one entry point users run.

Sub-commands: `motions` lists the shipped reference clips, `bench` runs the shipped benchmarks,
`train` runs AMP training (local Ray by default, a cluster with --address), `eval` scores a run,
`diagnose` shows what tells its motion from the clip, `experiment` trains, judges and tabulates a grid of runs,
`export-tensorboard` writes TensorBoard event files for existing runs.
Each sub-command imports only what it needs, so `phased-amp motions` starts in well under a second.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shlex
import signal
import sys
from pathlib import Path

def _cmd_motions(args: argparse.Namespace) -> int:
    from motions import SHIPPED_NAMES, MotionError, describe, load_dataset

    if args.motion is None:  # one line per shipped clip and dataset
        print(f"{'motion':<11} {'clips':>5} {'seconds':>8} {'path speed m/s':>15} {'turns deg':>10}  description")
        for name in SHIPPED_NAMES:
            dataset = load_dataset(name)
            rows = describe(dataset)
            speeds = sorted(r["speed"] for r in rows)
            speed = f"{speeds[0]:.2f}" if speeds[0] == speeds[-1] else f"{speeds[0]:.2f}-{speeds[-1]:.2f}"
            print(f"{name:<11} {len(rows) + sum(r['mirror'] for r in rows):>5} "
                  f"{sum(r['duration'] * (1 + r['mirror']) for r in rows):>8.1f} {speed:>15} "
                  f"{max(r['heading_range_deg'] for r in rows):>10.0f}  {dataset.spec.description}")
        print("(`phased-amp motions NAME|FILE` lists a dataset's clips; `--motion` takes any of these, a clip "
              "file or a dataset .toml)")
        return 0
    try:
        dataset = load_dataset(args.motion)
    except MotionError as exc:
        print(f"phased-amp motions: {exc}", file=sys.stderr)
        return 2
    print(f"{dataset.spec.name}: {dataset.spec.description}")
    print(f"{'clip':<30} {'fps':>4} {'seconds':>8} {'path m/s':>9} {'turns deg':>10} {'loop':>5} {'mirror':>6} "
          f"{'share':>6}")
    for r in describe(dataset):
        print(f"{r['clip']:<30} {r['fps']:>4.0f} {r['duration']:>8.2f} {r['speed']:>9.2f} "
              f"{r['heading_range_deg']:>10.0f} {str(r['loop']):>5} {str(r['mirror']):>6} {r['share']:>6.3f}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    # The benchmarks live in the source checkout, beside the packages, and are not installed.
    source_root = Path(__file__).resolve().parents[2]
    if not (source_root / "benchmarks" / "__main__.py").is_file():
        print("phased-amp bench: the benchmarks ship with the source checkout (benchmarks/), not with an "
              "installed wheel; run `python -m benchmarks` there", file=sys.stderr)
        return 2
    if str(source_root) not in sys.path:
        sys.path.insert(0, str(source_root))
    from benchmarks.__main__ import run
    from learner.app.config import ConfigError

    try:
        run(args.part, args.seconds, args.json, args.minutes, args.seed, args.from_run)
    except ConfigError as exc:
        print(f"phased-amp bench: {exc}", file=sys.stderr)
        return 2
    return 0


# Flags that shape what a run computes: fixed by config.json once a run exists.
_RUN_SHAPING_FLAGS = ("motion", "schedule", "alpha", "update_interval", "iterations", "actors", "envs_per_actor",
                      "horizon", "seed", "overlap", "learner_threads", "style_form")


def _train_config(args: argparse.Namespace):
    from learner.app.config import ConfigError, TrainConfig, preset_config

    if args.out is None:
        args.out = f"runs/{Path(args.motion or 'walk').stem}-{args.schedule or 'phased'}"
    run_dir = Path(args.out)
    if args.resume:
        given = [f"--{name.replace('_', '-')}" for name in _RUN_SHAPING_FLAGS if getattr(args, name) is not None]
        if args.set:
            given.append("--set")
        if given or args.preset != "default":
            raise ConfigError(f"--resume continues {run_dir} with its saved config.json; drop "
                              f"{', '.join(given + (['--preset'] if args.preset != 'default' else []))} "
                              f"(only --address, --metrics-port, --no-tensorboard, --connect-timeout and --device "
                              f"may change)")
        saved = run_dir / "config.json"
        if not saved.is_file():
            raise ConfigError(f"--resume: {saved} does not exist (nothing to resume)")
        config = TrainConfig.load(saved)
        # Where and how the resumed run is watched may change; what it computes may not.
        config.run.address, config.run.metrics_port = args.address, args.metrics_port
        config.run.tensorboard = args.tensorboard is None  # as the resuming command says, like the port
        changes = {k: v for k, v in (("connect_timeout", args.connect_timeout), ("device", args.device)) if v is not None}
        if changes:  # through the dataclass again, which validates them
            config.run = dataclasses.replace(config.run, **changes)
        return config
    overrides = {k: v for k, v in {
        "motion": args.motion, "iterations": args.iterations, "actors": args.actors,
        "envs_per_actor": args.envs_per_actor, "horizon": args.horizon, "seed": args.seed,
        "out": str(run_dir), "address": args.address, "metrics_port": args.metrics_port,
        "overlap": args.overlap, "learner_threads": args.learner_threads, "sim_threads": args.sim_threads,
        "schedule": args.schedule, "alpha": args.alpha,
        "update_interval": args.update_interval, "connect_timeout": args.connect_timeout,
        "device": args.device, "tensorboard": args.tensorboard}.items() if v is not None}
    config = preset_config(args.preset, **overrides)
    if args.style_form:
        config.amp.form = args.style_form
    return config.with_settings(args.set or ()).validate()


def _cmd_train(args: argparse.Namespace) -> int:
    from learner.app.config import ConfigError
    from learner.app.checkpoint import CheckpointError, list_checkpoints
    from learner.app.cli_checks import check_train_start, write_error_line
    from learner.app.run_lock import check_run_folder_free
    from learner.app.tensorboard_log import TENSORBOARD_DIR, check_event_folder

    try:
        config = _train_config(args)
        run_dir = Path(config.run.out if not args.resume else args.out)
        check_train_start(config, run_dir)
        check_run_folder_free(run_dir)  # the lock itself is taken where the folder is written (Trainer)
        if config.run.tensorboard:
            check_event_folder(run_dir / TENSORBOARD_DIR)
        if not args.resume and list_checkpoints(run_dir):
            raise ConfigError(f"{run_dir} already holds a run with checkpoints: pass --resume to continue it, "
                              f"or choose another --out")
    except (ConfigError, CheckpointError) as exc:
        print(f"phased-amp train: {exc}", file=sys.stderr)
        return 2
    from learner.app.training import run_training

    try:
        if _learner_placement(config) == "cluster":
            from learner.app.learner_placement import run_on_cluster

            summary = run_on_cluster(config, run_dir, args.resume, _cluster_gpus())
        else:
            summary = run_training(config, run_dir, args.resume)
    except (CheckpointError, ConfigError, OSError) as exc:
        print(f"phased-amp train: {write_error_line(exc, run_dir) if isinstance(exc, OSError) else exc}",
              file=sys.stderr)
        return 2
    except Exception as exc:  # the cluster-placed learner's error, as Ray returns it
        cause = getattr(exc, "cause", None)
        if isinstance(cause, (CheckpointError, ConfigError, OSError)):
            print(f"phased-amp train: {write_error_line(cause, run_dir) if isinstance(cause, OSError) else cause}",
                  file=sys.stderr)
            return 2
        raise
    if summary.get("non_finite"):
        saved = list_checkpoints(run_dir)
        print(f"phased-amp train: stopped: {summary['non_finite']}; nothing of that step was written, the last good "
              f"checkpoint is {saved[-1] if saved else 'none (the run had not saved one yet)'}", file=sys.stderr)
        return 3
    if summary["gave_up"]:
        print(f"phased-amp train: {summary['gave_up']}; continue with `phased-amp train --resume --out {run_dir}`",
              file=sys.stderr)
        return 3
    if summary["interrupted"]:
        where = (f"after step {summary['steps']}: checkpoint written" if summary["steps"] is not None else
                 "(the learner task did not report its last step: its newest checkpoint is kept)")
        print(f"interrupted {where}; continue with `phased-amp train --resume --out {run_dir}`", file=sys.stderr)
        return 128 + summary["signal"]  # the shell's status for a process ended by that signal
    print(f"done: {summary['steps']} steps, {summary['env_steps']:,} env steps in {summary['wall_seconds']:.0f} s; "
          f"curves {summary['curves']}, metrics {run_dir / 'metrics.jsonl'}")
    return 0


def _learner_placement(config) -> str:
    """Where the learner runs (learner.app.learner_placement); Ray is started here only when that needs
    the cluster's resources (an --address, or placement ``cluster``)."""
    rc = config.run
    if rc.learner_placement == "driver" or (rc.learner_placement == "auto" and rc.address is None):
        return "driver"
    import torch

    from actors.ray_setup import ClusterUnreachable, start_ray
    from learner.app.config import ConfigError
    from learner.app.learner_placement import choose_placement

    try:
        start_ray(rc.address, num_cpus=max(2, rc.actors), log_to_driver=True, connect_timeout=rc.connect_timeout)
    except ClusterUnreachable as exc:
        raise ConfigError(str(exc)) from None
    return choose_placement(config, torch.cuda.is_available(), _cluster_gpus())


def _cluster_gpus() -> float:
    import ray

    return float(ray.cluster_resources().get("GPU", 0)) if ray.is_initialized() else 0.0


def _cmd_eval(args: argparse.Namespace) -> int:
    from learner.app.checkpoint import CheckpointError
    from learner.app.config import ConfigError
    from learner.app.evaluate import evaluate_run
    from learner.app.cli_checks import check_eval_args

    try:
        out = Path(args.out) if args.out else Path(args.run) / "eval.json"
        check_eval_args(args.episodes, args.seed, out)
        if args.directions < 0:
            raise ConfigError(f"--directions {args.directions}: expected episodes per direction >= 0")
        result = evaluate_run(Path(args.run), episodes=args.episodes, seed=args.seed, out=out,
                              probe_episodes=args.directions, paths=not args.no_paths,
                              target_timeout=None if args.training_timeout else 0.0)
    except (CheckpointError, ConfigError) as exc:
        print(f"phased-amp eval: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2, sort_keys=True))
    print(f"wrote {out}")
    if not args.no_paths:
        from learner.app.paths_figure import path_files

        files = path_files(out)
        probe = f", the probe's in {files['probe_figure']}" if args.directions > 0 else ""
        print(f"drew the episodes' paths from above in {files['figure']}{probe} (data: {files['data']})")
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from learner.app.checkpoint import CheckpointError
    from learner.app.config import ConfigError
    from learner.app.render import render_run
    from learner.app.cli_checks import check_render_args

    try:
        check_render_args(args.seed, Path(args.out))
        result = render_run(Path(args.run), Path(args.out), seconds=args.seconds, seed=args.seed,
                            from_default_pose=args.from_default_pose, width=args.width, height=args.height,
                            fps=args.fps, reference=not args.no_reference,
                            target_timeout=None if args.training_timeout else 0.0)
    except (CheckpointError, ConfigError, ValueError) as exc:
        print(f"phased-amp render: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {result['out']}: {result['frames']} frames, {result['seconds']:.1f} s simulated"
          f", {result['targets_reached']} targets reached"
          f"{', ' + str(result['targets_replaced']) + ' replaced unreached' if result['targets_replaced'] else ''}"
          f"{', the character fell' if result['fell'] else ''} ({result['checkpoint']}, MUJOCO_GL={result['backend']})")
    return 0


def _cmd_play(args: argparse.Namespace) -> int:
    from learner.app.checkpoint import CheckpointError
    from learner.app.cli_checks import check_seconds, check_seed
    from learner.app.config import ConfigError
    from learner.app.play import check_viewer_environment, play_run

    try:
        check_seed(args.seed)
        if args.seconds is not None:
            check_seconds(args.seconds)
        check_viewer_environment()  # before anything imports mujoco
        result = play_run(Path(args.run), seconds=args.seconds, seed=args.seed,
                          target_timeout=None if args.training_timeout else 0.0)
    except (CheckpointError, ConfigError) as exc:
        print(f"phased-amp play: {exc}", file=sys.stderr)
        return 2
    return 130 if result["interrupted"] else 0


def _cmd_export(args: argparse.Namespace) -> int:
    from learner.app.checkpoint import CheckpointError, export_policy
    from learner.app.cli_checks import check_writable_folder
    from learner.app.config import ConfigError

    try:
        check_writable_folder(Path(args.out))
        path = export_policy(Path(args.run), Path(args.out))
    except (CheckpointError, ConfigError, OSError) as exc:
        print(f"phased-amp export: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB) and the run's files beside it in {args.out}")
    return 0


def _cmd_export_tensorboard(args: argparse.Namespace) -> int:
    from learner.app.config import ConfigError
    from learner.app.tensorboard_log import export_tensorboard

    try:
        written = export_tensorboard([Path(r) for r in args.run], Path(args.out))
    except (ConfigError, OSError) as exc:
        print(f"phased-amp export-tensorboard: {exc}", file=sys.stderr)
        return 2
    for source, folder, steps in written:
        print(f"wrote {folder}: {steps} steps from {source}")
    print(f"view them with: tensorboard --logdir {args.out}")
    return 0


def _cmd_diagnose(args: argparse.Namespace) -> int:
    from learner.app.checkpoint import CheckpointError
    from learner.app.config import ConfigError
    from learner.app.diagnose import diagnose_run, format_report

    if args.memory is not None:
        return _diagnose_memory(args)
    try:
        result = diagnose_run(Path(args.run), num_envs=args.envs, steps=args.steps, seed=args.seed,
                              top=args.top, out=Path(args.out) if args.out else None)
    except (CheckpointError, ConfigError, ValueError) as exc:
        print(f"phased-amp diagnose: {exc}", file=sys.stderr)
        return 2
    print(format_report(result))
    if args.out:
        print(f"wrote {args.out}")
    return 0


def _diagnose_memory(args: argparse.Namespace) -> int:
    """``diagnose --memory``: the memory figures the run recorded (metrics.jsonl), no rollouts."""
    from learner.app.config import ConfigError
    from learner.app.files import write_json_atomic
    from learner.app.monitoring import format_memory_report, memory_report
    from learner.app.tensorboard_log import read_run_records

    try:
        path, records = read_run_records(Path(args.run))
        report = memory_report(records, args.memory)
    except (ConfigError, ValueError) as exc:
        print(f"phased-amp diagnose: {args.run}: {exc}", file=sys.stderr)
        return 2
    print(f"{path}:\n{format_memory_report(report, args.memory)}")
    if args.out:
        write_json_atomic(Path(args.out), report)
        print(f"wrote {args.out}")
    return 0


def _relative_to_cwd(arg: str) -> str:
    """An absolute path inside the working directory as a relative one (so a recorded command works in
    any checkout), also as the value of ``--option=PATH``; anything else as given."""
    if arg.startswith("--") and "=" in arg:
        option, value = arg.split("=", 1)
        return f"{option}={_relative_to_cwd(value)}"
    path = Path(arg)
    if path.is_absolute():
        try:
            return str(path.relative_to(Path.cwd())) or "."
        except ValueError:
            pass
    return arg


def _cmd_experiment(args: argparse.Namespace) -> int:
    from learner.app.checkpoint import CheckpointError
    from learner.app.config import ConfigError
    from learner.app.experiments.runner import run_experiment

    stem = Path(args.config).stem
    out = Path(args.out or f"runs/experiment-{stem}-{args.budget}")
    command = "phased-amp " + " ".join(shlex.quote(_relative_to_cwd(a)) for a in args.argv)
    for name, value in (("--parallel", args.parallel), ("--max-runs", args.max_runs)):
        if value is not None and value < 1:
            print(f"phased-amp experiment: {name} {value}: expected an integer >= 1", file=sys.stderr)
            return 2
    if args.dry_run and (args.report_only or args.max_runs is not None):
        print("phased-amp experiment: --dry-run trains and writes nothing: drop --report-only and --max-runs",
              file=sys.stderr)
        return 2
    if args.nodes is not None and (args.nodes < 1 or not args.dry_run):
        print(f"phased-amp experiment: --nodes {args.nodes}: expected an integer >= 1, with --dry-run",
              file=sys.stderr)
        return 2
    only = None if args.only is None else [n.strip() for n in args.only.split(",")]
    try:
        if args.dry_run:
            from learner.app.experiments.projection import dry_run

            return dry_run(Path(args.config), args.budget, out, nodes=args.nodes or 4, address=args.address,
                           only=only)
        return run_experiment(Path(args.config), args.budget, out, parallel=args.parallel, address=args.address,
                              max_runs=args.max_runs, progress_every=args.progress_every, command=command,
                              report_only=args.report_only, only=only)
    except (ConfigError, CheckpointError) as exc:
        print(f"phased-amp experiment: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"phased-amp experiment: interrupted ({signal.Signals(signum).name}); the same command resumes it "
              f"(finished runs are kept, running ones resume from their checkpoints)", file=sys.stderr)
        return 128 + signum


def _cmd_ray_config(args: argparse.Namespace) -> int:
    from actors.ray_setup import ray_system_config

    print(json.dumps(ray_system_config(), sort_keys=True))
    return 0


def _add_training_timeout(p: argparse.ArgumentParser, more: str = "") -> None:
    p.add_argument("--training-timeout", action="store_true",
                   help="replace unreached targets after the run's env.target_timeout_seconds, as in its "
                        f"training (default: every target stays until it is reached){more}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="phased-amp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("motions", help="list the shipped clips and datasets, or the clips of one")
    p.add_argument("motion", nargs="?", default=None,
                   help="a shipped name, a clip file or a dataset .toml: list its clips")
    p.set_defaults(func=_cmd_motions)

    p = sub.add_parser("bench", help="run the shipped benchmarks (ratios measured side by side); `all` runs "
                                     "every part but learn, scaling and runs_at_once (minutes of training each)")
    p.add_argument("part", nargs="?", default="all",
                   choices=("motions", "actors", "balancer", "learner", "train", "tensorboard", "rllib", "projection",
                            "learn", "scaling", "runs_at_once", "all"))
    p.add_argument("--json", metavar="FILE", help="also write the figures as one flat JSON object")
    p.add_argument("--seconds", type=float, default=2.0, help="measuring time per figure (default 2)")
    p.add_argument("--minutes", type=float, default=15.0,
                   help="learn: wall time of its training run from the command's start (default 15)")
    p.add_argument("--seed", type=int, default=0, help="learn: seed of its training run (default 0)")
    p.add_argument("--from-run", metavar="DIR", default=None,
                   help="learn: the time-to-walk figures of an existing run folder's metrics, without training")
    p.set_defaults(func=_cmd_bench)

    p = sub.add_parser("render", help="render a run's policy beside its reference clip to an MP4 or GIF")
    p.add_argument("--run", required=True, help="run folder written by `phased-amp train`")
    p.add_argument("--out", required=True, help="video file, .mp4 or .gif")
    p.add_argument("--seconds", type=float, default=None,
                   help="simulated seconds (default: the run's episode length; less if it falls)")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode's start and targets")
    p.add_argument("--from-default-pose", action="store_true", help="start from the default pose, not a clip frame")
    p.add_argument("--width", type=int, default=480)
    p.add_argument("--height", type=int, default=360)
    p.add_argument("--fps", type=int, default=30, help="frames per second (at most the control rate, 30)")
    p.add_argument("--no-reference", action="store_true", help="leave the reference clip out of the picture")
    _add_training_timeout(p)
    p.set_defaults(func=_cmd_render)

    p = sub.add_parser("play", help="watch a run's policy live in MuJoCo's viewer (needs a display); the "
                                    "keyboard moves its target")
    p.add_argument("--run", required=True, help="run folder written by `phased-amp train`")
    p.add_argument("--seconds", type=float, default=None, help="close the viewer after this many wall seconds "
                                                               "(default: when its window is closed)")
    p.add_argument("--seed", type=int, default=0, help="seed of the first episode's start and targets")
    _add_training_timeout(p)
    p.set_defaults(func=_cmd_play)

    p = sub.add_parser("export", help="write a run's policy (no training state) to a small folder eval/render read")
    p.add_argument("--run", required=True, help="run folder written by `phased-amp train`")
    p.add_argument("--out", required=True, help="folder to write (config.json, checkpoints/, metrics, plots): "
                                                "new, empty, or an earlier export, which it replaces")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("export-tensorboard", help="write TensorBoard event files for existing runs from their "
                                                  "metrics.jsonl (.gz) or curves.csv")
    p.add_argument("--run", required=True, nargs="+", action="extend", metavar="DIR",
                   help="run folders (train's, an export's or an experiment's); each becomes OUT/<its name>/")
    p.add_argument("--out", default="runs/tensorboard", help="TensorBoard log folder (default runs/tensorboard)")
    p.set_defaults(func=_cmd_export_tensorboard)

    p = sub.add_parser("diagnose", help="what tells a run's motion from its clip: discriminator view and "
                                        "per-feature separability of fresh rollouts")
    p.add_argument("--run", required=True, help="run folder written by `phased-amp train` (or an export)")
    p.add_argument("--envs", type=int, default=32, help="parallel envs of the rollouts (default 32)")
    p.add_argument("--steps", type=int, default=200, help="control steps per env (default 200)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--top", type=int, default=15, help="single columns to list (default 15)")
    p.add_argument("--out", default=None, help="also write the figures to this JSON file")
    p.add_argument("--memory", type=int, nargs="?", const=100, default=None, metavar="FROM_STEP",
                   help="instead: the peak resident memory of the learner, each actor and the balancer the run "
                        "recorded, and whether it grew from step FROM_STEP (default 100) to the end")
    p.set_defaults(func=_cmd_diagnose)

    p = sub.add_parser("ray-config", help="print the Ray system config a cluster head needs (ray start --system-config)")
    p.set_defaults(func=_cmd_ray_config)

    p = sub.add_parser("train", help="train AMP (local Ray by default; --address joins a cluster)")
    p.add_argument("--motion", default=None, metavar="MOTION",
                   help="reference motion: walk, jog, run, locomotion (a dataset), a clip file or a dataset "
                        ".toml (default walk; `phased-amp motions` lists them)")
    p.add_argument("--schedule", choices=("fixed", "ema", "phased"), default=None, help="balancer schedule (default phased)")
    p.add_argument("--alpha", type=float, default=None, help="EMA factor of the balancer (default 0.9)")
    p.add_argument("--update-interval", type=int, default=None, help="learner steps between weight refreshes (default 100)")
    p.add_argument("--iterations", type=int, default=None, help="learner steps (PPO iterations; default 300)")
    p.add_argument("--actors", type=int, default=None, help="rollout actors, one CPU each (default 1)")
    p.add_argument("--envs-per-actor", type=int, default=None, help="environments per actor (default preset 64, paper 32)")
    p.add_argument("--learner-threads", type=int, default=None, help="torch threads of the learner (default 1)")
    p.add_argument("--sim-threads", type=int, default=None,
                   help="physics threads per actor (default 2: one actor fills 2 cores; with one actor per core, 1)")
    p.add_argument("--horizon", type=int, default=None, help="control steps per actor batch (default preset 64, paper 32)")
    p.add_argument("--preset", choices=("default", "paper"), default="default")
    p.add_argument("--style-form", choices=("lsgan", "bce"), default=None, help="style reward form (default lsgan)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--out", default=None, help="run folder (default runs/<motion>-<schedule>)")
    p.add_argument("--address", default=None, help="join a running Ray cluster: auto or HOST:PORT")
    p.add_argument("--connect-timeout", type=float, default=None,
                   help="seconds to wait for the cluster at --address before giving up (default 30)")
    p.add_argument("--metrics-port", type=int, default=None,
                   help="serve Prometheus metrics on this port (balancer on port + 1)")
    p.add_argument("--no-tensorboard", dest="tensorboard", action="store_false", default=None,
                   help="write no TensorBoard event files (default: DIR/tensorboard/, every metrics.jsonl field)")
    p.add_argument("--overlap", action=argparse.BooleanOptionalAction, default=None,
                   help="actors sample the next batch while the learner updates (policy lag 1, trained as "
                        "decoupled PPO; default preset on, paper preset off)")
    p.add_argument("--set", action="append", metavar="SECTION.FIELD=VALUE",
                   help="change one config field (JSON value), e.g. --set env.mirror_clips=true; repeatable; "
                        "saved in config.json")
    p.add_argument("--device", default=None, help="the learner's device: auto (CUDA if there is one), cpu, cuda[:N]")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its latest checkpoint")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("experiment", help="train a grid of runs (configurations x motions x seeds) as Ray tasks, "
                                          "judge them and write results.md / results.csv / figures")
    p.add_argument("config", help="the grid's TOML file, e.g. experiments/paper.toml")
    p.add_argument("--budget", default="smoke",
                   help="a [budgets.NAME] of the grid file; the shipped grids have smoke (the whole grid in "
                        "minutes: checks the pipeline), cpu (the runs this 2-core machine can afford) and paper "
                        "(10,000 steps per run, for a cluster) (default smoke)")
    p.add_argument("--out", default=None, help="experiment folder (default runs/experiment-<file>-<budget>); "
                                               "on a cluster, a folder every node can write")
    p.add_argument("--parallel", type=int, default=None,
                   help="runs at once (default: the cluster's CPUs / rollout actors per run)")
    p.add_argument("--max-runs", type=int, default=None,
                   help="train at most this many unfinished runs in this call, then report (exit 3 if runs are left)")
    p.add_argument("--only", default=None, metavar="RUN[,RUN...]",
                   help="train only these runs of the grid (names as under OUT/runs, e.g. phased-walk-s0); "
                        "the report still covers every finished run")
    p.add_argument("--address", default=None, help="join a running Ray cluster: auto or HOST:PORT")
    p.add_argument("--progress-every", type=float, default=60.0, help="seconds between progress lines (default 60)")
    p.add_argument("--report-only", action="store_true",
                   help="train nothing: write the tables and figures of the runs finished so far")
    p.add_argument("--dry-run", action="store_true",
                   help="train nothing: list the runs with their state in --out and project the wall time of "
                        "those left, from the finished runs' rate or else a few learner steps measured now")
    p.add_argument("--nodes", type=int, default=None,
                   help="with --dry-run: also project for this many nodes like this one (default 4)")
    p.set_defaults(func=_cmd_experiment)

    p = sub.add_parser("eval", help="evaluate a trained run (writes DIR/eval.json)")
    p.add_argument("--run", required=True, help="run folder written by `phased-amp train`")
    p.add_argument("--episodes", type=int, default=20, help="evaluation episodes, half from reference states, half from the default pose (default 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="where to write the figures (default RUN/eval.json; the paths' "
                                                 "figure and data go beside it, named after it)")
    p.add_argument("--directions", type=int, default=0, metavar="N",
                   help="also probe steering: N episodes each with every target ahead, to the side and behind "
                        "at 2-3 m (eval.json's direction_probe; default 0 = no probe)")
    _add_training_timeout(p, " (a run trained with a timeout also reports its figure with it, eval.json's "
                             "with_training_timeout)")
    p.add_argument("--no-paths", action="store_true",
                   help="skip the top-down figure of the episodes' paths and targets (RUN/eval_paths.png, "
                        "with --directions also RUN/eval_probe_paths.png) and its data (RUN/eval_paths.json.gz)")
    p.set_defaults(func=_cmd_eval)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    try:
        return args.func(args)
    except KeyboardInterrupt:  # a second Ctrl-C during train (the first finishes the step), or any in others
        resume = (f"; continue with `phased-amp train --resume --out {args.out}`"
                  if args.command == "train" and getattr(args, "out", None) else "")
        print(f"phased-amp {args.command}: aborted by Ctrl-C; files already written are kept{resume}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
