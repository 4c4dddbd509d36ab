"""The package's layers import one way: core -> parameters, io, runtime -> nodes, app."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "flexjoint_ros"

#: What each layer may import of the package (besides itself and errors).
ALLOWED = {
    "core": set(),
    "io": set(),
    "parameters": {"core"},
    "runtime": {"core"},
    "nodes": {"core", "parameters", "runtime", "io"},
    "app": {"core", "parameters", "runtime", "io"},
}
#: Third-party modules a layer must never import.
FORBIDDEN = {
    "core": {"rclpy", "matplotlib", "rosbags", "mcap"},
    "io": {"rclpy", "matplotlib"},
    "parameters": {"rclpy", "matplotlib", "rosbags"},
    "runtime": {"rclpy", "matplotlib", "rosbags"},
    "nodes": {"matplotlib"},
    "app": set(),
}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
    return out


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_each_layer_imports_only_the_layers_below_it(layer):
    for path in sorted((PKG / layer).glob("*.py")):
        for mod in _imports(path):
            top = mod.split(".")[0]
            assert top not in FORBIDDEN[layer], f"{path.name} imports {mod}"
            if top == "flexjoint_ros" and mod not in ("flexjoint_ros", "flexjoint_ros.errors"):
                other = mod.split(".")[1]
                assert other == layer or other in ALLOWED[layer], f"{layer}/{path.name} imports {mod}"


def test_every_module_lives_in_a_layer():
    loose = sorted(p.name for p in PKG.glob("*.py") if p.name not in ("__init__.py", "errors.py"))
    assert loose == []


@pytest.mark.parametrize("node", ["plant_node.py", "controller_node.py", "recorder_node.py", "hardware_node.py"])
def test_each_node_is_a_thin_shell(node):
    assert len((PKG / "nodes" / node).read_text().splitlines()) <= 150
