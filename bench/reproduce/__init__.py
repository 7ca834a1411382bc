"""``planegeom reproduce``: the paper's tables reproduced on the synthetic benchmark, side by side.

For each table (``protocols``), the synthetic experiment that matches its protocol runs on the
project's refiners (``engine``) and is printed in the paper's column layout with the paper's row, ours
and the difference (``report``); every run writes ``results.json`` and ``results.csv`` (and PNGs with
``--plot``); ``check`` compares a run with a committed baseline.
"""

from __future__ import annotations

import dataclasses
import sys

import planegeom as pg

from ..options import build_options, parse_refiner_option
from .check import baseline_record, check_against, load_baseline
from .engine import ReproduceConfig, SetCache, TableResult, check_methods, run_table
from .protocols import NOT_REPRODUCED, POSE_TABLES, TABLES, protocol
from .report import format_table, plot_tables, table_record, write_results

__all__ = ["ReproduceConfig", "TABLES", "POSE_TABLES", "NOT_REPRODUCED", "run_reproduce", "parse_options",
           "baseline_record", "check_against", "load_baseline", "format_table", "plot_tables", "write_results"]


def parse_options(specs) -> tuple:
    """``["oneplane-soft.temperature=0.5", ...]`` -> ``(("oneplane-soft", (("temperature", 0.5),)), ...)``:
    one value each, typed by the refiner's options (``bench.options``) and checked by building the options
    (a ValueError naming the bad one), before anything runs."""
    by_method: dict[str, dict] = {}
    for spec in specs or ():
        method, key, values = parse_refiner_option(spec)
        if len(values) != 1:
            raise ValueError(f"option {spec!r}: reproduce takes one value per option (sweeps take several)")
        by_method.setdefault(method, {})[key] = values[0]
    out = tuple((m, tuple(sorted(opts.items()))) for m, opts in sorted(by_method.items()))
    for method, overrides in out:
        build_options(pg.refiners.refiner_class(method).Options, overrides)
    return out


def run_reproduce(tables, config: ReproduceConfig, *, progress: bool = False, echo=None) -> tuple[list[TableResult], dict]:
    """Run ``tables`` (default: every pose-related table); returns the results and the ``results.json``
    payload. ``echo`` (e.g. ``print``) receives each table's text as soon as it is done."""
    from tqdm import tqdm

    from ..paper import paper_tables
    from ..results import code_commit

    tables = list(tables or POSE_TABLES)
    for t in tables:
        if t not in TABLES:
            raise ValueError(f"table: no table {t!r}; the paper's tables are {', '.join(TABLES)}")
    protos = [protocol(t, config.family, paper_tables()) for t in tables]
    check_methods(protos)
    sets = SetCache(config, progress=progress)
    steps = sum(len(p.rows) for p in protos)
    bar = tqdm(total=steps, desc="reproduce", unit="row", disable=not progress, file=sys.stderr, leave=False)
    results = []
    try:
        for t in tables:
            def step(label):
                bar.set_postfix_str(label[:60])
            res = run_table(t, config, sets, progress=step)
            bar.update(max(len(res.rows), 1))
            results.append(res)
            if echo is not None:
                echo(format_table(res, pairs=config.pairs, seed=config.seed))
    finally:
        bar.close()
    payload = {"format": "planegeom-reproduce/1", "planegeom": pg.__version__, "commit": code_commit(),
               "config": dataclasses.asdict(config), "tables": [table_record(r) for r in results]}
    return results, payload
