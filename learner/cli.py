"""The `phased-amp` command line: the one entry point users run.

Sub-commands: `motions` lists the shipped reference clips, `bench` runs the shipped benchmarks,
`train` runs AMP training (local Ray by default, a cluster with --address), `eval` scores a run.
Each sub-command imports only what it needs, so `phased-amp motions` starts in well under a second.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

BENCH_PARTS = ("motions", "actors", "balancer", "learner")


def _cmd_motions(args: argparse.Namespace) -> int:
    from motions.benchmark import summarise_clips

    rows = summarise_clips()
    print(f"{'clip':<6} {'fps':>5} {'frames':>7} {'duration s':>11} {'speed m/s':>10} {'loop':>5}")
    for r in rows:
        print(f"{r['name']:<6} {r['fps']:>5.0f} {r['frames']:>7d} {r['duration']:>11.3f} "
              f"{r['speed']:>10.2f} {str(r['loop']):>5}")
    return 0


def _bench_runner(part: str):
    if part == "motions":
        from motions.benchmark import run_benchmark
    elif part == "actors":
        from actors.benchmark import run_benchmark
    elif part == "balancer":
        from balancer.benchmark import run_benchmark
    else:
        from learner.benchmark import run_benchmark
    return run_benchmark


def _cmd_bench(args: argparse.Namespace) -> int:
    parts = BENCH_PARTS if args.part == "all" else (args.part,)
    results: dict[str, float] = {}
    for part in parts:
        print(f"== bench {part} ==", flush=True)
        figures = _bench_runner(part)(seconds=args.seconds)
        for key, value in figures.items():
            print(f"  {key:<44} {value:>14.4g}" if isinstance(value, (int, float)) else f"  {key:<44} {value}")
        results.update(figures)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2, sort_keys=True) + "\n")
        print(f"wrote {args.json}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="phased-amp", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("motions", help="list the shipped reference clips")
    p.set_defaults(func=_cmd_motions)

    p = sub.add_parser("bench", help="run the shipped benchmarks (ratios measured side by side)")
    p.add_argument("part", nargs="?", default="all", choices=BENCH_PARTS + ("all",))
    p.add_argument("--json", metavar="FILE", help="also write the figures as one flat JSON object")
    p.add_argument("--seconds", type=float, default=2.0, help="measuring time per figure (default 2)")
    p.set_defaults(func=_cmd_bench)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
