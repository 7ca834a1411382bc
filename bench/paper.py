"""The paper's numeric tables (NOPE-SAC, TPAMI 2023), shipped with the package: ``bench/data/paper_tables.json``.

Every table of the paper keyed by its LaTeX label without the ``tab:`` prefix (``cam_pose``,
``plane_noise_ab``, ...): a caption, the column keys, and rows per dataset section ("Matterport3D",
"ScanNet"). The numbers are the paper's figures, on real data; ours are printed beside them.
"""

from __future__ import annotations

import json
from functools import lru_cache
from importlib import resources

import planegeom as pg

__all__ = ["paper_tables", "paper_pose_rows", "POSE_COLUMNS", "SECTIONS"]

#: The columns of a pose table, in the order of ``planegeom.PoseSummary``'s fields.
POSE_COLUMNS = ("trans_median_m", "trans_mean_m", "trans_le_1m_pct", "trans_le_0.5m_pct", "trans_le_0.2m_pct",
                "rot_median_deg", "rot_mean_deg", "rot_le_30deg_pct", "rot_le_15deg_pct", "rot_le_10deg_pct")
#: Family -> the paper's section name.
SECTIONS = {"mp3d": "Matterport3D", "scannet": "ScanNet"}


@lru_cache(maxsize=1)
def paper_tables() -> dict:
    """label -> table (see the module docstring)."""
    text = resources.files("bench").joinpath("data/paper_tables.json").read_text(encoding="utf-8")
    return json.loads(text)["tables"]


def paper_pose_rows(table: str = "cam_pose", family: str = "mp3d") -> dict[str, pg.PoseSummary]:
    """The rows of a pose table of the paper for a family, as ``PoseSummary``s (NaN where the paper has
    no number; n = 0)."""
    if family not in SECTIONS:
        raise ValueError(f"family: expected one of {sorted(SECTIONS)}, got {family!r}")
    tables = paper_tables()
    if table not in tables:
        raise ValueError(f"table: the paper has no table {table!r}; its tables are {sorted(tables)}")
    rows = tables[table]["sections"].get(SECTIONS[family], [])
    return {r["row"]: pg.PoseSummary(*(float("nan") if r.get(k) is None else float(r[k]) for k in POSE_COLUMNS), 0)
            for r in rows}
