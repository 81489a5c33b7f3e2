"""The Kubernetes launch files: deploy/rayjob.yaml has what KubeRay requires and runs `phased-amp train
--address auto` with the project's Ray settings; deploy/Dockerfile installs the pinned versions."""
import json
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from actors.ray_setup import ray_system_config
from learner.app.cli import _train_config, build_parser

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def rayjob() -> dict:
    return yaml.safe_load((ROOT / "deploy" / "rayjob.yaml").read_text())


def pins() -> dict[str, str]:
    """constraints.txt as {normalised name: version}."""
    out = {}
    for line in (ROOT / "constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, version = line.split("==")
            out[re.sub(r"[-_.]+", "-", name).lower()] = version
    return out


def containers(group: dict) -> list[dict]:
    return group["template"]["spec"]["containers"]


def test_rayjob_has_the_fields_kuberay_requires():
    job = rayjob()
    assert job["apiVersion"] == "ray.io/v1" and job["kind"] == "RayJob"
    assert re.fullmatch(r"[a-z0-9]([-a-z0-9]*[a-z0-9])?", job["metadata"]["name"])  # a DNS label
    spec = job["spec"]
    assert isinstance(spec["entrypoint"], str) and spec["entrypoint"].strip()
    cluster = spec["rayClusterSpec"]
    assert cluster["rayVersion"] == pins()["ray"]
    groups = [cluster["headGroupSpec"], *cluster["workerGroupSpecs"]]
    assert len(groups) >= 2
    for worker in cluster["workerGroupSpecs"]:
        assert worker["groupName"] and isinstance(worker["replicas"], int)
        assert worker["minReplicas"] <= worker["replicas"] <= worker["maxReplicas"]
    images = set()
    for group in groups:
        # KubeRay's CRD: rayStartParams is a map of strings (a YAML number is refused).
        assert all(isinstance(v, str) for v in group["rayStartParams"].values()), group["rayStartParams"]
        ray_container = containers(group)[0]  # KubeRay starts Ray in the first container
        assert ray_container["name"] and ray_container["image"]
        images.add(ray_container["image"])
        assert ray_container["resources"]["limits"]["cpu"]
    assert len(images) == 1  # head and workers run the same code


def test_rayjob_entrypoint_is_a_valid_train_command_joining_the_cluster():
    argv = shlex.split(rayjob()["spec"]["entrypoint"])
    assert argv[:2] == ["phased-amp", "train"]
    args = build_parser().parse_args(argv[1:])
    assert args.address == "auto" and args.metrics_port is not None
    config = _train_config(args)  # the CLI's own validation, without touching files
    assert config.run.address == "auto"
    cluster = rayjob()["spec"]["rayClusterSpec"]
    worker_cpus = sum(int(g["replicas"]) * int(containers(g)[0]["resources"]["limits"]["cpu"])
                      for g in cluster["workerGroupSpecs"])
    assert config.run.actors <= worker_cpus  # one CPU per rollout actor


def test_rayjob_head_starts_ray_with_phased_amp_ray_config(tmp_path):
    """The head's command, run by bash as in the pod (KubeRay's `ray start` replaced by a command that
    prints its arguments one per line), passes
    exactly actors.ray_setup.ray_system_config(); the workers run KubeRay's command; the annotation that
    makes KubeRay run these commands is set."""
    job = rayjob()
    assert job["metadata"]["annotations"]["ray.io/overwrite-container-cmd"] == "true"
    cluster = job["spec"]["rayClusterSpec"]
    head = containers(cluster["headGroupSpec"])[0]
    env = {**os.environ, "PATH": f"{BIN}{os.pathsep}{os.environ['PATH']}",
           "KUBERAY_GEN_RAY_START_CMD": "printf %s\\n ray start --head --block"}
    run = subprocess.run([*head["command"], *head["args"]], capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 0, run.stderr
    started = run.stdout.splitlines()
    assert started[:3] == ["ray", "start", "--head"]
    system = [a for a in started if a.startswith("--system-config=")]
    assert len(system) == 1 and json.loads(system[0].split("=", 1)[1]) == ray_system_config()
    for worker in cluster["workerGroupSpecs"]:
        assert "$KUBERAY_GEN_RAY_START_CMD" in " ".join(containers(worker)[0]["args"])


def test_no_deploy_file_copies_the_ray_system_config():
    keys = set(ray_system_config())
    for path in (ROOT / "deploy").iterdir():
        text = path.read_text()
        assert not any(key in text for key in keys), f"{path.name} spells out the Ray system config"


def test_dockerfile_installs_the_projects_pinned_versions():
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11
    text = (ROOT / "deploy" / "Dockerfile").read_text()
    lines = re.sub(r"\\\n", " ", text).splitlines()  # continuation lines joined
    base = next(line.split()[1] for line in lines if line.startswith("FROM "))
    python = re.fullmatch(r"python:(\d+)\.(\d+)-slim", base)
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    minimum = tuple(int(p) for p in re.fullmatch(r">=(\d+)\.(\d+)", project["requires-python"]).groups())
    assert python and tuple(int(p) for p in python.groups()) >= minimum, base
    copies = [line.split()[1:-1] for line in lines if line.startswith("COPY ")]
    copied = {name for sources in copies for name in sources}
    assert "constraints.txt" in copied and "pyproject.toml" in copied
    packages = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    assert {p.split(".")[0] for p in packages} <= copied  # every package of the wheel is in the image
    installs = [line for line in lines if line.startswith("RUN ") and "pip install" in line]
    assert len(installs) == 1
    words = installs[0].split()
    assert words[words.index("-c") + 1] == "constraints.txt" and "." in words  # the project under the pins
    assert "pip check" in installs[0]
    # Every runtime dependency is pinned exactly, so the image gets the versions the suite ran with.
    pinned = pins()
    for requirement in project["dependencies"]:
        name = re.sub(r"[-_.]+", "-", re.match(r"[A-Za-z0-9_.-]+", requirement).group()).lower()
        assert name in pinned, f"{name} has no == pin in constraints.txt"
    assert pinned["torch"] == "2.13.0" and pinned["ray"] == "2.61.0"
