"""Baselines of reproduced tables and regression checks against them (posebench-style).

A baseline holds a run's values of the table's columns (its first seed; timings are not compared) and,
per row and column, a tolerance: twice the
spread (max - min) of that value over the baseline's seeds, at least a floor per unit. The seed
spread is how far the value moves when only the random draw of the sets changes; a change of the code
that moves it further, in the worse direction, is a regression. Runs are deterministic, so checking
the code a baseline was made with gives differences of exactly zero.
"""

from __future__ import annotations

import json
import math

__all__ = ["baseline_record", "check_against", "FLOORS", "worse"]

#: The smallest tolerance per column kind (metres, degrees, percent, others).
FLOORS = {"_m": 0.01, "_deg": 0.05, "_pct": 0.5}


def _floor(column: str) -> float:
    for suffix, value in FLOORS.items():
        if column.endswith(suffix):
            return value
    return 0.01


def worse(column: str, delta: float) -> bool:
    """Whether ``delta`` (new minus baseline) is a change for the worse: errors up, shares and AP down."""
    higher_is_better = column.endswith("_pct") or column.startswith("ap_") or column in ("f_score_pct",)
    return delta < 0 if higher_is_better else delta > 0


def _key(rec: dict, row: dict) -> str:
    return f"{rec['table']}|{rec['family']}|{row['paper_row']}|{row['label']}"


def baseline_record(runs: list[dict], config: dict) -> dict:
    """A baseline from the ``results.json`` payloads of several seeds (the first one's values)."""
    first = runs[0]
    values, tolerance = {}, {}
    for rec in first["tables"]:
        for row in rec["rows"]:
            key = _key(rec, row)
            values[key] = {c: v for c, v in row["values"].items() if c in rec["columns"]}   # no timings
            tolerance[key] = {}
            for col in values[key]:
                others = [_find(run, key).get(col) for run in runs]
                others = [x for x in others if x is not None and not math.isnan(x)]
                spread = (max(others) - min(others)) if len(others) > 1 else 0.0
                tolerance[key][col] = max(2.0 * spread, _floor(col))
    return {"format": "planegeom-reproduce-baseline/1", "config": config, "seeds": config.get("seeds"),
            "values": values, "tolerance": tolerance}


def _find(run: dict, key: str) -> dict:
    for rec in run["tables"]:
        for row in rec["rows"]:
            if _key(rec, row) == key:
                return row["values"]
    return {}


def check_against(baseline: dict, run: dict, *, columns=None) -> list[str]:
    """The regressions of ``run`` (a results payload) against ``baseline``: one line per row and column
    that got worse by more than its tolerance, or that is missing."""
    if baseline.get("format") != "planegeom-reproduce-baseline/1":
        raise ValueError(f"baseline: not a reproduce baseline (format {baseline.get('format')!r})")
    problems = []
    for key, base in baseline["values"].items():
        now = _find(run, key)
        for col, b in base.items():
            if b is None or (columns is not None and col not in columns):
                continue
            v = now.get(col)
            if v is None:
                problems.append(f"{key} {col}: missing (baseline {b:.3f})")
                continue
            tol = baseline["tolerance"][key][col]
            if worse(col, v - b) and abs(v - b) > tol:
                problems.append(f"{key} {col}: {v:.3f} against {b:.3f} (tolerance {tol:.3f})")
    return problems


def load_baseline(path) -> dict:
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise ValueError(f"check: no baseline file {str(path)!r}") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"check: {str(path)!r} is not JSON ({exc})") from None
