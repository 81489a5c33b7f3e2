"""The rllib benchmark part: where RLlib cannot be imported it prints one line saying how to install it and gives
no figures; the benchmarks' parser takes `rllib`; the comparison's RLlib config validates where RLlib is installed."""
import pytest

from benchmarks import rllib
from benchmarks.__main__ import build_parser


def test_missing_rllib_gives_one_install_line_and_no_figures(capsys):
    figures = rllib.run_benchmark(seconds=0.1, rllib_module="ray.rllib_not_installed_here")
    out = capsys.readouterr()
    assert figures == {}
    assert out.err == ""
    lines = out.out.splitlines()
    assert len(lines) == 1, lines
    assert "ray.rllib_not_installed_here" in lines[0]
    assert "pip install -c constraints.txt -e '.[rllib]'" in lines[0]


def test_an_importable_module_is_not_missing():
    assert rllib.rllib_missing("json") is None


def test_the_parser_takes_the_rllib_part():
    assert build_parser().parse_args(["rllib"]).part == "rllib"


def test_the_rllib_config_validates_with_the_comparisons_sizes():
    pytest.importorskip("ray.rllib", exc_type=ImportError)
    config = rllib.rllib_config()
    config.validate()
    assert (config.num_env_runners, config.num_envs_per_env_runner, config.num_cpus_per_env_runner) == (2, 16, 1)
    assert config.train_batch_size_per_learner == 4096
    assert config.get_rollout_fragment_length() * 2 * 16 == 4096
    assert config.model_config["fcnet_hiddens"] == [256, 256] and not config.model_config["vf_share_layers"]
    assert config.env_config["motion"] == ["walk"]
