"""The learner's device (`--device auto|cpu|cuda`): a CUDA device this machine lacks is one line, exit 2,
nothing written; the device check script (`make gpu-check`) compares the first update across devices, and
finds a difference when there is one (its CPU-against-CPU path is what runs here)."""
import sys
from pathlib import Path

import torch

from learner.app.cli import main
from learner.app.config import resolve_device

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import gpu_check  # noqa: E402


def test_auto_is_cpu_without_cuda_and_a_missing_cuda_device_is_refused(tmp_path, capsys):
    assert resolve_device("auto") == ("cuda" if torch.cuda.is_available() else "cpu")
    if torch.cuda.is_available():
        return
    assert main(["train", "--device", "cuda", "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run.device = 'cuda': no such CUDA device here" in err[0]
    assert not (tmp_path / "run").exists()
    assert main(["train", "--device", "tpu", "--out", str(tmp_path / "run")]) == 2
    assert "run.device = 'tpu'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


def test_device_check_script_agrees_with_itself_and_catches_a_difference(capsys):
    assert gpu_check.main(["--device", "cpu", "--steps", "0"]) == 0
    assert "first update on cpu equals the CPU's within tolerance" in capsys.readouterr().out
    results = gpu_check.first_update("cpu", envs=4, horizon=16)
    assert gpu_check.compare(results) == []
    name = next(iter(results["cpu again"]["params"]))
    results["cpu again"]["params"][name] = results["cpu again"]["params"][name] + 0.1
    results["cpu again"]["stats"]["disc_loss"] *= 1.01
    problems = gpu_check.compare(results)
    assert any(name in p for p in problems) and any(p.startswith("disc_loss") for p in problems)
