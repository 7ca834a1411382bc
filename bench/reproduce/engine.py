"""Running a table's protocol: the synthetic sets (generated once per run, cached on disk), each row's
method on its set, and the measure the table reports (pose errors, matching quality, size and time,
plane AP).

Every number comes from the sets and refiners as they are: ``paper`` values are read from the paper's
tables (``bench.paper``) only to be printed beside ours.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import planegeom as pg

from ..compare import Case, run_method
from ..options import build_options
from ..paper import SECTIONS, paper_tables
from .protocols import Protocol, Row, SetSpec, protocol

__all__ = ["ReproduceConfig", "RowResult", "TableResult", "run_table", "SetCache", "check_methods"]


@dataclass(frozen=True)
class ReproduceConfig:
    """``pairs`` pairs of each set from ``seed``; slow refiners (seconds per pair) on ``slow_pairs``;
    ``workers`` processes generating the sets; ``cache`` the folder of generated sets (None: none kept);
    ``options``: ((refiner name, ((dotted option key, value), ...)), ...) applied wherever that refiner runs."""

    family: str = "mp3d"
    pairs: int = 200
    seed: int = 0
    slow_pairs: int = 5
    workers: int = 1
    cache: str | None = None
    options: tuple = ()

    def options_of(self, method: str) -> tuple:
        """The (dotted key, value) overrides of ``method``'s options."""
        return dict(self.options).get(method, ())


@dataclass(frozen=True, eq=False)
class RowResult:
    """One reproduced row: its protocol ``row``, ``values`` (column key -> ours), ``paper`` (column key ->
    the paper's, None where the paper has none), ``pairs`` measured, per-pair errors (pose measures),
    statuses, and ``note`` (why it was skipped or restricted)."""

    row: Row
    values: dict
    paper: dict
    pairs: int = 0
    per_pair: dict = field(default_factory=dict)
    statuses: dict = field(default_factory=dict)
    note: str = ""


@dataclass(frozen=True, eq=False)
class TableResult:
    table: str
    family: str
    protocol: Protocol
    columns: tuple[str, ...]
    rows: tuple[RowResult, ...]
    seconds: float


# Sets -------------------------------------------------------------------------------------------------

def _preset(spec: SetSpec):
    from planegeom.synth import get_preset

    preset = get_preset(spec.preset).replace(rgb=spec.rgb)
    for key, value in spec.changes:
        if key == "matcher":
            preset = preset.replace(matcher=_matcher(value, preset.matcher))
        else:
            preset = preset.replace(**{key: value})
    return preset


def _matcher(text: str, current):
    """A matcher from the protocol's short form: "corrupted(precision=P, recall=R)" or
    "sinkhorn(threshold=T)" (the preset's Sinkhorn matcher with another threshold)."""
    from planegeom.synth.observe import CorruptedMatcher, SinkhornMatcher

    kind, _, args = text.partition("(")
    kwargs = {k.strip(): float(v) for k, v in (a.split("=") for a in args.rstrip(")").split(",") if a.strip())}
    if kind == "corrupted":
        return CorruptedMatcher(**kwargs)
    if kind == "sinkhorn":
        base = current if isinstance(current, SinkhornMatcher) else SinkhornMatcher()
        return dataclasses.replace(base, **kwargs)
    raise ValueError(f"matcher: unknown protocol matcher {text!r}")


class SetCache:
    """The sets of one run: generated once, kept in memory, and saved under ``folder`` (keyed by the
    preset's every knob, the pairs, the seed and the generator's data version) for the next run."""

    def __init__(self, config: ReproduceConfig, progress: bool = False):
        self.config, self.progress = config, progress
        self._sets: dict[SetSpec, list] = {}

    def _path(self, preset) -> Path | None:
        if self.config.cache is None:
            return None
        from planegeom.synth import preset_meta

        meta = preset_meta(preset, self.config.seed, self.config.pairs)
        meta.pop("planegeom")
        key = hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:16]
        return Path(self.config.cache) / f"{preset.name}-{key}.npz"

    def items(self, spec: SetSpec) -> list:
        if spec not in self._sets:
            self._sets[spec] = self._load_or_generate(spec)
        return self._sets[spec]

    def _load_or_generate(self, spec: SetSpec) -> list:
        from planegeom.synth import generate, load_dataset, preset_meta, save_dataset

        preset = _preset(spec)
        path = self._path(preset)
        if path is not None and path.is_file():
            return list(load_dataset(path))
        items = generate(preset, self.config.pairs, self.config.seed, workers=self.config.workers,
                         progress=self.progress)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.stem}.{os.getpid()}.part.npz")
            save_dataset(tmp, items, preset_meta(preset, self.config.seed, self.config.pairs))
            os.replace(tmp, path)   # a complete file or none
        return items


# Measures ---------------------------------------------------------------------------------------------

#: Methods that are not refiners: the ground-truth pose (for the AP ceiling).
GT = "gt"
_POSE_KEYS = ("trans_median_m", "trans_mean_m", "trans_le_1m_pct", "trans_le_0.5m_pct", "trans_le_0.2m_pct",
              "rot_median_deg", "rot_mean_deg", "rot_le_30deg_pct", "rot_le_15deg_pct", "rot_le_10deg_pct")


def _pose_values(summary: pg.PoseSummary) -> dict:
    return dict(zip(_POSE_KEYS, dataclasses.astuple(summary)[:10]))


def _cases(items) -> list[Case]:
    return [Case(it.problem, it.gt.pose) for it in items]


def _run_pose(row: Row, items, config: ReproduceConfig):
    run = run_method(row.method, _cases(items), slow_pairs=config.slow_pairs, options=config.options_of(row.method))
    if run.summary is None:
        return {}, 0, {}, {}, run.note
    per_pair = {"rot_err_deg": run.rot_err_deg.tolist(), "trans_err_m": run.trans_err_m.tolist(),
                "ms": (1e3 * run.seconds).tolist()}
    values = _pose_values(run.summary)
    values["ms_per_pair"] = run.median_ms
    return values, run.pairs, per_pair, run.statuses, run.note


def _results_of(method: str, items, config: ReproduceConfig):
    """(RefineResults or None per item for the GT pose, note) of ``method`` on the items."""
    if method == GT:
        return [None] * len(items), ""
    run = run_method(method, _cases(items), slow_pairs=config.slow_pairs, options=config.options_of(method),
                     keep_results=True)
    return run.results, run.note


def _run_ap(row: Row, items, config: ReproduceConfig):
    from ..reconstruct import reconstruct_pair

    results, note = _results_of(row.method, items, config)
    if results is None:
        return {}, 0, {}, {}, note
    items = items[: len(results)]
    counts = None
    for i, (it, r) in enumerate(zip(items, results)):
        c = reconstruct_pair(it, i, row.method, r).ap
        counts = c if counts is None else counts + c
    return dict(counts.ap()), len(items), {}, {}, note


def _learned_matches(items, *, from_template: bool):
    from learned.matching import match_problems

    return match_problems([it.problem for it in items], from_template=from_template)


def _run_matching(row: Row, items, config: ReproduceConfig):
    from planegeom.metrics_matching import matching_counts
    from planegeom.metrics_planes import mask_iou

    kind = row.method.split(":", 1)[1]
    note = ""
    if kind == "sinkhorn":
        matches = [it.problem.matches for it in items]
    elif kind == "sparseplanes":
        results, note = _results_of("sparseplanes-discrete", items, config)
        matches = [r.matches if r.matches is not None else np.zeros((0, 2), np.int64) for r in results]
    elif kind in ("learned", "learned-cls"):
        cls = pg.refiners.refiner_class("nopesac-soft")
        if cls.unavailable():
            return {}, 0, {}, {}, f"unavailable: {cls.unavailable()}"
        matches = _learned_matches(items, from_template=kind == "learned-cls")
    else:
        raise ValueError(f"method: unknown matcher {row.method!r}")
    total = None
    for it, m in zip(items, matches):
        g = it.gt
        c = matching_counts(m, g.gt_matches, mask_iou(it.problem.planes1.masks, g.planes1.masks),
                            mask_iou(it.problem.planes2.masks, g.planes2.masks))
        total = c if total is None else total + c
    return {"precision_pct": 100 * total.precision, "recall_pct": 100 * total.recall,
            "f_score_pct": 100 * total.f_score}, len(items), {}, {}, note


def _run_size(row: Row, items, config: ReproduceConfig):
    method = row.method.split(":", 1)[1]
    cls = pg.refiners.refiner_class(method)
    if cls.unavailable():
        return {}, 0, {}, {}, f"unavailable: {cls.unavailable()}"
    values, pairs, _, statuses, note = _run_pose(Row(row.paper_row, method, row.data), items, config)
    out = {"time_matching_pose_s_per_image": values.get("ms_per_pair", float("nan")) / 1e3}
    cls = pg.refiners.refiner_class(method)
    refiner = cls(build_options(cls.Options, config.options_of(method)))
    params = getattr(refiner, "num_parameters", None)
    out["params_M"] = params() / 1e6 if callable(params) else float("nan")
    if not callable(params):
        note = (note + "; " if note else "") + "no learned parameters"
    return out, pairs, {}, statuses, note


def _candidate_precision(items) -> float:
    """Pooled precision (%) of the problems' candidate matches against the true matches among the detections."""
    right = sum(len({tuple(m) for m in it.problem.matches.tolist()} & {tuple(m) for m in it.gt.matches.tolist()})
                for it in items)
    total = sum(it.problem.num_matches for it in items)
    return 100.0 * right / total if total else float("nan")


_MEASURES = {"pose": _run_pose, "ap": _run_ap, "matching": _run_matching, "size": _run_size}


# Tables -----------------------------------------------------------------------------------------------

def _paper_rows(table: str, family: str) -> dict:
    sections = paper_tables()[table]["sections"]
    rows = sections.get(SECTIONS[family]) or sections.get("all") or []
    return {r["row"]: r for r in rows}


def _numeric_columns(table: str) -> tuple[str, ...]:
    t = paper_tables()[table]
    sample = next(iter(t["sections"].values()))[0]
    return tuple(c for c in t["columns"] if isinstance(sample.get(c), (int, float)) and not isinstance(sample.get(c), bool)
                 and c != "threshold")


def check_methods(protocols) -> None:
    """Every refiner the protocols name exists (a ValueError naming it otherwise), before anything runs."""
    known = set(pg.refiners.names()) | {GT}
    for p in protocols:
        for row in p.rows:
            if row.method is None or ":" in row.method:
                continue
            if row.method not in known:
                raise ValueError(f"method: table {p.table} names the refiner {row.method!r}, which is not registered")


def run_table(table: str, config: ReproduceConfig, sets: SetCache, *, progress=None) -> TableResult:
    """Run the protocol of ``table`` for ``config.family``; ``progress``: called with each row's label."""
    start = time.perf_counter()
    proto = protocol(table, config.family, paper_tables())
    columns = _numeric_columns(table) if table in paper_tables() else ()
    paper = _paper_rows(table, config.family) if table in paper_tables() else {}
    results = []
    for row in proto.rows:
        ref = {c: paper.get(row.paper_row, {}).get(c) for c in columns} if row.paper_row else {}
        if row.reason or proto.reason:
            results.append(RowResult(row, {}, ref, note=row.reason or proto.reason))
            continue
        if progress is not None:
            progress(f"{table}: {row.name} on {row.data.label}")
        items = sets.items(row.data)
        values, pairs, per_pair, statuses, note = _MEASURES[proto.measure](row, items, config)
        if "matching_precision_pct" in columns and values:
            values["matching_precision_pct"] = _candidate_precision(items)
        results.append(RowResult(row, values, ref, pairs, per_pair, statuses, note))
    return TableResult(table, config.family, proto, columns, tuple(results), time.perf_counter() - start)
