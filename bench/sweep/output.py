"""A sweep's results: ``sweep.json``, ``sweep.csv``, ``timing.json``, the printed table and the plot.

``sweep.json`` and ``sweep.csv`` hold only what is deterministic (config, code version, every cell's
summary, statuses and per-pair errors), so they are the same bytes however and wherever the cells ran;
wall times go to ``timing.json`` and the printed table.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from planegeom.files import atomic_write, write_text

from .grid import SweepConfig

__all__ = ["SWEEP_FORMAT", "SUMMARY_KEYS", "sweep_cells", "sweep_document", "timing_document", "sweep_csv",
           "write_outputs", "format_sweep_table", "plot_sweep"]

SWEEP_FORMAT = "planegeom-sweep/1"
#: The paper's pose columns (``tables.json`` keys), as ``PoseSummary.as_dict`` spells them.
SUMMARY_KEYS = ("trans_median_m", "trans_mean_m", "trans_le_1m_pct", "trans_le_0.5m_pct", "trans_le_0.2m_pct",
                "rot_median_deg", "rot_mean_deg", "rot_le_30deg_pct", "rot_le_15deg_pct", "rot_le_10deg_pct")
POINT_KEYS = ("normal_noise_deg", "offset_noise_m", "outlier_ratio", "num_planes")
PER_PAIR_KEYS = ("rot_err_deg", "trans_err_m", "status")


def _json_value(value):
    return list(map(_json_value, value)) if isinstance(value, tuple) else value


def sweep_cells(specs, keys, records) -> list[dict]:
    """The cells of ``sweep.json`` in grid order: where each is on the grid, its key, summary, statuses and
    per-pair errors (``records`` keyed by cell key)."""
    cells = []
    for spec, key in zip(specs, keys):
        record = records[key]
        point = {k: getattr(spec.point, k) for k in POINT_KEYS}
        cells.append({"key": key, **point, "method": spec.method,
                      "options": {k: _json_value(v) for k, v in spec.options}, "options_text": spec.options_text(),
                      "pairs": spec.pairs, "problem_seed": spec.problem_seed,
                      # a fixed key order, whether the record was just computed or read back from its file
                      "summary": {k: record["summary"][k] for k in (*SUMMARY_KEYS, "count")},
                      "statuses": dict(sorted(record["statuses"].items())),
                      "per_pair": {k: record["per_pair"][k] for k in PER_PAIR_KEYS}})
    return cells


def sweep_document(config: SweepConfig, code: dict, cells: list[dict]) -> dict:
    return {"format": SWEEP_FORMAT, "config": config.as_dict(), "code": code, "cells": cells}


def timing_document(keys, records) -> dict:
    """Wall times of every cell (when and where it was computed decides them; not part of sweep.json)."""
    return {"cells": {key: {"ms_per_pair_median": 1e3 * float(np.median(records[key]["timing"]["seconds_per_pair"])),
                            **records[key]["timing"]} for key in keys}}


def _statuses_text(statuses: dict) -> str:
    return ";".join(f"{k}:{v}" for k, v in statuses.items())


def sweep_csv(cells: list[dict]) -> str:
    """One row per cell: the grid point, method, options, pairs, the paper's columns, statuses and key."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow([*POINT_KEYS, "method", "options", "pairs", *SUMMARY_KEYS, "statuses", "key"])
    for c in cells:
        writer.writerow([*(repr(c[k]) for k in POINT_KEYS), c["method"], c["options_text"], c["pairs"],
                         *(repr(c["summary"][k]) for k in SUMMARY_KEYS), _statuses_text(c["statuses"]), c["key"]])
    return buffer.getvalue()


def write_outputs(out, document: dict, timing: dict) -> dict[str, Path]:
    """Write ``sweep.json``, ``sweep.csv`` and ``timing.json`` into ``out`` (each atomically)."""
    out = Path(out)
    paths = {"json": out / "sweep.json", "csv": out / "sweep.csv", "timing": out / "timing.json"}
    write_text(paths["json"], json.dumps(document, indent=1, allow_nan=False) + "\n", name="out")
    write_text(paths["csv"], sweep_csv(document["cells"]), name="out")
    write_text(paths["timing"], json.dumps(timing, indent=1, sort_keys=True, allow_nan=False) + "\n", name="out")
    return paths


def _table(header: list[str], rows: list[list[str]], left: int) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    fmt = lambda row: "  ".join(c.ljust(w) if i < left else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths)))
    return "\n".join([fmt(header), "  ".join("-" * w for w in widths), *map(fmt, rows)])


def format_sweep_table(document: dict, timing: dict) -> str:
    """The sweep as one text table, a row per cell: grid point, method and options, the paper's ten pose
    columns (translation in metres, rotation in degrees, shares in percent) and ms per pair."""
    c = document["config"]
    title = (f"planegeom sweep: {len(document['cells'])} cells of {c['pairs']} random plane pairs (seed {c['seed']}, "
             f"noise {c['noise']}); errors against the ground-truth cam2_from_cam1")
    header = ["normal°", "offset m", "outliers", "matches", "method", "options",
              "t med", "t mean", "<=1m", "<=0.5m", "<=0.2m", "r med", "r mean", "<=30°", "<=15°", "<=10°", "ms/pair"]
    rows = []
    for cell in document["cells"]:
        s = cell["summary"]
        ms = timing["cells"][cell["key"]]["ms_per_pair_median"]
        rows.append([f"{cell['normal_noise_deg']:g}", f"{cell['offset_noise_m']:g}", f"{cell['outlier_ratio']:g}",
                     str(cell["num_planes"]), cell["method"], cell["options_text"] or "-",
                     *(f"{s[k]:.3f}" for k in SUMMARY_KEYS[:2]), *(f"{s[k]:.1f}" for k in SUMMARY_KEYS[2:5]),
                     *(f"{s[k]:.2f}" for k in SUMMARY_KEYS[5:7]), *(f"{s[k]:.1f}" for k in SUMMARY_KEYS[7:]),
                     f"{ms:.3f}"])
    return title + "\n" + _table(header, rows, left=6)


def _axes(config: dict) -> list[tuple[str, list, str]]:
    """(label, values, how a cell's value is read) of the swept variables with more than one value."""
    axes = []
    if config["noise"] == "paired":
        noise = list(zip(config["normal_noise_deg"], config["offset_noise_m"]))
        if len(noise) > 1:
            axes.append(("plane noise (deg / m)", noise, "noise"))
    else:
        for key, label in (("normal_noise_deg", "normal noise (deg)"), ("offset_noise_m", "offset noise (m)")):
            if len(config[key]) > 1:
                axes.append((label, config[key], key))
    for key, label in (("outlier_ratio", "outlier ratio"), ("num_planes", "matches per pair")):
        if len(config[key]) > 1:
            axes.append((label, config[key], key))
    return axes or [("outlier ratio", config["outlier_ratio"], "outlier_ratio")]


def _coordinate(cell: dict, how: str):
    return (cell["normal_noise_deg"], cell["offset_noise_m"]) if how == "noise" else cell[how]


_HELD = {"noise": lambda v: f"plane noise {v[0]:g} deg / {v[1]:g} m", "normal_noise_deg": lambda v: f"normal noise {v:g} deg",
         "offset_noise_m": lambda v: f"offset noise {v:g} m", "outlier_ratio": lambda v: f"outlier ratio {v:g}",
         "num_planes": lambda v: f"{v} matches"}


def plot_sweep(path, document: dict) -> Path:
    """A PNG at ``path``: for each swept variable, the rotation and translation medians against it, one line
    per method and options, the other variables at their first values (matplotlib, imported here)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    config, cells = document["config"], document["cells"]
    axes = [(label, [tuple(v) if how == "noise" else v for v in values], how) for label, values, how in _axes(config)]
    first = {"noise": (config["normal_noise_deg"][0], config["offset_noise_m"][0]),
             **{k: config[k][0] for k in POINT_KEYS}}
    fig = Figure(figsize=(11, 3.6 * len(axes)), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.subplots(len(axes), 2, squeeze=False)
    variants = list(dict.fromkeys((c["method"], c["options_text"]) for c in cells))
    for row, (label, values, how) in enumerate(axes):
        fixed = {h: first[h] for _, _, h in axes if h != how}
        held = [c for c in cells if all(_coordinate(c, h) == v for h, v in fixed.items())]
        for col, (key, ylabel) in enumerate((("rot_median_deg", "rotation median (deg)"),
                                             ("trans_median_m", "translation median (m)"))):
            ax = grid[row, col]
            for method, options in variants:
                mine = {_coordinate(c, how): c["summary"][key] for c in held
                        if (c["method"], c["options_text"]) == (method, options)}
                xs = [x for x in values if x in mine]
                positions = [values.index(x) for x in xs] if how == "noise" else xs
                ax.plot(positions, [mine[x] for x in xs], marker="o", label=method + (f" {options}" if options else ""))
            if how == "noise":
                ax.set_xticks(range(len(values)), [f"{n:g} / {d:g}" for n, d in values])
            ax.set_xlabel(label)
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            if fixed:
                ax.set_title(", ".join(_HELD[h](v) for h, v in fixed.items()), fontsize=8)
        grid[row, 0].legend(fontsize=7)
    fig.suptitle(f"planegeom sweep: {config['pairs']} pairs per cell, seed {config['seed']}")
    with atomic_write(path, "wb", name="plot") as f:
        fig.savefig(f, format="png", dpi=110)
    return Path(path)
