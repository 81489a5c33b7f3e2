"""``python -m benchmarks [PART|all] [--json FILE] [--seconds S]`` (``learn [--minutes M] [--seed N] [--from-run
DIR]``, ``scaling`` and ``runs_at_once``, which `all` leaves out): runs the benchmarks and prints each figure (``phased-amp bench`` calls :func:`run`)."""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

PARTS = ("motions", "actors", "balancer", "learner", "train", "tensorboard", "rllib", "projection")

#: Parts that `all` leaves out: they take minutes (``learn`` trains a run for --minutes; the others train
#: several settings).
LONG_PARTS = ("learn", "scaling", "runs_at_once")


def build_parser(prog: str = "python -m benchmarks") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="run the benchmarks (ratios measured side by side); `all` "
                                                        f"runs every part but {', '.join(LONG_PARTS)}")
    p.add_argument("part", nargs="?", default="all", choices=PARTS + LONG_PARTS + ("all",))
    p.add_argument("--json", metavar="FILE", help="also write the figures as one flat JSON object")
    p.add_argument("--seconds", type=float, default=2.0, help="measuring time per figure (default 2)")
    p.add_argument("--minutes", type=float, default=15.0,
                   help="learn: wall time of its training run from the command's start (default 15)")
    p.add_argument("--seed", type=int, default=0, help="learn: seed of its training run (default 0)")
    p.add_argument("--from-run", metavar="DIR", default=None,
                   help="learn: the time-to-walk figures of an existing run folder's metrics, without training")
    return p


def run(part: str = "all", seconds: float = 2.0, json_path: str | None = None, minutes: float = 15.0,
        seed: int = 0, from_run: str | None = None) -> dict[str, float]:
    """The figures of ``part``; a bad ``seconds``, ``json_path`` or learn option is a ConfigError before
    anything runs. ``minutes``, ``seed`` and ``from_run`` are the learn part's."""
    import time

    from learner.app.cli_checks import check_seconds, check_writable_file
    from learner.app.config import ConfigError

    started = time.monotonic()
    check_seconds(seconds)
    check_writable_file(None if json_path is None else Path(json_path), "--json")
    if from_run is not None and part != "learn":
        raise ConfigError(f"--from-run {from_run}: only the learn part reads a run folder")
    if part == "learn":
        from benchmarks.learn import check_options

        check_options(minutes, seed, from_run)
    results: dict[str, float] = {}
    for name in PARTS if part == "all" else (part,):
        print(f"== bench {name} ==", flush=True)
        options = ({"minutes": minutes, "seed": seed, "from_run": from_run, "started": started}
                   if name == "learn" else {})
        figures = importlib.import_module(f"benchmarks.{name}").run_benchmark(seconds=seconds, **options)
        for key, value in figures.items():
            print(f"  {key:<44} {value:>14.4g}" if isinstance(value, (int, float)) else f"  {key:<44} {value}")
        results.update(figures)
    if json_path:
        Path(json_path).write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
        print(f"wrote {json_path}")
    return results


def main(argv: list[str] | None = None) -> int:
    from learner.app.config import ConfigError

    args = build_parser().parse_args(argv)
    try:
        run(args.part, args.seconds, args.json, args.minutes, args.seed, args.from_run)
    except ConfigError as exc:
        print(f"{build_parser().prog}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
