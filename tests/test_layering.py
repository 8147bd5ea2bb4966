"""The import rules of DESIGN.md §1, checked by walking every module's AST."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# package prefix -> prefixes it must never import
FORBIDDEN: dict[str, tuple[str, ...]] = {
    "p3dx": ("controller", "tools"),
    "controller": ("p3dx", "tools", "serial"),
    "p3dx.protocol": ("serial", "os", "socket", "time", "threading", "p3dx.client",
                      "p3dx.transport", "p3dx.robot", "p3dx.emulator", "logging"),
}
# p3dx.emulator may import only these p3dx modules
EMULATOR_ALLOWED = ("p3dx.protocol", "p3dx.params", "p3dx.errors", "p3dx.emulator")


def _modules() -> list[tuple[str, Path]]:
    out = []
    for pkg in ("p3dx", "controller", "tools"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            rel = path.relative_to(ROOT).with_suffix("")
            parts = list(rel.parts)
            if parts[-1] == "__init__":
                parts.pop()
            out.append((".".join(parts), path))
    return out


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def _under(name: str, prefix: str) -> bool:
    return name == prefix or name.startswith(prefix + ".")


@pytest.mark.parametrize(("module", "path"), _modules(), ids=lambda v: str(v))
def test_import_directions(module: str, path: Path) -> None:
    imported = _imports(path)
    for pkg, banned in FORBIDDEN.items():
        if not _under(module, pkg):
            continue
        bad = sorted(i for i in imported for b in banned if _under(i, b))
        assert not bad, f"{module} imports {bad}, which DESIGN.md §1 forbids for {pkg}"
    if _under(module, "p3dx.emulator"):
        bad = sorted(
            i for i in imported
            if _under(i, "p3dx") and not any(_under(i, a) for a in EMULATOR_ALLOWED)
        )
        assert not bad, f"{module} imports {bad}; the emulator may use only {EMULATOR_ALLOWED}"
