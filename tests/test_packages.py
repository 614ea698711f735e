"""The packages: their public names resolve, the layering sim <- carve <- calib <- protocols
holds for every import (also those inside functions), and ``import carve`` stays light."""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: Each package and the packages of ours it may import.
LAYERS = {
    "sim": set(),
    "carve": {"sim"},
    "calib": {"sim", "carve"},
    "protocols": {"sim", "carve", "calib"},
}


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import in ``path``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module.split(".")[0]))
        elif isinstance(node, ast.Import):
            out.extend((node.lineno, a.name.split(".")[0]) for a in node.names)
    return out


@pytest.mark.parametrize("package", sorted(LAYERS))
def test_imports_point_down_the_layers(package):
    forbidden = set(LAYERS) - LAYERS[package] - {package}
    wrong = [f"{path.relative_to(ROOT)}:{line} imports {name}"
             for path in sorted((ROOT / package).rglob("*.py"))
             for line, name in _imports(path) if name in forbidden]
    assert not wrong, wrong


@pytest.mark.parametrize("package", ["sim", "carve", "calib"])
def test_public_names_resolve(package):
    module = importlib.import_module(package)
    assert module.__all__, f"{package} names no public API"
    missing = [name for name in module.__all__ if getattr(module, name, None) is None]
    assert not missing, missing


def test_import_carve_is_light():
    # the package's names load on first use: importing it pulls in no ray engine or boolean
    code = "import sys, carve; print(sorted(m for m in ('trimesh', 'manifold3d', 'cv2') if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert done.stdout.strip() == "[]"


def test_unknown_carve_name_is_an_attribute_error():
    import carve

    with pytest.raises(AttributeError, match="no_such_name"):
        carve.no_such_name  # noqa: B018
