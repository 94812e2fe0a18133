"""The package layout: lower layers never import higher ones, and modules stay small.

Every ``import`` of every module is read (function-level imports included), so a lazy import
cannot hide a dependency on a higher layer.
"""

import ast
from pathlib import Path

import pytest
from conftest import ROOT

PACKAGE = Path(ROOT) / "stickjax"

# What each layer may import of stickjax (besides itself). io is the edge: its errors,
# recordings and params modules sit low; its schema and job files build the option objects of
# the layers above and are imported only by app.
LOW_IO = {"io.errors", "io.recordings"}
ALLOWED = {
    "model": set(),
    "solve": {"model"},
    "io.errors": set(),
    "io.recordings": {"io.errors"},
    "io.params": {"model", "io.errors"},
    "analysis": {"model", "solve"} | LOW_IO,
    "fit": {"model", "solve", "analysis"} | LOW_IO,
    "mjx": {"model", "solve", "analysis"} | LOW_IO,
    "io.overrides": {"io.errors"},
    "io.schema": {"model", "solve", "analysis", "fit", "mjx", "io.errors", "io.params"},
    "io.fit_schema": {"fit", "io.schema"},
    "io.job_files": {
        "model",
        "solve",
        "analysis",
        "fit",
        "mjx",
        "io.errors",
        "io.params",
        "io.schema",
        "io.fit_schema",
        "io.overrides",
    },
    "io": set(),
    "app": {"", "model", "solve", "analysis", "fit", "mjx", "io"},  # "" = the top-level package
}


def _layer(module: str) -> str:
    """``stickjax.io.params`` → ``io.params``; ``stickjax.fit.losses`` → ``fit``."""
    parts = module.split(".")[1:]
    if not parts:
        return ""
    if parts[0] == "io" and len(parts) > 1:
        return f"io.{parts[1]}"
    return parts[0]


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("stickjax"):
            if node.module in ("stickjax", "stickjax.io"):
                found |= {f"{node.module}.{a.name}" for a in node.names}
            else:
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.startswith("stickjax")}
    return found


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        name = ".".join(rel.parts).removesuffix(".__init__")
        if name != "stickjax":
            yield name, path


@pytest.mark.parametrize("name, path", list(_modules()), ids=lambda x: x if isinstance(x, str) else "")
def test_lower_layers_never_import_higher_ones(name, path):
    layer = _layer(name)
    allowed = ALLOWED[layer] | {layer}
    for target in _imports(path):
        t = _layer(target)
        ok = t in allowed or (t.startswith("io.") and "io" in allowed)
        assert ok, f"{name} ({layer}) imports {target} ({t}); {layer} may import only {sorted(allowed)}"


def test_the_layer_check_catches_an_upward_import(tmp_path):
    """The check above can fail: a model module importing the fit layer is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text("def f():\n    from stickjax.fit.losses import LossWeights\n")
    targets = {_layer(t) for t in _imports(bad)}
    assert targets == {"fit"} and not targets <= ALLOWED["model"]


def test_every_subpackage_says_what_it_may_import():
    for init in PACKAGE.glob("*/__init__.py"):
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        assert "import" in doc.lower(), f"{init.parent.name}/__init__.py does not state its import rule"


def test_modules_stay_small():
    sizes = {str(p.relative_to(PACKAGE)): len(p.read_text().splitlines()) for p in PACKAGE.rglob("*.py")}
    big = {k: n for k, n in sizes.items() if n > 400}  # past 400 lines a module holds two concepts: split it
    assert not big, f"modules over 400 lines: {big}"


def _private_imports(path: Path) -> list[tuple[int, str]]:
    """``(line, name)`` of each ``from stickjax... import _name`` in ``path``: a private name
    used outside its module."""
    return [
        (node.lineno, a.name)
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("stickjax")
        for a in node.names
        if a.name.startswith("_") and not a.name.startswith("__")
    ]


def test_no_module_imports_another_modules_private_names(tmp_path):
    """The library, the studies and the benchmarks use each other's public names only (tests may
    reach inside the module they test)."""
    found = [
        f"{p.relative_to(ROOT)}:{line}: {name}"
        for d in ("stickjax", "studies", "benchmarks")
        for p in sorted((Path(ROOT) / d).rglob("*.py"))
        for line, name in _private_imports(p)
    ]
    assert not found, found
    planted = tmp_path / "x.py"
    planted.write_text("from stickjax.fit.joint import _Static, joint_fit\n")
    assert _private_imports(planted) == [(1, "_Static")]


def test_public_names_stay():
    import stickjax as sj

    names = (
        "ConfigError Scenario load_params load_scenario RecordedTrial load_trial FECommands FEState FESystem "
        "Bounded FitOptions FitResult Positive fit targets_from_trial UnrolledTsit5 FTiJoint "
        "effective_femur_inertia_g_mm2 Schedule simulate SweepOptions SweepResult grid sweep Trajectory "
        "Leg LegCommands LegState RunSettings"
    ).split()
    missing = [n for n in names if not hasattr(sj, n)]
    assert not missing
    assert callable(sj.fit) and callable(sj.sweep)


def test_the_heavy_first_order_of_the_suite_names_test_files_that_exist():
    """tests/conftest.py hands the heaviest files to pytest-xdist first; a renamed or removed
    file left in that list would silently fall back to collection order."""
    import re

    here = Path(__file__).resolve().parent
    block = (here / "conftest.py").read_text().split("_HEAVY_FIRST = (", 1)[1].split(")", 1)[0]
    names = re.findall(r'"(test_\w+\.py)"', block)
    assert len(names) >= 10
    assert [n for n in names if not (here / n).is_file()] == []
    assert len(set(names)) == len(names)
