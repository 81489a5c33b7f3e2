"""A run's memory figures: each process reads its own VmRSS/VmHWM (actors.process_memory), and the trainer
records the learner's, every rollout actor's and the balancer service's every run.memory_every steps and at
the first and last step (real local Ray); `phased-amp diagnose --memory` reports peaks and growth from them."""
import json
import math
import mmap

import pytest

from actors.process_memory import process_memory
from learner.app.cli import main
from learner.app.config import HOSTING_FIELDS, ConfigError, preset_config
from learner.app.monitoring import MEMORY_KEYS, memory_report, read_metrics
from learner.app.trainer import Trainer

SCALARS = [k for k in MEMORY_KEYS if not k.endswith("_each")]


def test_process_memory_reads_this_process_and_follows_an_allocation():
    before = process_memory()
    assert set(before) == {"rss_mb", "peak_rss_mb"}
    assert 0 < before["rss_mb"] <= before["peak_rss_mb"]
    # A fresh anonymous mapping, not the allocator: malloc may hand back pages this process already holds.
    size = 64 * 2**20
    block = mmap.mmap(-1, size)
    for offset in range(0, size, mmap.PAGESIZE):
        block[offset] = 1  # each page written, so each is resident
    after = process_memory()
    assert after["rss_mb"] - before["rss_mb"] > 48
    assert after["peak_rss_mb"] >= after["rss_mb"]
    block.close()


def test_process_memory_parses_the_kernels_kilobytes_and_is_nan_without_proc(tmp_path):
    status = tmp_path / "status"
    status.write_text("Name:\tpython\nVmPeak:\t  900000 kB\nVmHWM:\t   204800 kB\nVmRSS:\t   102400 kB\n")
    assert process_memory(str(status)) == {"rss_mb": 100.0, "peak_rss_mb": 200.0}
    missing = process_memory(str(tmp_path / "no-proc"))
    assert math.isnan(missing["rss_mb"]) and math.isnan(missing["peak_rss_mb"])


def test_memory_every_is_a_checked_hosting_field():
    assert "memory_every" in HOSTING_FIELDS
    assert preset_config("default").run.memory_every == 50
    with pytest.raises(ConfigError, match="run.memory_every"):
        preset_config("default", memory_every=0)


def _config(out, memory_every):
    return preset_config("default", iterations=6, actors=2, envs_per_actor=4, horizon=8, sim_threads=1,
                         memory_every=memory_every, tensorboard=False, seed=2, out=str(out))


def test_the_run_records_every_process_memory_at_the_expected_steps(ray_local, tmp_path, capsys):
    out = tmp_path / "run"
    cfg = _config(out, memory_every=2)
    assert cfg.run.overlap  # the figures are asked for between a step's batches and the next step's
    trainer = Trainer(cfg, out)
    try:
        trainer.train()
        gauge = trainer.metrics.registry.get_sample_value
        exported = {p: gauge("phased_amp_resident_memory_bytes", {"process": p})
                    for p in ("learner", "balancer", "actor-0", "actor-1")}
        peak_learner = gauge("phased_amp_peak_resident_memory_bytes", {"process": "learner"})
    finally:
        trainer.close()
    records = read_metrics(out / "metrics.jsonl")
    assert [r["step"] for r in records] == list(range(6))
    with_memory = [r["step"] for r in records if "learner_rss_mb" in r]
    assert with_memory == [0, 2, 4, 5]  # every 2nd step, and the last
    for r in records:
        if r["step"] not in with_memory:
            assert not set(MEMORY_KEYS) & set(r), r["step"]
            continue
        assert set(MEMORY_KEYS) <= set(r)
        for key in SCALARS:
            assert isinstance(r[key], float) and math.isfinite(r[key]) and r[key] > 0, (r["step"], key)
        for process in ("learner", "actor", "balancer"):
            assert r[f"{process}_peak_rss_mb"] >= r[f"{process}_rss_mb"]
        assert len(r["actor_rss_mb_each"]) == len(r["actor_peak_rss_mb_each"]) == 2
        assert all(p >= v > 0 for v, p in zip(r["actor_rss_mb_each"], r["actor_peak_rss_mb_each"]))
        assert r["actor_rss_mb"] == max(r["actor_rss_mb_each"])
        # Three kinds of process: a rollout actor holds MuJoCo and torch, the balancer neither.
        assert r["balancer_rss_mb"] < min(r["actor_rss_mb_each"])
    last = records[-1]
    assert exported["learner"] == pytest.approx(last["learner_rss_mb"] * 2**20)
    assert exported["actor-1"] == pytest.approx(last["actor_rss_mb_each"][1] * 2**20)
    assert exported["balancer"] == pytest.approx(last["balancer_rss_mb"] * 2**20)
    assert peak_learner >= exported["learner"]
    status = [line for line in capsys.readouterr().out.splitlines() if line.startswith("step")]
    assert ["RSS MB learner" in line for line in status] == [True, False, True, False, True, True]

    report = memory_report(records, from_step=2)
    assert set(report) == {"learner", "balancer", "actor-0", "actor-1"}
    assert report["actor-0"]["from_step"] == 2 and report["actor-0"]["end_step"] == 5
    assert report["learner"]["peak_rss_mb"] == max(r["learner_peak_rss_mb"] for r in records if "learner_rss_mb" in r)
    assert main(["diagnose", "--run", str(out), "--memory", "2", "--out", str(tmp_path / "memory.json")]) == 0
    printed = capsys.readouterr().out
    for process in report:
        assert f"\n{process} " in printed
    assert json.loads((tmp_path / "memory.json").read_text())["balancer"]["peak_rss_mb"] == pytest.approx(
        report["balancer"]["peak_rss_mb"])

    # Recording the figures changes nothing the run computes: with them at the first and last step only,
    # the run is the same bit for bit apart from the memory and timing figures, and the balancer's moving
    # averages, which follow the order the two actors' reports happen to arrive in.
    rarely = Trainer(_config(tmp_path / "rarely", memory_every=1000), tmp_path / "rarely", quiet=True)
    try:
        rarely.train()
    finally:
        rarely.close()
    other = read_metrics(tmp_path / "rarely" / "metrics.jsonl")
    assert [r["step"] for r in other if "learner_rss_mb" in r] == [0, 5]
    measured = {"env_steps_per_s", "iteration_seconds", "sample_seconds", "learner_seconds", "ma_task", "ma_style",
                *MEMORY_KEYS}
    strip = lambda rs: [{k: v for k, v in r.items() if k not in measured} for r in rs]  # noqa: E731
    assert strip(records) == strip(other)


def _records(rss_by_step):
    return [{"step": s, "learner_rss_mb": rss, "learner_peak_rss_mb": rss + 10, "actor_rss_mb": 300.0,
             "actor_peak_rss_mb": 310.0, "actor_rss_mb_each": [300.0], "actor_peak_rss_mb_each": [310.0],
             "balancer_rss_mb": None, "balancer_peak_rss_mb": None} for s, rss in rss_by_step]


def test_the_memory_report_tells_growth_after_the_from_step():
    report = memory_report([{"step": 1}] + _records([(0, 100.0), (100, 200.0), (150, 205.0), (200, 260.0)]))
    assert report["learner"] == {"peak_rss_mb": 270.0, "from_step": 100, "rss_mb_from": 200.0, "end_step": 200,
                                 "rss_mb_end": 260.0, "rss_growth_mb": 60.0, "grew": True,
                                 "measured": "first and last reading"}
    assert report["actor-0"]["grew"] is False and report["actor-0"]["rss_growth_mb"] == 0.0
    assert report["balancer"]["peak_rss_mb"] is None and report["balancer"]["grew"] is None  # no /proc there
    assert memory_report(_records([(0, 100.0), (50, 400.0)]))["learner"]["grew"] is None  # nothing after 100
    with pytest.raises(ValueError, match="no record carries memory figures"):
        memory_report([{"step": 0, "w_task": 0.5}])


def test_a_long_report_takes_quarter_medians_so_one_high_last_reading_is_not_a_climb():
    flat = [100.0, 103.0, 99.0, 101.0, 102.0, 98.0, 100.0, 101.0, 99.0, 102.0, 100.0, 108.0]  # +8 % at the end
    report = memory_report(_records([(100 + 50 * i, v) for i, v in enumerate(flat)]))["learner"]
    assert (report["rss_mb_from"], report["rss_mb_end"], report["grew"]) == (100.0, 102.0, False)
    assert report["measured"] == "medians of the first and last 3 readings"
    assert (report["from_step"], report["end_step"]) == (100, 650)
    climb = [100.0 + 3 * i for i in range(12)]  # a steady leak, 33 % over the run
    assert memory_report(_records([(100 + 50 * i, v) for i, v in enumerate(climb)]))["learner"]["grew"] is True


def test_diagnose_memory_of_a_run_without_figures_is_one_line_exit_2(tmp_path, capsys):
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"step": 0, "w_task": 0.5}) + "\n")
    assert main(["diagnose", "--run", str(tmp_path), "--memory"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no record carries memory figures" in err[0]
