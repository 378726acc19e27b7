"""The layering (README, "Code layout"; docs/estimators.md): ``factors`` imports only geoloc's types, geometry and
estimation interface (interface, registry, gating); ``geoloc`` never imports ``factors`` or ``runners``. Read from
the source (every import statement, top level or inside functions), so a lazy import cannot hide a dependency."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: what factors/ may import from geoloc
FACTORS_MAY_IMPORT = (
    "geoloc.types",
    "geoloc.geometry",
    "geoloc.estimation.interface",
    "geoloc.estimation.registry",
    "geoloc.estimation.gating",
)


def imported_modules(path: Path) -> set[str]:
    """Every module an ``import`` or ``from ... import`` in ``path`` names (absolute imports)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)  # from geoloc import tracking
    return out


def _is_under(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _sources(package: str) -> list[Path]:
    return sorted((ROOT / package).rglob("*.py"))


def _geoloc_modules() -> set[str]:
    return {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__") for p in _sources("geoloc")}


def test_the_walk_sees_imports_inside_functions(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\n\ndef g():\n    from geoloc.tracking import track\n    import factors.isam2\n")
    assert {"os", "geoloc.tracking", "geoloc.tracking.track", "factors.isam2"} <= imported_modules(f)


def factors_violations(path: Path) -> list[str]:
    """The geoloc modules ``path`` imports beyond :data:`FACTORS_MAY_IMPORT`."""
    modules = _geoloc_modules() | {"geoloc"}
    return sorted(
        m
        for m in imported_modules(path)
        if m in modules  # a module's name (``from geoloc.types import Drive`` also yields geoloc.types.Drive)
        and not any(_is_under(m, allowed) for allowed in FACTORS_MAY_IMPORT)
    )


def test_a_factors_module_importing_the_experiment_layer_is_caught(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("from geoloc.types import Drive\nfrom geoloc.estimation.registry import get_spec\n")
    assert factors_violations(f) == []
    f.write_text("from geoloc.types import Drive\n\ndef g():\n    from geoloc.tracking import TrackingConfig\n")
    assert factors_violations(f) == ["geoloc.tracking"]
    f.write_text("from geoloc import metrics\n")
    assert factors_violations(f) == ["geoloc", "geoloc.metrics"]


@pytest.mark.parametrize("path", _sources("factors"), ids=lambda p: p.name)
def test_factors_imports_only_types_geometry_and_the_estimation_interface(path):
    bad = factors_violations(path)
    assert bad == [], f"{path.relative_to(ROOT)} imports {bad}; factors/ may import only {FACTORS_MAY_IMPORT}"


@pytest.mark.parametrize("path", _sources("geoloc"), ids=lambda p: str(p.relative_to(ROOT / "geoloc")))
def test_geoloc_never_imports_factors_or_runners(path):
    bad = sorted(m for m in imported_modules(path) if _is_under(m, "factors") or _is_under(m, "runners"))
    assert bad == [], f"{path.relative_to(ROOT)} imports {bad}: estimators come through the registry"
