"""Package-level contracts: import cost and layering."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, check=True, capture_output=True, text=True).stdout


def test_import_planegeom_leaves_torch_unimported():
    out = _run("import sys, planegeom; print('torch' in sys.modules, 'open3d' in sys.modules)")
    assert out.split() == ["False", "False"]


def test_core_never_imports_upper_layers():
    """planegeom/ must not import learned, baselines or bench (dependencies point down only)."""
    offenders = []
    for path in (REPO / "planegeom").rglob("*.py"):
        for line in path.read_text().splitlines():
            s = line.strip()
            if s.startswith(("import ", "from ")) and any(
                f" {pkg}" in s.split(" import ")[0] or s.startswith(f"from {pkg}") or s.startswith(f"import {pkg}")
                for pkg in ("learned", "baselines", "bench", "torch")
            ):
                offenders.append(f"{path.relative_to(REPO)}: {s}")
    assert not offenders, offenders


def test_version_is_exposed():
    import planegeom

    assert planegeom.__version__.count(".") == 2
