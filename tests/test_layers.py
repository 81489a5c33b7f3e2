"""The package layers of the design: motions and balancer at the bottom, actors above them, learner on
top. Checked on the source (every import statement), so a violation fails here, not in review."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
OURS = {"motions", "balancer", "actors", "learner"}
ALLOWED = {
    "motions": set(),
    "balancer": set(),
    "actors": {"motions", "balancer"},
    "learner": {"motions", "balancer", "actors"},
}


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level in (0, 2):
            # level 0: absolute; level 2 (`from ..x import`) leaves our flat packages for top-level x.
            found.add(node.module.split(".")[0])
        elif isinstance(node, ast.ImportFrom) and node.level > 2:
            raise AssertionError(f"{path}: relative import above the project root")
    return found


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_package_imports_only_lower_layers(package):
    for path in sorted((ROOT / package).rglob("*.py")):
        used = _imports(path) & OURS - {package}
        assert used <= ALLOWED[package], f"{path.relative_to(ROOT)} imports {sorted(used - ALLOWED[package])}"


def test_balancer_core_and_actors_message_use():
    # The balancer's core needs no Ray; actors use only the balancer's public message/codec modules.
    for name in ("core.py", "config.py", "wire.py", "messages.py"):
        assert "ray" not in _imports(ROOT / "balancer" / name), name
    for path in (ROOT / "actors").rglob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("balancer"):
                assert node.module in ("balancer", "balancer.messages", "balancer.wire"), (path, node.module)
