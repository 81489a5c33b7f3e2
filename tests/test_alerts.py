"""deploy/alerts.yml and deploy/prometheus.yml checked by promtool: the rules are valid, each alert fires on
its situation and not on a healthy run (tests/promtool/alerts-test.yml), and the scrape config loads them."""
import re
import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def promtool(*args: str) -> subprocess.CompletedProcess:
    binary = shutil.which("promtool")
    assert binary, "promtool is missing: `make test` installs Debian's prometheus package"
    return subprocess.run([binary, *args], capture_output=True, text=True, cwd=ROOT, timeout=60)


def test_alert_rules_are_valid_and_name_the_required_alerts():
    check = promtool("check", "rules", "deploy/alerts.yml")
    assert check.returncode == 0, check.stdout + check.stderr
    text = (ROOT / "deploy" / "alerts.yml").read_text()
    for alert in ("PhasedAmpDiscriminatorCollapse", "PhasedAmpThroughputDrop", "PhasedAmpActorRestarted",
                  "PhasedAmpBalancerWeightsStuck"):
        assert f"alert: {alert}" in text, alert


def test_each_alert_fires_on_its_situation_only():
    result = promtool("test", "rules", "tests/promtool/alerts-test.yml")
    assert result.returncode == 0, result.stdout + result.stderr
    tested = (ROOT / "tests" / "promtool" / "alerts-test.yml").read_text()
    for alert in re.findall(r"alert: (\w+)", (ROOT / "deploy" / "alerts.yml").read_text()):
        assert f"alertname: {alert}" in tested, f"{alert} has no promtool unit test"


def test_prometheus_config_is_valid_and_scrapes_ray_through_its_service_discovery_file(tmp_path):
    import yaml
    from ray._common.utils import get_default_ray_temp_dir
    from ray._private.ray_constants import PROMETHEUS_SERVICE_DISCOVERY_FILE

    config = yaml.safe_load((ROOT / "deploy" / "prometheus.yml").read_text())
    jobs = {job["job_name"]: job for job in config["scrape_configs"]}
    assert {"phased-amp-learner", "phased-amp-balancer", "ray"} <= set(jobs)
    assert jobs["ray"]["file_sd_configs"][0]["files"] == [
        str(Path(get_default_ray_temp_dir()) / PROMETHEUS_SERVICE_DISCOVERY_FILE)]  # where Ray writes it
    assert jobs["ray"]["authorization"]["type"] == "Bearer"  # Ray's token authentication
    # promtool wants the token file to exist: a stand-in here, the config otherwise as shipped.
    (tmp_path / "auth_token").write_text("stand-in\n")
    jobs["ray"]["authorization"]["credentials_file"] = str(tmp_path / "auth_token")
    config["rule_files"] = [str(ROOT / "deploy" / f) for f in config["rule_files"]]
    (tmp_path / "prometheus.yml").write_text(yaml.safe_dump(config))
    check = promtool("check", "config", str(tmp_path / "prometheus.yml"))
    assert check.returncode == 0, check.stdout + check.stderr
    assert "1 rule files found" in check.stdout  # alerts.yml
