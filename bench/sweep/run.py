"""Running a sweep: the cached cells are read, the others computed serially, on local processes (joblib,
loky backend) or on a Dask distributed cluster, and each is stored the moment it is done.

The result does not depend on how cells ran: each cell's problems come from a seed derived from the
cell, results are assembled in grid order, and only deterministic values reach ``sweep.json`` and
``sweep.csv``. Workers return records to this process, which alone writes files (Dask workers need
not share its disk).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

from tqdm import tqdm

from . import cache, cell, version
from .grid import SweepConfig, expand
from .output import sweep_cells, sweep_document, timing_document, write_outputs

__all__ = ["SweepRun", "run_sweep", "prepare_out"]


@dataclass(frozen=True, eq=False)
class SweepRun:
    """A finished sweep: the ``sweep.json`` document, the timings, the keys computed in this run and those
    read from the cache, and the files written."""

    document: dict
    timing: dict
    computed: tuple[str, ...]
    cached: tuple[str, ...]
    paths: dict


def prepare_out(out) -> Path:
    """The output folder (created if missing, with its ``cells`` folder); ValueError when it cannot be."""
    if out is None or str(out) == "":
        raise ValueError("out: expected a folder for the cells and results (--out DIR)")
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise ValueError(f"out: {str(path)!r} is a file; give a folder")
    try:
        (path / cache.CELLS_DIR).mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"out: cannot create {str(path)!r} ({exc.strerror})") from None
    return path


def _serial(tasks):
    for spec, code in tasks:
        yield cell.compute_cell(spec, code)


def _joblib(tasks, jobs: int):
    from joblib import Parallel, delayed

    yield from Parallel(n_jobs=jobs, backend="loky", return_as="generator_unordered")(
        delayed(cell.compute_cell)(spec, code) for spec, code in tasks)


def _dask(tasks, scheduler: str, keys):
    """Connect to the scheduler now (a bad address fails before any cell runs); return the records as the
    cells finish."""
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise ValueError("scheduler: running on a Dask cluster needs dask.distributed: "
                         "pip install 'planegeom[distributed]'") from None
    try:
        client = Client(scheduler, timeout=20, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ValueError(f"scheduler: cannot connect to the Dask scheduler at {scheduler!r} ({exc})") from None

    def results():
        with client:
            futures = [client.submit(cell.compute_cell, spec, code, key=f"planegeom-sweep-{key}", pure=False)
                       for (spec, code), key in zip(tasks, keys)]
            for _, record in as_completed(futures, loop=client.loop, with_results=True):
                yield record

    return results()


def run_sweep(config: SweepConfig, out, *, jobs: int = 1, scheduler: str | None = None, recompute: bool = False,
              progress: bool = False) -> SweepRun:
    """Run ``config`` with its cells cached under ``out/cells``; write ``sweep.json``, ``sweep.csv`` and
    ``timing.json`` into ``out``. ``jobs`` > 1: that many local processes (joblib, loky); ``scheduler``:
    the address of a Dask scheduler (``dask.distributed.Client``); ``recompute``: ignore cached cells
    (and overwrite them). A cell that fails stops the sweep; the cells already done stay cached."""
    if not isinstance(config, SweepConfig):
        raise ValueError(f"config: expected SweepConfig, got {type(config).__name__}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs: expected a positive integer, got {jobs!r}")
    if scheduler is not None and jobs != 1:
        raise ValueError("jobs: give --jobs or --scheduler, not both (the Dask cluster decides its own workers)")
    out = prepare_out(out)
    specs = expand(config)
    codes = {m: version.code_version(m) for m in config.methods}
    keys = [cache.cell_key(spec.inputs(), codes[spec.method]) for spec in specs]
    records, todo = {}, {}
    for spec, key in zip(specs, keys):
        record = None if recompute else cache.load_cell(cache.cell_path(out, key), key)
        if record is not None:
            records[key] = record
        elif key not in todo:
            todo[key] = spec
    cached = tuple(records)
    tasks = [(spec, codes[spec.method]) for spec in todo.values()]
    if progress:
        print(f"planegeom sweep: {len(specs)} cells, {len(cached)} cached, {len(todo)} to compute", file=sys.stderr)
    if scheduler is not None:
        results = _dask(tasks, scheduler, list(todo))
    elif jobs > 1 and len(tasks) > 1:
        results = _joblib(tasks, jobs)
    else:
        results = _serial(tasks)
    with tqdm(total=len(set(keys)), initial=len(cached), desc="sweep cells", unit="cell", file=sys.stderr,
              disable=not progress) as bar:
        for record in results:
            key = cache.cell_key(record["inputs"], record["code"])
            cache.store_cell(cache.cell_path(out, key), record)
            records[key] = record
            bar.update(1)
    computed = tuple(k for k in todo if k in records)
    document = sweep_document(config, version.sweep_code_version(config.methods), sweep_cells(specs, keys, records))
    timing = timing_document(keys, records)
    return SweepRun(document, timing, computed, cached, write_outputs(out, document, timing))
