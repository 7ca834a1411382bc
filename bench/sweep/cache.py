"""The sweep's cell cache: one JSON file per cell under ``OUT/cells/``, named by the hash of its inputs
and code version.

A cell file is written atomically (``planegeom.files.write_text``) as soon as its cell is done, so a
killed sweep keeps every finished cell and its rerun computes only the others. Files are JSON (never
pickle); a file whose content does not hash to its name is an error that names it, not a silent
recomputation.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from planegeom.files import write_text

from .cell import CELL_FORMAT
from .grid import canonical_json

__all__ = ["cell_key", "cell_path", "load_cell", "store_cell", "CELLS_DIR"]

CELLS_DIR = "cells"


def cell_key(inputs: dict, code: dict) -> str:
    """The cell's name: the first 32 hex digits of the SHA-256 of its inputs and code version."""
    return hashlib.sha256(canonical_json({"inputs": inputs, "code": code}).encode()).hexdigest()[:32]


def cell_path(out, key: str) -> Path:
    return Path(out) / CELLS_DIR / f"{key}.json"


def load_cell(path: Path, key: str) -> dict | None:
    """The record stored at ``path`` for the cell ``key``, or None when there is none."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return None
    fix = f"delete {str(path)!r} to compute the cell again"
    try:
        record = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"out: the cell file {str(path)!r} is not valid JSON ({exc.msg}); {fix}") from None
    if not isinstance(record, dict) or record.get("format") != CELL_FORMAT or "inputs" not in record or "code" not in record:
        raise ValueError(f"out: {str(path)!r} is not a sweep cell file ({CELL_FORMAT}); {fix}")
    if cell_key(record["inputs"], record["code"]) != key:
        raise ValueError(f"out: the cell file {str(path)!r} holds another cell than its name says; {fix}")
    return record


def store_cell(path: Path, record: dict) -> None:
    """Write ``record`` to ``path`` atomically."""
    write_text(path, json.dumps(record, sort_keys=True, allow_nan=False) + "\n", name="out")
