"""``python -m benchmarks [motions|actors|balancer|learner|tensorboard|all] [--json FILE] [--seconds S]``:
runs the benchmarks and prints each figure (``phased-amp bench`` calls the same :func:`main`)."""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

PARTS = ("motions", "actors", "balancer", "learner", "tensorboard", "scaling", "projection")


def build_parser(prog: str = "python -m benchmarks") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="run the benchmarks (ratios measured side by side)")
    p.add_argument("part", nargs="?", default="all", choices=PARTS + ("all",))
    p.add_argument("--json", metavar="FILE", help="also write the figures as one flat JSON object")
    p.add_argument("--seconds", type=float, default=2.0, help="measuring time per figure (default 2)")
    return p


def run(part: str = "all", seconds: float = 2.0, json_path: str | None = None) -> dict[str, float]:
    """The figures of ``part``; a bad ``seconds`` or ``json_path`` is a ConfigError before anything runs."""
    from learner.app.cli_checks import check_seconds, check_writable_file

    check_seconds(seconds)
    check_writable_file(None if json_path is None else Path(json_path), "--json")
    results: dict[str, float] = {}
    for name in PARTS if part == "all" else (part,):
        print(f"== bench {name} ==", flush=True)
        figures = importlib.import_module(f"benchmarks.{name}").run_benchmark(seconds=seconds)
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
        run(args.part, args.seconds, args.json)
    except ConfigError as exc:
        print(f"{build_parser().prog}: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
