"""Pose errors and the paper's summary table (research/nopesac_official.md section 6.1).

* rotation error: the geodesic angle between predicted and true rotation in degrees, equal to the
  paper's ``2 acos(|<q_pred, q_gt>|)`` (sign-invariant);
* translation error: ``||t_pred - t_gt||`` in metres, no scale alignment;
* summary: median, mean and the share of pairs at or under 1 / 0.5 / 0.2 m and 30 / 15 / 10 degrees,
  translation and rotation counted separately (the columns of ``tab:cam_pose``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

import numpy as np
from scipy.spatial.transform import Rotation

from . import validate

__all__ = [
    "rotation_error_deg",
    "quaternion_error_deg",
    "translation_error_m",
    "PoseSummary",
    "pose_summary",
    "format_pose_table",
    "TRANS_THRESHOLDS_M",
    "ROT_THRESHOLDS_DEG",
]

TRANS_THRESHOLDS_M = (1.0, 0.5, 0.2)
ROT_THRESHOLDS_DEG = (30.0, 15.0, 10.0)


def rotation_error_deg(R_pred, R_gt) -> np.ndarray:
    """Geodesic angle between rotations R_pred and R_gt (..., 3, 3), in degrees, in [0, 180]."""
    R_pred = validate.rotations(R_pred, "R_pred")
    R_gt = validate.rotations(R_gt, "R_gt")
    shape = validate.lead_shape(R_pred=(R_pred, 2), R_gt=(R_gt, 2))
    rel = np.swapaxes(np.broadcast_to(R_gt, shape + (3, 3)), -1, -2) @ np.broadcast_to(R_pred, shape + (3, 3))
    flat = rel.reshape(-1, 3, 3)
    if flat.shape[0] == 0:
        return np.zeros(shape)
    # scipy's magnitude is computed from the quaternion (2 atan2(|v|, |w|)), accurate near 0 and 180.
    return np.degrees(Rotation.from_matrix(flat).magnitude()).reshape(shape)


def quaternion_error_deg(q_pred, q_gt) -> np.ndarray:
    """The paper's formula ``2 acos(clip(|<q_pred, q_gt>|, -1, 1))`` in degrees.

    q_pred, q_gt: (..., 4) unit quaternions (w, x, y, z); either sign.
    """
    q_pred = validate.as_float(q_pred, "q_pred", trailing=(4,))
    q_gt = validate.as_float(q_gt, "q_gt", trailing=(4,))
    for name, q in (("q_pred", q_pred), ("q_gt", q_gt)):
        if np.any(np.abs(np.linalg.norm(q, axis=-1) - 1.0) > validate.QUAT_TOL):
            raise ValueError(f"{name}: expected unit quaternions (w, x, y, z)")
    validate.lead_shape(q_pred=(q_pred, 1), q_gt=(q_gt, 1))
    dot = np.abs(np.sum(q_pred * q_gt, axis=-1))
    return np.degrees(2.0 * np.arccos(np.clip(dot, -1.0, 1.0)))


def translation_error_m(t_pred, t_gt) -> np.ndarray:
    """Euclidean distance between translations t_pred and t_gt (..., 3), in metres."""
    t_pred = validate.as_float(t_pred, "t_pred", trailing=(3,))
    t_gt = validate.as_float(t_gt, "t_gt", trailing=(3,))
    validate.lead_shape(t_pred=(t_pred, 1), t_gt=(t_gt, 1))
    return np.linalg.norm(t_pred - t_gt, axis=-1)


@dataclass(frozen=True)
class PoseSummary:
    """The paper's pose columns; field names are the column keys of ``shared/paper/tables.json``.

    Medians and means in metres / degrees, shares in percent (0..100); ``count`` is the number of pairs.
    """

    trans_median_m: float
    trans_mean_m: float
    trans_le_1m_pct: float
    trans_le_0_5m_pct: float
    trans_le_0_2m_pct: float
    rot_median_deg: float
    rot_mean_deg: float
    rot_le_30deg_pct: float
    rot_le_15deg_pct: float
    rot_le_10deg_pct: float
    count: int

    _JSON_KEYS = {"trans_le_0_5m_pct": "trans_le_0.5m_pct", "trans_le_0_2m_pct": "trans_le_0.2m_pct"}

    def as_dict(self) -> dict:
        """The summary keyed exactly as ``tables.json`` (``trans_le_0.5m_pct`` etc.), plus ``count``."""
        return {self._JSON_KEYS.get(k, k): v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, row: dict, count: int = 0) -> "PoseSummary":
        """A summary from a ``tables.json`` row (missing values become NaN), for printing beside ours."""
        inverse = {v: k for k, v in cls._JSON_KEYS.items()}
        values = {inverse.get(k, k): v for k, v in row.items()}
        kw = {}
        for f in fields(cls):
            if f.name == "count":
                kw["count"] = int(values.get("count", count))
            else:
                v = values.get(f.name)
                kw[f.name] = float("nan") if v is None else float(v)
        return cls(**kw)


def pose_summary(rot_err_deg, trans_err_m) -> PoseSummary:
    """Summarise per-pair errors: rot_err_deg (N,) degrees and trans_err_m (N,) metres, N >= 1.

    Shares count errors at or under each threshold (the paper's "<=" columns).
    """
    r = validate.as_float(rot_err_deg, "rot_err_deg").reshape(-1)
    t = validate.as_float(trans_err_m, "trans_err_m").reshape(-1)
    if r.size == 0:
        raise ValueError("rot_err_deg: empty set of errors")
    if r.size != t.size:
        raise ValueError(f"rot_err_deg and trans_err_m: different numbers of pairs, {r.size} vs {t.size}")
    if np.any(r < 0) or np.any(t < 0):
        raise ValueError("rot_err_deg, trans_err_m: errors must be non-negative")
    share = lambda x, thr: float(100.0 * np.mean(x <= thr))
    return PoseSummary(
        float(np.median(t)), float(np.mean(t)), *(share(t, x) for x in TRANS_THRESHOLDS_M),
        float(np.median(r)), float(np.mean(r)), *(share(r, x) for x in ROT_THRESHOLDS_DEG),
        int(r.size),
    )


def _cell(value: float, pct: bool) -> str:
    if value != value:  # NaN: a column the source does not report
        return "-"
    return f"{value:.1f}%" if pct else f"{value:.2f}"


def format_pose_table(rows, *, title: str | None = None, extra_columns: dict | None = None) -> str:
    """Text table in the layout of the paper's ``tab:cam_pose``.

    rows: a mapping or a sequence of (method name, PoseSummary); extra_columns: optional
    {column title: {method name: text}} appended on the right (e.g. time per pair).
    """
    items = list(rows.items()) if isinstance(rows, dict) else list(rows)
    if not items:
        raise ValueError("rows: nothing to print")
    for name, s in items:
        if not isinstance(s, PoseSummary):
            raise ValueError(f"rows: the entry {name!r} is not a PoseSummary")
    extra = extra_columns or {}
    head = ["Method", "Med.", "Mean", "(<=1m)", "(<=0.5m)", "(<=0.2m)", "Med.", "Mean", "(<=30°)", "(<=15°)", "(<=10°)"]
    head += list(extra)
    body = []
    for name, s in items:
        cells = [name, _cell(s.trans_median_m, False), _cell(s.trans_mean_m, False),
                 _cell(s.trans_le_1m_pct, True), _cell(s.trans_le_0_5m_pct, True), _cell(s.trans_le_0_2m_pct, True),
                 _cell(s.rot_median_deg, False), _cell(s.rot_mean_deg, False),
                 _cell(s.rot_le_30deg_pct, True), _cell(s.rot_le_15deg_pct, True), _cell(s.rot_le_10deg_pct, True)]
        cells += [str(col.get(name, "-")) for col in extra.values()]
        body.append(cells)
    widths = [max(len(r[i]) for r in [head] + body) for i in range(len(head))]
    fmt = lambda r: " | ".join([r[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(r[1:], widths[1:])])
    t_width = sum(widths[1:6]) + 3 * 4
    r_width = sum(widths[6:11]) + 3 * 4
    group = " | ".join([" " * widths[0], "Translation".center(t_width), "Rotation".center(r_width)]
                       + [" " * w for w in widths[11:]])
    rule = "-" * len(fmt(head))
    lines = ([title, rule] if title else [rule]) + [group.rstrip(), fmt(head), rule] + [fmt(r) for r in body] + [rule]
    return "\n".join(lines)
