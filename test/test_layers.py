"""The package's layers, read from its import statements: the core below nodes, launch and cli; the core's
packages in one order with no circle; nothing but __main__ importing cli."""

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "dels3d_ros"
# each layer may import the ones before it; the core's top-level modules ("bottom") come first
CORE_ORDER = ("bottom", "map", "models", "render", "localization", "datasets", "synth", "evaluation", "training")
TOP_ORDER = ("core", "launch", "nodes", "cli")


def _imports() -> list[tuple[str, str]]:
    """(importing module, imported module) for every import of dels3d_ros inside it, lazy ones too."""
    pairs = []
    for f in PACKAGE.rglob("*.py"):
        parts = f.relative_to(PACKAGE.parent).with_suffix("").parts
        module = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        package = module if f.name == "__init__.py" else module.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level:
                base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                targets = [".".join(base + ([node.module] if node.module else []))]
            elif isinstance(node, ast.ImportFrom):
                targets = [node.module or ""]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            pairs += [(module, t) for t in targets if t == "rclpy" or t.startswith(("rclpy.", "dels3d_ros"))]
    return pairs


def _core_layer(module: str) -> str:
    parts = module.split(".")
    return parts[2] if len(parts) > 2 and (PACKAGE / "core" / parts[2]).is_dir() else "bottom"


def test_the_core_never_imports_rclpy_nor_the_layers_above_it():
    wrong = [(a, b) for a, b in _imports() if a.startswith("dels3d_ros.core")
             and (b.split(".")[0] == "rclpy" or not b.startswith(("dels3d_ros.core", "dels3d_ros.__init__"))
                  and b != "dels3d_ros")]
    assert not wrong


def test_no_import_runs_up_the_layers_nor_into_cli():
    def top(module: str) -> str:
        return module.split(".")[1] if module.count(".") else "core"

    upward = []
    for a, b in _imports():
        if b.startswith("rclpy") or b == "dels3d_ros" or top(a) not in TOP_ORDER or top(b) not in TOP_ORDER:
            continue
        if (top(b) == "cli" and top(a) != "cli") or TOP_ORDER.index(top(b)) > TOP_ORDER.index(top(a)):
            upward.append((a, b))
    assert not upward


def test_the_cores_packages_import_only_those_below_them():
    upward = [(a, b) for a, b in _imports() if a.startswith("dels3d_ros.core.") and b.startswith("dels3d_ros.core.")
              and CORE_ORDER.index(_core_layer(b)) > CORE_ORDER.index(_core_layer(a))]
    assert not upward
