"""The house's contracts: what ``import planegeom`` loads and costs, which package may import which,
private names, and the plane-only commands without the optional extras."""

import ast
import json
import subprocess
import sys
import warnings
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("planegeom", "learned", "baselines", "bench")
OPTIONAL = ("torch", "open3d", "numba", "matplotlib")
#: The deprecated alias of planegeom.synth, kept for one release; the only core module that imports the wing.
SHIM = "planegeom.synthetic"


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, capture_output=True, text=True).stdout


def test_import_planegeom_loads_the_geometry_core_only():
    out = json.loads(_run("import sys, json, planegeom; print(json.dumps(sorted(sys.modules)))"))
    ours = [m for m in out if m.split(".")[0] == "planegeom"]
    assert not [m for m in ours if m.startswith("planegeom.synth")]
    assert not [m for m in out if m.split(".")[0] in OPTIONAL + PACKAGES[1:]]
    assert len(ours) <= 40, ours   # 32 modules when this bound was set


def test_import_planegeom_costs_little_on_top_of_its_dependencies():
    code = """
import time
t = time.perf_counter(); import numpy, scipy.optimize, scipy.spatial.transform, scipy.linalg, cv2
t = time.perf_counter(); import planegeom
print(time.perf_counter() - t)
"""
    # The median of three fresh interpreters; 0.26 to 0.48 s on the development machine.
    seconds = sorted(float(_run(code)) for _ in range(3))[1]
    assert seconds < 1.5, seconds


def _modules():
    """(module name, is package init, path) of every module of the four packages."""
    for pkg in PACKAGES:
        for path in sorted((REPO / pkg).rglob("*.py")):
            rel = path.relative_to(REPO).with_suffix("")
            parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
            yield ".".join(parts), rel.name == "__init__", path


def _imports(name: str, is_init: bool, tree: ast.AST):
    """(absolute module imported, imported name or None, at module level?) of every import statement."""
    package = name if is_init else name.rpartition(".")[0]
    top = set(map(id, tree.body))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, None, id(node) in top
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            for a in node.names:
                yield mod, a.name, id(node) in top


def _layer(module: str) -> str:
    if module == "planegeom.synth" or module.startswith("planegeom.synth."):
        return "synth"
    return module.split(".")[0]


#: layer -> the layers and optional packages it must never import (anywhere / at module level).
NEVER = {"planegeom": ("synth", "learned", "baselines", "bench", "torch"), "synth": ("learned", "baselines", "bench", "torch"),
         "learned": ("baselines", "bench"), "baselines": ("bench",)}
NOT_AT_IMPORT = {"planegeom": ("open3d", "numba", "matplotlib"), "synth": ("open3d", "numba", "matplotlib"),
                 "baselines": ("open3d", "numba", "matplotlib", "torch")}
#: The one module that imports numba when imported (its compiled loops); every user imports it lazily.
COMPILED = "planegeom.synth._compiled"


def test_dependencies_point_down_and_heavy_packages_load_lazily():
    offenders = []
    for name, is_init, path in _modules():
        if name == SHIM:
            continue
        layer = _layer(name)
        for mod, item, top in _imports(name, is_init, ast.parse(path.read_text())):
            targets = {_layer(mod)} | ({_layer(f"{mod}.{item}")} if item else set())
            heavy = set(NOT_AT_IMPORT.get(layer, ())) if name != COMPILED else set()
            if targets & set(NEVER.get(layer, ())) or (top and targets & heavy):
                offenders.append(f"{name}: {mod} {item or ''}")
            if top and COMPILED in (mod, f"{mod}.{item}"):
                offenders.append(f"{name}: imports {COMPILED} at import time")
    assert not offenders, offenders


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def test_no_module_imports_another_packages_private_names():
    # Private names (a leading underscore) stay inside their layer: planegeom's core, planegeom.synth,
    # learned, baselines, bench. Attribute access on imported names is checked too (Pose._x).
    modules = {name: is_init for name, is_init, _ in _modules()}
    offenders = []
    for name, is_init, path in _modules():
        tree = ast.parse(path.read_text())
        here = _layer(name)
        bound = {}
        for mod, item, _ in _imports(name, is_init, tree):
            if item is None or _layer(mod) not in NEVER.keys() | {"bench"}:
                continue
            origin = f"{mod}.{item}" if f"{mod}.{item}" in modules else mod
            path_names = origin.split(".")[1:] + ([] if origin.endswith(f".{item}") else [item])
            if _layer(origin) != here and any(_private(p) for p in path_names):
                offenders.append(f"{name}: from {mod} import {item}")
            bound[item] = _layer(origin)
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and _private(node.attr):
                origin = bound.get(node.value.id)
                if origin is not None and origin != here:
                    offenders.append(f"{name}: {node.value.id}.{node.attr}")
    assert not offenders, offenders


_WITHOUT_EXTRAS = """
import importlib.abc, sys
class Missing(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {optional!r}:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
sys.meta_path.insert(0, Missing())
from bench import cli
assert cli.main(["demo", "--pairs", "30", "--planes", "6"]) == 0
assert cli.main(["compare", "--methods", "initial", "closed-form", "ransac-3pl", "nopesac-soft", "--pairs", "5", "--quiet"]) == 0
from planegeom import refiners
print("REASON", refiners.refiner_class("nopesac-pi").unavailable())
import tempfile
with tempfile.TemporaryDirectory() as d:
    assert cli.main(["reproduce", "plane_noise_ab", "--pairs", "2", "--out", d, "--quiet"]) == 2
    assert cli.main(["generate", "--n", "2", "--out", d + "/x.npz", "--quiet"]) == 2
"""


def test_plane_only_commands_run_without_the_optional_extras():
    # As after `pip install .` with no extras: no torch, Open3D, numba or matplotlib.
    run = subprocess.run([sys.executable, "-c", _WITHOUT_EXTRAS.format(optional=OPTIONAL)], cwd=REPO,
                         capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    out = run.stdout
    assert "closed-form" in out and "ransac-3pl" in out and "random plane pairs" in out
    assert "nopesac-soft: unavailable: needs the package 'torch', which is not installed " \
           "(pip install 'planegeom[learned]')" in out
    assert "REASON needs the package 'torch'" in out
    assert "synthetic scenes need 'open3d'" in run.stderr
    assert "reproduce: the synthetic scenes need 'open3d', which is not installed: pip install 'planegeom[render]'" \
        in run.stderr and "Traceback" not in run.stderr


def test_the_old_names_still_work_and_warn():
    import planegeom as pg
    import planegeom.synth

    with pytest.warns(DeprecationWarning, match="planegeom.load_dataset is now planegeom.synth.load_dataset"):
        assert pg.load_dataset is planegeom.synth.load_dataset
    with pytest.warns(DeprecationWarning, match="planegeom.nume_ref is now planegeom.nume_ref_2.nume_ref_2"):
        assert pg.nume_ref is pg.nume_ref_2
    with pytest.warns(DeprecationWarning, match="planegeom.synthetic is now planegeom.synth"):
        assert pg.synthetic is planegeom.synth
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert pg.synth is planegeom.synth   # the new home: no warning
    with pytest.raises(AttributeError, match="no attribute 'nonsense'"):
        pg.nonsense


def test_version_is_exposed():
    import planegeom

    assert planegeom.__version__.count(".") == 2
