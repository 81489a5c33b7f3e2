"""The package layers of the design, checked on the source (every import statement), so a violation fails
here, not in review: protocol, nets and motions at the bottom; balancer and actors above them (neither
imports the other); learner on top, its algorithm modules apart from its application (learner.app)."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"protocol", "nets", "motions", "balancer", "actors", "learner"}
ALLOWED = {
    "protocol": set(),
    "nets": set(),
    "motions": set(),
    "balancer": {"protocol"},
    "actors": {"protocol", "nets", "motions"},
    "learner": {"protocol", "nets", "motions", "balancer", "actors"},
}


def _imports(path: Path, depth: int = 1) -> set[str]:
    """Top-level names (``depth`` = 1) or dotted prefixes of ``depth`` parts imported by ``path``."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found |= {".".join(a.name.split(".")[:depth]) for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(".".join(node.module.split(".")[:depth]))
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            assert node.level == 1, f"{path}: relative import above its own package"
    return found


def test_every_package_is_in_a_layer():
    packages = {p.parent.name for p in ROOT.glob("*/__init__.py")} - {"benchmarks", "tests"}
    assert packages == OURS


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_lower_layers(package):
    for path in sorted((ROOT / package).rglob("*.py")):
        used = _imports(path) & OURS - {package}
        assert used <= ALLOWED[package], f"{path.relative_to(ROOT)} imports {sorted(used - ALLOWED[package])}"


def test_the_learning_algorithm_imports_no_application_and_no_ray():
    for path in sorted((ROOT / "learner").glob("*.py")):
        assert "learner.app" not in _imports(path, depth=2), path.name
        assert "ray" not in _imports(path), path.name


@pytest.mark.parametrize("package", ["protocol", "nets", "motions"])
def test_the_lowest_layer_needs_no_ray(package):
    for path in sorted((ROOT / package).rglob("*.py")):
        assert "ray" not in _imports(path), path


def test_balancer_core_needs_no_ray():
    for name in ("core.py", "config.py"):
        assert "ray" not in _imports(ROOT / "balancer" / name), name


def test_the_rule_catches_a_wrong_way_import(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("import numpy\nfrom learner.app.trainer import Trainer\nfrom balancer import core\n")
    assert _imports(bad) & OURS == {"learner", "balancer"}
    assert _imports(bad, depth=2) >= {"learner.app"}
