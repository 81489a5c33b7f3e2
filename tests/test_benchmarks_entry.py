"""The benchmark entry points: `python -m benchmarks PART` and `phased-amp bench PART` (which runs the
checkout's benchmarks) both run a part and write its figures as flat JSON."""
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(cmd: list[str], out: Path) -> dict:
    proc = subprocess.run(cmd + ["--seconds", "0.2", "--json", str(out)], cwd=ROOT, capture_output=True,
                          text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return json.loads(out.read_text())


def test_python_m_benchmarks_runs_the_balancer_part(tmp_path):
    figures = _run([sys.executable, "-m", "benchmarks", "balancer"], tmp_path / "b.json")
    assert figures["balancer_reports_not_accepted"] == 0
    assert 0 < figures["balancer_report_fraction_of_batch"] < 1


def test_phased_amp_bench_runs_the_checkouts_benchmarks(tmp_path):
    figures = _run([str(BIN / "phased-amp"), "bench", "motions"], tmp_path / "m.json")
    assert figures["motions_amp_obs_per_s"] > 0 and figures["motions_mj_forward_per_s"] > 0


def test_phased_amp_bench_offers_every_part_of_python_m_benchmarks():
    from benchmarks.__main__ import LONG_PARTS, PARTS
    from learner.app.cli import build_parser

    bench = build_parser()._subparsers._group_actions[0].choices["bench"]
    part = next(a for a in bench._actions if a.dest == "part")
    assert set(part.choices) == set(PARTS + LONG_PARTS + ("all",))
