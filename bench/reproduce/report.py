"""A reproduced table as text (the paper's columns, with the paper's row, ours and the difference stacked),
as data (``results.json``, ``results.csv``) and as pictures (error CDFs, ours-vs-paper bars)."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np

from planegeom.files import write_text

from .engine import TableResult

__all__ = ["format_table", "table_record", "results_csv", "write_results", "plot_tables", "headline", "markdown_tables",
           "SHORT"]

#: Column key -> short header.
SHORT = {"trans_median_m": "t med m", "trans_mean_m": "t mean m", "trans_le_1m_pct": "t<=1m %",
         "trans_le_0.5m_pct": "t<=.5m %", "trans_le_0.2m_pct": "t<=.2m %", "rot_median_deg": "R med °",
         "rot_mean_deg": "R mean °", "rot_le_30deg_pct": "R<=30° %", "rot_le_15deg_pct": "R<=15° %",
         "rot_le_10deg_pct": "R<=10° %", "matching_precision_pct": "match P %", "precision_pct": "P %",
         "recall_pct": "R %", "f_score_pct": "F %", "params_M": "params M",
         "time_detection_s_per_image": "detect s", "time_matching_pose_s_per_image": "pose s",
         "time_total_s_per_image": "total s"}


def _short(column: str) -> str:
    if column in SHORT:
        return SHORT[column]
    if column.startswith("ap_"):   # ap_all_1m_30deg, ap_minus_offset_0.5m_15deg, ...
        parts = column[3:].replace("minus_", "-").split("_")
        return f"AP {parts[0]} {parts[1]}/{parts[2].replace('deg', '°')}"
    return column


def _num(x) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def _fmt(x, column: str) -> str:
    x = _num(x)
    if x is None:
        return "-"
    if column.endswith("_s_per_image"):
        return f"{x:.3f}"
    return f"{x:.2f}"


def _diff(ours, paper) -> float | None:
    o, p = _num(ours), _num(paper)
    return None if o is None or p is None else o - p


def format_table(t: TableResult, *, pairs: int, seed: int) -> str:
    """The table in the paper's column order; per row the paper's values, ours and ours minus the paper's."""
    sec = {"mp3d": "Matterport3D", "scannet": "ScanNet"}[t.family]
    head = f"tab:{t.table} ({sec} rows beside synthetic {t.family} sets, {pairs} pairs each, seed {seed}; {t.seconds:.0f} s)"
    if t.protocol.reason:
        return f"{head}\n  not reproduced: {t.protocol.reason}"
    cols = t.columns
    widths = [max(9, len(_short(c))) for c in cols]
    label_w = max([len(r.row.paper_row or "") for r in t.rows] + [len("  " + r.row.name) for r in t.rows] + [10])
    label_w = min(label_w, 58)

    def line(label, kind, values):
        cells = " | ".join(v.rjust(w) for v, w in zip(values, widths))
        return f"{label[:label_w].ljust(label_w)} {kind:<5} | {cells}"

    rule = "-" * len(line("", "", [""] * len(cols)))
    sets = sorted({r.row.data.label for r in t.rows if r.row.data is not None})
    lines = [head, f"  sets: {', '.join(sets)}", rule, line("row / ours", "", [_short(c) for c in cols]), rule]
    for r in t.rows:
        if r.row.paper_row is not None and r.paper:
            lines.append(line(r.row.paper_row, "paper", [_fmt(r.paper.get(c), c) for c in cols]))
        name = "  " + r.row.name
        if r.values:
            lines.append(line(name, "ours", [_fmt(r.values.get(c), c) for c in cols]))
            if r.row.paper_row is not None and r.paper:
                diffs = [_diff(r.values.get(c), r.paper.get(c)) for c in cols]
                lines.append(line("", "Δ", ["-" if d is None else f"{d:+.2f}" for d in diffs]))
        if r.note:
            who = r.row.name if r.row.method else "not reproduced"
            lines.append(f"{' ' * (label_w + 1)}      | {who}: {r.note}")
    lines.append(rule)
    if t.protocol.note:
        lines.append(f"  protocol: {t.protocol.note}")
    return "\n".join(lines)


def table_record(t: TableResult) -> dict:
    """The table as data: every row's values in the key names of tables.json, the paper's, the
    differences, counts, statuses and per-pair errors."""
    rows = []
    for r in t.rows:
        rows.append({
            "paper_row": r.row.paper_row, "label": r.row.name, "method": r.row.method,
            "set": None if r.row.data is None else r.row.data.label, "options": dict(r.row.options),
            "values": {k: _num(v) for k, v in r.values.items()}, "paper": {k: _num(v) for k, v in r.paper.items()},
            "diff": {c: _diff(r.values.get(c), r.paper.get(c)) for c in t.columns if r.paper},
            "pairs": r.pairs, "statuses": r.statuses, "note": r.note, "per_pair": r.per_pair,
        })
    return {"table": t.table, "family": t.family, "columns": list(t.columns), "note": t.protocol.note,
            "reason": t.protocol.reason, "seconds": t.seconds, "rows": rows}


def results_csv(records: list[dict]) -> str:
    """One line per (table, row, column): paper, ours, difference."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["table", "family", "paper_row", "label", "method", "set", "pairs", "column", "paper", "ours", "diff", "note"])
    for rec in records:
        for r in rec["rows"]:
            cols = rec["columns"] if (r["values"] or r["paper"]) else [""]
            for c in cols:
                w.writerow([rec["table"], rec["family"], r["paper_row"] or "", r["label"], r["method"] or "", r["set"] or "",
                            r["pairs"], c, r["paper"].get(c, ""), r["values"].get(c, ""), r["diff"].get(c, ""), r["note"]])
    return buf.getvalue()


def write_results(out_dir, payload: dict) -> list[str]:
    """``results.json`` and ``results.csv`` in ``out_dir`` (atomically); returns their paths."""
    from pathlib import Path

    out = Path(out_dir)
    paths = [out / "results.json", out / "results.csv"]
    write_text(paths[0], json.dumps(payload, indent=1, allow_nan=False, default=_json_default) + "\n", name="out")
    write_text(paths[1], results_csv(payload["tables"]), name="out")
    return [str(p) for p in paths]


def _json_default(x):
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating,)):
        return None if math.isnan(x) else float(x)
    raise TypeError(f"not JSON: {type(x).__name__}")


def plot_tables(records: list[dict], out_dir) -> list[str]:
    """Per table: ``<table>-<family>-vs-paper.png`` (bars of ours beside the paper's per column and row)
    and, for pose tables, ``<table>-<family>-cdf.png`` (rotation and translation error CDFs per row)."""
    from pathlib import Path

    from .plots import bars_vs_paper, error_cdfs

    paths = []
    for rec in records:
        if rec["reason"] or not rec["rows"]:
            continue
        stem = Path(out_dir) / f"{rec['table']}-{rec['family']}"
        if any(r["paper"] and r["values"] for r in rec["rows"]):
            paths.append(bars_vs_paper(rec, f"{stem}-vs-paper.png"))
        if any(r["per_pair"] for r in rec["rows"]):
            paths.append(error_cdfs(rec, f"{stem}-cdf.png"))
    return paths


def headline(payload: dict) -> dict[str, str]:
    """The results-record headline of a run: its sets and, per table, how many rows it reproduced."""
    cfg = payload["config"]
    out = {"sets": f"{cfg['pairs']} pairs each, {cfg['family']}, seed {cfg['seed']}"}
    for rec in payload["tables"]:
        done = sum(1 for r in rec["rows"] if r["values"])
        out[rec["table"]] = rec["reason"] and "not reproduced" or f"{done} of {len(rec['rows'])} rows run, {rec['seconds']:.0f} s"
    return out


_MEDIANS = (("trans_median_m", "t med (m)"), ("rot_median_deg", "R med (°)"))


def markdown_tables(payload: dict, extra_methods=()) -> str:
    """The run's pose tables as markdown: per paper row (and rows of ``extra_methods``) the paper's and our
    translation and rotation medians."""
    cfg = payload["config"]
    lines = []
    for rec in payload["tables"]:
        if rec["reason"] or not any(c in rec["columns"] for c, _ in _MEDIANS):
            continue
        rows = [r for r in rec["rows"] if (r["paper_row"] or r["method"] in extra_methods) and (r["values"] or r["paper"])]
        sets = ", ".join(dict.fromkeys(f"`{r['set']}`" for r in rows if r["set"]))
        lines += [f"`tab:{rec['table']}` ({cfg['pairs']} pairs per set, seed {cfg['seed']}; {sets}):", "",
                  "| paper row | ours | t med m, paper / ours | R med °, paper / ours |", "|---|---|---|---|"]
        for r in rows:
            cells = [f"{_fmt(r['paper'].get(col), col) if r['paper'] else '-'} / "
                     f"{_fmt(r['values'].get(col), col) if r['values'] else '-'}" for col, _ in _MEDIANS]
            ours = r["method"] if r["values"] else "not reproduced"
            lines.append(f"| {r['paper_row'] or ''} | {ours} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines).rstrip()
