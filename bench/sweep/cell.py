"""Computing one sweep cell: its random problems, its refiner, its errors, as a JSON-ready record.

``compute_cell`` is a pure function of the cell's inputs and the code (timings aside), so a cell gives the
same record in this process, a joblib worker or a Dask worker. Errors are the paper's: rotation
``2 acos |<q_pred, q_gt>|`` in degrees, translation ``||t_pred - t_gt||`` in metres, against the true
``cam2_from_cam1``; the summary is ``planegeom.pose_summary`` keyed as the paper's tables.
"""

from __future__ import annotations

import time
from collections import Counter

import numpy as np

import planegeom as pg
from planegeom.synth import random_pairs

from . import version
from .grid import CellSpec

__all__ = ["CELL_FORMAT", "compute_cell"]

CELL_FORMAT = "planegeom-sweep-cell/1"


def compute_cell(spec: CellSpec, code: dict) -> dict:
    """Run ``spec`` and return its record: ``inputs`` (``spec.inputs()``), ``code``, ``summary`` (the paper's
    columns and ``count``), ``statuses`` (count per status), ``per_pair`` (``rot_err_deg``, ``trans_err_m``,
    ``status``, one entry per pair) and ``timing`` (``seconds_per_pair``: each pair's wall time; a refiner
    that vectorises over pairs gives every pair its share of the batch).

    ``code`` is the code version the caller expects (``version.code_version``); a worker whose code differs
    (another planegeom on a Dask worker) raises ValueError instead of computing a cell under a wrong key.
    """
    here = version.code_version(spec.method)
    if here != code:
        changed = ", ".join(k for k in code if code.get(k) != here.get(k))
        raise ValueError(f"code: this worker's {changed} differs from the sweep's for {spec.method!r}; install the "
                         "same planegeom (version and sources) wherever cells run")
    cls = pg.refiners.refiner_class(spec.method)
    refiner = spec.refiner()
    problems = random_pairs(spec.pairs, spec.point.problems_config(), seed=spec.problem_seed)
    start = time.perf_counter()
    if cls.slow:   # a slow replica runs pair by pair, so each pair has its own time
        results = [refiner.refine_batch([p])[0] for p in problems.problems()]
    else:
        results = refiner.refine_batch(problems.problems())
    cell_seconds = time.perf_counter() - start
    R = np.stack([r.pose.R for r in results])
    t = np.stack([r.pose.t for r in results])
    rot = pg.rotation_error_deg(R, problems.R_gt)
    trans = pg.translation_error_m(t, problems.t_gt)
    status = [r.status for r in results]
    return {"format": CELL_FORMAT, "inputs": spec.inputs(), "code": code,
            "summary": pg.pose_summary(rot, trans).as_dict(),
            "statuses": dict(sorted(Counter(status).items())),
            "per_pair": {"rot_err_deg": rot.tolist(), "trans_err_m": trans.tolist(), "status": status},
            "timing": {"seconds_per_pair": [float(r.wall_time_s) for r in results], "cell_seconds": cell_seconds}}
