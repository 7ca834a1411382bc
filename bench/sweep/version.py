"""The code version of a sweep cell: what must change for a cached cell to be computed again.

A cell depends on the package version, the source of its refiner's module, the source of the problem
generator (``planegeom/synth/random_pairs.py``) and the source of the cell evaluation
(``bench/sweep/cell.py``). Each source enters as the SHA-256 of its file's bytes, so a changed refiner
module recomputes only the cells of the refiners defined in it. What the key does not see: helper modules
a refiner calls (solvers, ``oneplane_ransac.py``) and learned weights files; after changing those, run the
sweep with ``recompute=True`` (``--recompute``) or into a new folder.
"""

from __future__ import annotations

import functools
import hashlib
import sys
from pathlib import Path

import planegeom as pg

__all__ = ["source_hash", "refiner_source_hash", "problems_source_hash", "cell_source_hash", "code_version",
           "sweep_code_version"]


def source_hash(path) -> str:
    """SHA-256 (hex) of the bytes of the file ``path``."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _module_file(module_name: str) -> str:
    module = sys.modules.get(module_name)
    if module is None:
        __import__(module_name)
        module = sys.modules[module_name]
    return module.__file__


@functools.lru_cache(maxsize=None)
def refiner_source_hash(method: str) -> str:
    """SHA-256 of the source file of the module that defines the refiner ``method``."""
    return source_hash(_module_file(pg.refiners.refiner_class(method).__module__))


@functools.lru_cache(maxsize=None)
def problems_source_hash() -> str:
    """SHA-256 of the source of ``planegeom.synth.random_pairs`` (the sweep's problems)."""
    return source_hash(_module_file("planegeom.synth.random_pairs"))


@functools.lru_cache(maxsize=None)
def cell_source_hash() -> str:
    """SHA-256 of the source of ``bench.sweep.cell`` (how a cell is computed and recorded)."""
    return source_hash(_module_file("bench.sweep.cell"))


def code_version(method: str) -> dict:
    """The code version of the cells of ``method``, as JSON values."""
    return {"planegeom": pg.__version__, "refiner_source": refiner_source_hash(method),
            "problems_source": problems_source_hash(), "cell_source": cell_source_hash()}


def sweep_code_version(methods) -> dict:
    """The code version of a sweep over ``methods`` (for ``sweep.json``): one refiner source hash per method."""
    return {"planegeom": pg.__version__, "problems_source": problems_source_hash(),
            "cell_source": cell_source_hash(), "refiner_source": {m: refiner_source_hash(m) for m in methods}}
