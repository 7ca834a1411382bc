"""What each of the paper's tables is reproduced with: for every paper row, the synthetic set and the
refiner (or matcher, or measurement) that stand for it, the rows we add beyond the paper, and, for a
row or table that synthetic data cannot reproduce, the reason.

A set is a named preset with optional knob changes (``SetSpec``); the family (``mp3d`` or ``scannet``)
picks the presets (``{family}-realistic`` ...), the paper's section and the weights of the learned
refiners. Nothing here was tuned on the paper's numbers: the presets are those of the benchmark and
the refiners keep their defaults.
"""

from __future__ import annotations

from dataclasses import dataclass, field

__all__ = ["SetSpec", "Row", "Protocol", "protocol", "TABLES", "NOT_REPRODUCED", "POSE_TABLES"]


@dataclass(frozen=True)
class SetSpec:
    """A synthetic set: ``preset`` (a ``planegeom.synth.PRESETS`` name) with ``changes`` applied
    (``(field, value)`` pairs of ``SyntheticPreset.replace``; observation-model objects are built by
    ``bench.reproduce.engine``), and 640 x 480 images when ``rgb``."""

    preset: str
    changes: tuple = ()
    rgb: bool = False

    @property
    def label(self) -> str:
        extra = ", ".join(f"{k}={v}" for k, v in self.changes)
        return self.preset + (f" [{extra}]" if extra else "") + (" + RGB" if self.rgb else "")


@dataclass(frozen=True)
class Row:
    """One line of a reproduced table: ``paper_row`` (the paper's row label, or None for a row beyond
    the paper), the ``method`` (a refiner name, or a measurement: "matcher:<name>", "params:<refiner>")
    with ``options``, run on ``data``; ``reason`` instead of a run when it cannot be reproduced."""

    paper_row: str | None
    method: str | None
    data: SetSpec | None = None
    options: tuple = ()
    label: str | None = None
    reason: str | None = None

    @property
    def name(self) -> str:
        return self.label or self.method or "-"


@dataclass(frozen=True)
class Protocol:
    """A table's reproduction: its ``rows``, the measure ("pose", "matching", "size" or "ap"), a note
    on how the synthetic protocol differs from the paper's, and ``reason`` when none of it runs."""

    table: str
    measure: str
    rows: tuple[Row, ...] = ()
    note: str = ""
    reason: str | None = None
    columns: tuple[str, ...] | None = field(default=None)


#: Refiners added beyond the paper's rows where a table compares pose refiners.
EXTRA_POSE = ("closed-form", "ransac-3pl", "oneplane-soft", "nume-ref-2", "plane-map")

_NOISE = (("(0.1m, 5°)", "0.1m-5deg"), ("(0.2m, 10°)", "0.2m-10deg"), ("(0.3m, 15°)", "0.3m-15deg"))
_FUSIONS = (("Avg", "avg"), ("Min-Cost", "mincost"), ("Max-Score", "maxscore"), ("Soft", "soft"))
_NOT_PLANEFORMERS = "PlaneFormers is not reimplemented here (its transformer needs its own trained weights)"
_NOT_KEYPOINT_NETS = "SuperGlue and LoFTR are learned keypoint matchers not reimplemented here (sift-5pt is the nearest row)"
_NOT_TR = ("the -TR rows use the PlaneTR plane detector on real images; the synthetic detections stand for every "
           "detector alike")


def _plane_noise_ab(f: str) -> Protocol:
    rows = [Row("Initial Pose", "initial", SetSpec(f"{f}-like")),
            Row("w/ GT", "nopesac-soft", SetSpec(f"{f}-like"))]
    rows += [Row(None, m, SetSpec(f"{f}-like"), label=f"{m} (w/ GT)") for m in EXTRA_POSE]
    for paper, level in _NOISE:
        rows.append(Row(paper, "nopesac-soft", SetSpec(f"{f}-noise-{level}")))
        rows += [Row(None, m, SetSpec(f"{f}-noise-{level}"), label=f"{m} {paper}") for m in EXTRA_POSE]
    return Protocol("plane_noise_ab", "pose", tuple(rows),
                    note="GT correspondences (oracle matches among exact detections) with the paper's Gaussian plane "
                         "noise on both views; NOPE-SAC is the learned Soft head trained on the synthetic streams")


def _outlier_ab(f: str, paper_rows) -> Protocol:
    rows = []
    for r in paper_rows:
        p = r["matching_precision_pct"] / 100.0
        rows.append(Row(r["row"], "nopesac-soft",
                        SetSpec(f"{f}-realistic", (("matcher", f"corrupted(precision={p:.3f}, recall=0.5)"),)),
                        label=f"nopesac-soft, matches corrupted to P = {100 * p:.1f} %"))
        rows.append(Row(r["row"], "nopesac-soft",
                        SetSpec(f"{f}-realistic", (("matcher", f"sinkhorn(threshold={r['threshold']})"),)),
                        label=f"nopesac-soft, Sinkhorn at threshold {r['threshold']}"))
    return Protocol("outlier_ab", "pose", tuple(rows),
                    note="two ways to set the matching precision: the true matches corrupted to the paper's P (recall "
                         "0.5), and the analytic Sinkhorn matcher at the paper's score thresholds (its P measured "
                         "here; its scores are not the learned matcher's, so equal thresholds give other P)")


def _cam_pose_ab(f: str) -> Protocol:
    rows = [Row("Initial Pose", "initial", SetSpec(f"{f}-realistic"))]
    for paper, suffix in _FUSIONS:
        rows.append(Row(paper, f"nopesac-{suffix}", SetSpec(f"{f}-realistic")))
        rows.append(Row(None, f"oneplane-{suffix}", SetSpec(f"{f}-realistic"), label=f"oneplane-{suffix} (analytic {paper})"))
    return Protocol("cam_pose_ab", "pose", tuple(rows),
                    note="detected planes with noise, misses and spurious planes, Sinkhorn matches at about 50 % "
                         "precision; learned fusions beside the analytic ones")


def _cam_aim_warp_ab(f: str) -> Protocol:
    data = SetSpec(f"{f}-realistic")
    rows = (Row(None, "initial", data, label="initial (the given start pose)"),
            Row("AIM", "nopesac-nowarp", data, label="nopesac-nowarp (AIM, no plane warping)"),
            Row("Warp Plane", "nopesac-noaim", data, label="nopesac-noaim (plane warping, no AIM)"),
            Row("AIM + Warp Plane", "nopesac-soft", data, label="nopesac-soft (AIM and plane warping)"))
    return Protocol("cam_AIM_warpPlane_ab", "pose", rows,
                    note="three small heads trained alike on the synthetic streams, Soft fusion; without warping G "
                         "reads the local planes (the official switch), but without the AIM the paper embeds the "
                         "initial pose with the features of its image-based RIM, which does not exist here, so the "
                         "head gets a learned linear embedding of the initial pose in place of the AIM's deep "
                         "encoder and its reconstruction")


def _traditional(f: str) -> Protocol:
    data = SetSpec(f"{f}-realistic", rgb=True)
    rows = (Row("Initial Pose", "initial", data), Row("Nume-Ref-I", "nume-ref-1", data),
            Row("Nume-Ref-II", "nume-ref-2", data), Row("Homo-Ref", "homo-ref", data),
            Row("PlaneFormers-TR", None, reason=_NOT_PLANEFORMERS), Row("NOPE-SAC (ours)", "nopesac-soft", data))
    return Protocol("cam_pose_ab_traditional", "pose", rows,
                    note="the realistic preset with 640 x 480 images (SIFT on the synthetic textures)")


def _cam_pose(f: str) -> Protocol:
    data = SetSpec(f"{f}-realistic", rgb=True)
    rows = [Row("SuperGlue", "sift-5pt", data, label="sift-5pt (SIFT + 5-point) for SuperGlue"),
            Row("LoFTR", None, reason=_NOT_KEYPOINT_NETS),
            Row("SparsePlanes", "sparseplanes", data), Row("PlaneFormers", None, reason=_NOT_PLANEFORMERS),
            Row("SparsePlanes-TR", None, reason=_NOT_TR), Row("PlaneFormers-TR", None, reason=_NOT_PLANEFORMERS),
            Row("NOPE-SAC-Cls (ours)", "nopesac-cls", data), Row("NOPE-SAC-Reg (ours)", "nopesac-soft", data)]
    rows += [Row(None, m, data) for m in ("initial", "nume-ref-1", "homo-ref", "sparseplanes-discrete",
                                          "nopesac-pi") + EXTRA_POSE]
    return Protocol("cam_pose", "pose", tuple(rows),
                    note="every method on the realistic preset with images; SparsePlanes' slow continuous optimiser "
                         "runs on the first --slow-pairs pairs")


def _cam_pose_detail(f: str) -> Protocol:
    data = SetSpec(f"{f}-realistic", rgb=True)
    rows = (Row("Cls. Top-1", "template-top1", data, label="template-top1 (the classifier's top-1 template)"),
            Row("SparsePlanes-TR w/o Con.", "sparseplanes-discrete", data),
            Row("SparsePlanes-TR", "sparseplanes", data), Row("NOPE-SAC-Cls", "nopesac-cls", data))
    return Protocol("cam_pose_detail", "pose", rows,
                    note="SparsePlanes' stages on the synthetic detections (the -TR detector is not modelled)")


def _matching_compare(f: str) -> Protocol:
    data = SetSpec(f"{f}-realistic")
    rows = (Row("SparsePlanes-TR", "matcher:sparseplanes", data, label="SparsePlanes' Hungarian matching"),
            Row("PlaneFormers-TR", None, reason=_NOT_PLANEFORMERS),
            Row("NOPE-SAC-Cls (ours)", "matcher:learned-cls", data, label="learned matcher, top-1 template pose"),
            Row("NOPE-SAC-Reg (ours)", "matcher:learned", data, label="learned matcher, initial pose"),
            Row(None, "matcher:sinkhorn", data, label="analytic Sinkhorn (S_e + S_g) of the preset"))
    return Protocol("matching_compare", "matching", rows,
                    note="precision / recall / F of the matched planes as the paper counts them (both masks' best GT "
                         "plane at IoU >= 0.5 forming a GT correspondence)")


def _model_size(f: str) -> Protocol:
    data = SetSpec(f"{f}-realistic")
    rows = (Row("SparsePlanes", "size:sparseplanes", data, label="sparseplanes (matching and pose)"),
            Row("PlaneFormers", None, reason=_NOT_PLANEFORMERS),
            Row("NOPE-SAC (Ours)", "size:nopesac-soft", data, label="nopesac-soft (matcher and pose head)"))
    return Protocol("model_size", "size", rows,
                    note="our pose stage only: parameters of the learned heads here (the paper counts the whole "
                         "network with its plane detector) and CPU ms per pair, beside the paper's GPU seconds per "
                         "image; plane detection is not part of the toolkit")


def _threeD_plane(f: str) -> Protocol:
    data = SetSpec(f"{f}-realistic")
    rows = (Row("SuperGlue-TR", None, reason=_NOT_KEYPOINT_NETS), Row("LoFTR-TR", None, reason=_NOT_KEYPOINT_NETS),
            Row("SparsePlanes w/o Con.", "sparseplanes-discrete", data), Row("SparsePlanes", "sparseplanes", data),
            Row("PlaneFormers", None, reason=_NOT_PLANEFORMERS), Row("SparsePlanes-TR w/o Con.", None, reason=_NOT_TR),
            Row("SparsePlanes-TR", None, reason=_NOT_TR), Row("PlaneFormers-TR", None, reason=_NOT_PLANEFORMERS),
            Row("NOPE-SAC-Cls Init. (ours)", "template-top1", data), Row("NOPE-SAC-Cls Ref. (ours)", "nopesac-cls", data),
            Row("NOPE-SAC-Reg Init. (ours)", "initial", data), Row("NOPE-SAC-Reg Ref. (ours)", "nopesac-soft", data),
            Row(None, "gt", data, label="ground-truth pose (the detections' ceiling)"))
    return Protocol("3DPlane", "ap", rows,
                    note="the merged two-view scene of each method's pose and matches (planegeom.reconstruct) scored "
                         "against the GT scene; detections are the preset's, not a network's")


#: Tables beyond the pose-related ones, and why they are not reproduced on synthetic data.
NOT_REPRODUCED = {
    "MLPs": "an architecture listing, not a measurement (learned.PoseHead follows it; the parity tests check it)",
    "matching_ab": "an ablation of the learned matcher's AGNN and score terms; the analytic Sinkhorn's S_e / S_g "
                   "switches (SinkhornMatcher.use_appearance / use_geometry) cover part of it",
    "AIM_with_keypointPose": "needs SuperGlue / LoFTR poses, which are not reimplemented",
    "cam_pose_sun3d_full": "SUN3D real image pairs; there is no synthetic SUN3D family",
}

#: The pose-related tables, in the paper's order.
POSE_TABLES = ("cam_pose", "cam_pose_detail", "matching_compare", "3DPlane", "model_size", "cam_pose_ab_traditional",
               "cam_AIM_warpPlane_ab", "cam_pose_ab", "plane_noise_ab", "outlier_ab")
TABLES = POSE_TABLES + tuple(k for k in NOT_REPRODUCED if k not in POSE_TABLES)


def protocol(table: str, family: str, paper_tables: dict) -> Protocol:
    """The reproduction of ``table`` for ``family`` ("mp3d" or "scannet")."""
    builders = {"plane_noise_ab": _plane_noise_ab, "cam_pose_ab": _cam_pose_ab, "cam_AIM_warpPlane_ab": _cam_aim_warp_ab,
                "cam_pose_ab_traditional": _traditional, "cam_pose": _cam_pose, "cam_pose_detail": _cam_pose_detail,
                "matching_compare": _matching_compare, "model_size": _model_size, "3DPlane": _threeD_plane}
    if table == "outlier_ab":
        section = {"mp3d": "Matterport3D", "scannet": "ScanNet"}[family]
        return _outlier_ab(family, paper_tables["outlier_ab"]["sections"][section])
    if table in builders:
        return builders[table](family)
    if table in NOT_REPRODUCED:
        return Protocol(table, "none", reason=NOT_REPRODUCED[table])
    raise ValueError(f"table: no table {table!r}; the paper's tables are {', '.join(TABLES)}")
