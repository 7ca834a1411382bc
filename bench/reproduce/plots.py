"""The pictures of ``planegeom reproduce --plot`` (matplotlib, imported here only)."""

from __future__ import annotations

import io

import numpy as np

from planegeom.files import atomic_write

__all__ = ["bars_vs_paper", "error_cdfs"]


def _pyplot():
    try:
        import matplotlib
    except ImportError as exc:
        raise ValueError("plot: --plot needs matplotlib: pip install 'planegeom[plot]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    with atomic_write(path, name="plot") as f:
        f.write(buf.getvalue())
    return path


def bars_vs_paper(rec: dict, path: str) -> str:
    """One panel per column: for each row with both numbers, the paper's bar beside ours."""
    from .report import _short

    plt = _pyplot()
    rows = [r for r in rec["rows"] if r["paper"] and r["values"]]
    cols = [c for c in rec["columns"] if any(r["values"].get(c) is not None and r["paper"].get(c) is not None for r in rows)]
    fig, axes = plt.subplots(1, len(cols), figsize=(max(3.2 * len(cols), 6), 0.45 * len(rows) + 2.2), squeeze=False)
    for ax, c in zip(axes[0], cols):
        y = np.arange(len(rows))
        paper = [np.nan if r["paper"].get(c) is None else r["paper"][c] for r in rows]
        ours = [np.nan if r["values"].get(c) is None else r["values"][c] for r in rows]
        ax.barh(y + 0.2, paper, height=0.4, color="#999999", label="paper (real data)")
        ax.barh(y - 0.2, ours, height=0.4, color="#1f77b4", label="ours (synthetic)")
        ax.set_yticks(y)
        ax.set_yticklabels([f"{r['paper_row']}: {r['label']}"[:40] for r in rows] if ax is axes[0][0] else [], fontsize=7)
        ax.invert_yaxis()
        ax.set_title(_short(c), fontsize=9)
        ax.tick_params(axis="x", labelsize=7)
    axes[0][0].legend(fontsize=7, loc="lower right")
    fig.suptitle(f"tab:{rec['table']} ({rec['family']}): ours beside the paper's", fontsize=10)
    out = _save(fig, path)
    plt.close(fig)
    return out


def error_cdfs(rec: dict, path: str) -> str:
    """Rotation and translation error CDFs of every row with per-pair errors."""
    plt = _pyplot()
    rows = [r for r in rec["rows"] if r["per_pair"]]
    fig, (ax_r, ax_t) = plt.subplots(1, 2, figsize=(11, 4.2))
    for r in rows:
        label = f"{r['label']} on {r['set']}"[:48]
        for ax, key in ((ax_r, "rot_err_deg"), (ax_t, "trans_err_m")):
            x = np.sort(np.asarray(r["per_pair"][key]))
            ax.step(x, np.arange(1, x.size + 1) / x.size, where="post", label=label, lw=1.1)
    ax_r.set_xlim(0, 30)
    ax_r.set_xlabel("rotation error (°)")
    ax_t.set_xlim(0, 2)
    ax_t.set_xlabel("translation error (m)")
    for ax in (ax_r, ax_t):
        ax.set_ylabel("share of pairs")
        ax.grid(alpha=0.3)
    ax_t.legend(fontsize=6, loc="lower right")
    fig.suptitle(f"tab:{rec['table']} ({rec['family']}): error CDFs", fontsize=10)
    out = _save(fig, path)
    plt.close(fig)
    return out
