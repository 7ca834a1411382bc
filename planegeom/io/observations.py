"""Plane observations of view pairs without ground truth: ``ObservedPair`` and its npz file format.

For one's own data: two views' detected planes (normals and offsets in each camera's OpenCV frame,
optionally with masks and appearance embeddings), the intrinsics K, and whatever else one has:
images, candidate matches (with scores), an initial pose, and, when known, the ground-truth pose and
correspondences. ``ObservedPair.problem()`` turns a pair into the ``PairProblem`` refiners read.

File format ``planegeom-observations/1`` (``save_observations`` / ``load_observations``): one npz
archive of plain arrays, read with ``allow_pickle=False``, written atomically with the same bytes for
the same pairs. N pairs; per-plane rows of all pairs are concatenated and split by per-pair counts:

=================================  ==========  ==================================================
key                                shape       content
=================================  ==========  ==================================================
``format``, ``meta``, ``names``    uint8       JSON text: the format string, a free JSON object,
                                               the N pair names
``K``                              (N, 3, 3)   intrinsics of both views of each pair
``planes{v}_count``                (N,)        planes of view v (1 or 2) per pair
``planes{v}_normals``              (P, 3)      unit normals, pointing from the camera to the plane
``planes{v}_offsets``              (P,)        offsets d > 0 (metres): the plane is n . X = d
``masks{v}_shape``                 (N, 2)      (H, W) of view v's masks, (0, 0) for none
``masks{v}``, ``masks{v}_offsets`` bytes, N+1  per pair, ``np.packbits`` of its (M, H, W) masks,
                                               flattened; pair i spans offsets[i]:offsets[i+1]
``embeddings{v}_dim``              (N,)        embedding length D of view v, 0 for none
``embeddings{v}``                  (E,)        per pair, its (M, D) embeddings flattened
``images``, ``image_offsets``      bytes, 2N+1 PNG files of view 1 and view 2 of each pair (RGB or
                                               grey); an empty span is no image
``matches_given``                  (N,)        whether the pair has candidate matches
``matches_count``, ``matches``     (N,), (S,2) candidate correspondences (view-1 plane, view-2 plane)
``match_scores_given``,            (N,), (S,)  matcher confidences in [0, 1] of the candidates
``match_scores``
``initial_given``, ``initial_R``,  (N,), (N,3,3), (N,3)  an initial ``cam2_from_cam1`` (identity rows
``initial_t``                                  where not given)
``gt_pose_given``, ``gt_R``,       (N,), (N,3,3), (N,3)  the ground-truth ``cam2_from_cam1``
``gt_t``
``gt_matches_given``,              (N,), (N,), (T,2)  ground-truth correspondences among the planes
``gt_matches_count``, ``gt_matches``
=================================  ==========  ==================================================

Loading validates every field and raises ValueError naming the file, the pair and the field.

Convention: OpenCV camera frames (x right, y down, z forward), metres, planes ``n . X = d`` with
d > 0, poses ``cam2_from_cam1`` (``X2 = R X1 + t``).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..planes import PlaneSet
from ..pose import Pose
from ..problem import PairProblem
from .files import json_array, json_from_array, read_npz, write_npz

__all__ = ["FORMAT", "PairTruth", "ObservedPair", "save_observations", "load_observations"]

FORMAT = "planegeom-observations/1"


def _index_pairs(m, name: str, n1: int, n2: int) -> np.ndarray:
    """(K, 2) int64 plane index pairs within (n1, n2), each plane at most once per column."""
    m = np.asarray(m)
    if m.size == 0:
        return np.zeros((0, 2), np.int64)
    if m.dtype.kind not in "iu" or m.ndim != 2 or m.shape[1] != 2:
        raise ValueError(f"{name}: expected an integer array (K, 2), got {m.dtype} {m.shape}")
    for col, count in ((0, n1), (1, n2)):
        if m[:, col].min() < 0 or m[:, col].max() >= count:
            raise ValueError(f"{name}: column {col} indexes planes{col + 1} ({count} planes) out of range")
    out = np.array(m, dtype=np.int64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class PairTruth:
    """Ground truth of a pair, when known: pose ``cam2_from_cam1``; matches (K, 2) the true
    correspondences among the pair's planes, or None when unknown."""

    pose: Pose
    matches: np.ndarray | None = None

    def __post_init__(self):
        if not isinstance(self.pose, Pose) or self.pose.shape != ():
            raise ValueError("pose: expected an unbatched Pose")


@dataclass(frozen=True, eq=False)
class ObservedPair:
    """One view pair as observed: planes1, planes2 (unbatched ``PlaneSet``s, masks and embeddings
    optional); K (3, 3) intrinsics of both views; matches: (M, 2) candidate correspondences or None
    (none proposed yet); match_scores: (M,) in [0, 1] or None; initial: ``cam2_from_cam1`` or None;
    image1, image2: uint8 (H, W) or (H, W, 3) RGB or None; truth: a ``PairTruth`` or None; name: a label."""

    planes1: PlaneSet
    planes2: PlaneSet
    K: np.ndarray
    matches: np.ndarray | None = None
    match_scores: np.ndarray | None = None
    initial: Pose | None = None
    image1: np.ndarray | None = None
    image2: np.ndarray | None = None
    truth: PairTruth | None = None
    name: str = ""

    def __post_init__(self):
        if self.match_scores is not None and self.matches is None:
            raise ValueError("match_scores: given without matches")
        if self.initial is not None and (not isinstance(self.initial, Pose) or self.initial.shape != ()):
            raise ValueError("initial: expected an unbatched Pose or None")
        if self.truth is not None and not isinstance(self.truth, PairTruth):
            raise ValueError(f"truth: expected a PairTruth or None, got {type(self.truth).__name__}")
        if not isinstance(self.name, str):
            raise ValueError(f"name: expected a string, got {type(self.name).__name__}")
        # The problem's own checks cover planes, matches, scores, K and images.
        probe = self._problem(self.initial if self.initial is not None else Pose.identity())
        object.__setattr__(self, "K", probe.K)
        if self.matches is not None:
            object.__setattr__(self, "matches", probe.matches)
            object.__setattr__(self, "match_scores", probe.match_scores)
        if self.truth is not None and self.truth.matches is not None:
            gm = _index_pairs(self.truth.matches, "truth.matches", len(self.planes1), len(self.planes2))
            object.__setattr__(self, "truth", PairTruth(self.truth.pose, gm))

    def _problem(self, initial: Pose) -> PairProblem:
        matches = np.zeros((0, 2), np.int64) if self.matches is None else self.matches
        return PairProblem(self.planes1, self.planes2, matches, initial, self.K, image1=self.image1,
                           image2=self.image2, match_scores=self.match_scores)

    def problem(self, initial: Pose | None = None) -> PairProblem:
        """The ``PairProblem`` of this pair: its candidate matches (none when it has none) and its
        initial pose, or ``initial`` when given (required when the pair has none)."""
        if initial is None:
            initial = self.initial
        if initial is None:
            raise ValueError(f"initial: pair {self.name or '(unnamed)'} has no initial pose; pass one "
                             "(e.g. planegeom.rgbd.initial_pose for RGB-D pairs, or Pose.identity())")
        return self._problem(initial)


def _concat(parts: list[np.ndarray], width: tuple[int, ...], dtype) -> np.ndarray:
    return np.concatenate([np.asarray(p, dtype).reshape((-1,) + width) for p in parts]) if parts else np.zeros((0,) + width, dtype)


def _blobs(blobs: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.cumsum([0] + [len(b) for b in blobs]).astype(np.int64)
    data = np.frombuffer(b"".join(blobs), dtype=np.uint8).copy()
    return data, offsets


def _png(image: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", image if image.ndim == 2 else image[..., ::-1])
    if not ok:  # pragma: no cover - OpenCV encodes every uint8 image
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def save_observations(path, pairs: Sequence[ObservedPair], meta: dict | None = None) -> None:
    """Write ``pairs`` (``ObservedPair``s) and the JSON-serialisable ``meta`` to ``path`` (format above)."""
    pairs = list(pairs)
    if not pairs:
        raise ValueError("pairs: expected at least one ObservedPair")
    for i, p in enumerate(pairs):
        if not isinstance(p, ObservedPair):
            raise ValueError(f"pairs: item {i} is a {type(p).__name__}, not an ObservedPair")
    a: dict[str, np.ndarray] = {"format": json_array(FORMAT), "meta": json_array(meta or {}),
                                "names": json_array([p.name for p in pairs]), "K": np.stack([p.K for p in pairs])}
    for v in (1, 2):
        sets = [getattr(p, f"planes{v}") for p in pairs]
        a[f"planes{v}_count"] = np.array([len(s) for s in sets], np.int64)
        a[f"planes{v}_normals"] = _concat([s.normals for s in sets], (3,), np.float64)
        a[f"planes{v}_offsets"] = _concat([s.offsets for s in sets], (), np.float64)
        a[f"masks{v}_shape"] = np.array([(0, 0) if s.masks is None else s.masks.shape[1:] for s in sets], np.int64)
        a[f"masks{v}"], a[f"masks{v}_offsets"] = _blobs(
            [b"" if s.masks is None else np.packbits(s.masks.ravel()).tobytes() for s in sets])
        a[f"embeddings{v}_dim"] = np.array([0 if s.embeddings is None else s.embeddings.shape[1] for s in sets], np.int64)
        a[f"embeddings{v}"] = _concat([s.embeddings.ravel() for s in sets if s.embeddings is not None], (), np.float64)
    a["images"], a["image_offsets"] = _blobs([b"" if img is None else _png(img)
                                              for p in pairs for img in (p.image1, p.image2)])
    given = [p.matches is not None for p in pairs]
    a["matches_given"] = np.array(given)
    a["matches_count"] = np.array([0 if p.matches is None else len(p.matches) for p in pairs], np.int64)
    a["matches"] = _concat([p.matches for p in pairs if p.matches is not None], (2,), np.int64)
    a["match_scores_given"] = np.array([p.match_scores is not None for p in pairs])
    a["match_scores"] = _concat([p.match_scores for p in pairs if p.match_scores is not None], (), np.float64)
    for key, get in (("initial", lambda p: p.initial), ("gt", lambda p: None if p.truth is None else p.truth.pose)):
        poses = [get(p) for p in pairs]
        a[f"{key}_given" if key == "initial" else "gt_pose_given"] = np.array([q is not None for q in poses])
        a[f"{key}_R"] = np.stack([np.eye(3) if q is None else q.R for q in poses])
        a[f"{key}_t"] = np.stack([np.zeros(3) if q is None else q.t for q in poses])
    gms = [None if p.truth is None else p.truth.matches for p in pairs]
    a["gt_matches_given"] = np.array([m is not None for m in gms])
    a["gt_matches_count"] = np.array([0 if m is None else len(m) for m in gms], np.int64)
    a["gt_matches"] = _concat([m for m in gms if m is not None], (2,), np.int64)
    write_npz(path, a)


class _Reader:
    """Field access with errors naming the file, the pair and the field."""

    def __init__(self, arrays: dict, path: str):
        self.a, self.path = arrays, path

    def fail(self, msg: str, pair: int | None = None, name: str = ""):
        where = f"{self.path}: " + (f"pair {pair}{f' ({name})' if name else ''}: " if pair is not None else "")
        raise ValueError(where + msg)

    def get(self, key: str, kind: str, shape: tuple) -> np.ndarray:
        """Array ``key`` of dtype kind ``kind`` ('f', 'i', 'b', 'u8') and shape ``shape`` (-1: any length)."""
        if key not in self.a:
            self.fail(f"field {key!r} is missing")
        arr = self.a[key]
        ok_kind = {"f": arr.dtype.kind == "f", "i": arr.dtype.kind in "iu", "b": arr.dtype == np.bool_,
                   "u8": arr.dtype == np.uint8}[kind]
        if not ok_kind or arr.ndim != len(shape) or any(s not in (-1, d) for s, d in zip(shape, arr.shape)):
            want = "(" + ", ".join("any" if s == -1 else str(s) for s in shape) + ")"
            self.fail(f"field {key!r}: expected {kind} of shape {want}, got {arr.dtype} {arr.shape}")
        if kind == "f" and not np.all(np.isfinite(arr)):
            self.fail(f"field {key!r} contains NaN or infinite values")
        return arr

    def spans(self, key: str, counts: np.ndarray) -> np.ndarray:
        if np.any(counts < 0):
            self.fail(f"field {key!r}: negative counts")
        return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


def _split_rows(r: _Reader, key: str, width: tuple, kind: str, counts: np.ndarray) -> list[np.ndarray]:
    starts = r.spans(key, counts)
    arr = r.get(key, kind, (-1,) + width)
    if len(arr) != starts[-1]:
        r.fail(f"field {key!r}: {len(arr)} rows, but the counts add up to {starts[-1]}")
    return [arr[starts[i]:starts[i + 1]] for i in range(len(counts))]


def load_observations(path) -> list[ObservedPair]:
    """Read a ``planegeom-observations/1`` file (``save_observations``) as a list of ``ObservedPair``s."""
    path = os.fspath(path)
    r = _Reader(read_npz(path, "planegeom observation file"), path)
    fmt = json_from_array(r.get("format", "u8", (-1,)), "format", path)
    if fmt != FORMAT:
        r.fail(f"format {fmt!r}, expected {FORMAT!r}")
    names = json_from_array(r.get("names", "u8", (-1,)), "names", path)
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        r.fail("field 'names': expected a JSON list of strings")
    N = len(names)
    K = r.get("K", "f", (N, 3, 3))
    views = {}
    for v in (1, 2):
        counts = r.get(f"planes{v}_count", "i", (N,))
        normals = _split_rows(r, f"planes{v}_normals", (3,), "f", counts)
        offsets = _split_rows(r, f"planes{v}_offsets", (), "f", counts)
        mshape = r.get(f"masks{v}_shape", "i", (N, 2))
        mbytes, moff = r.get(f"masks{v}", "u8", (-1,)), r.get(f"masks{v}_offsets", "i", (N + 1,))
        dims = r.get(f"embeddings{v}_dim", "i", (N,))
        emb = _split_rows(r, f"embeddings{v}", (), "f", np.where(dims > 0, counts * dims, 0))
        views[v] = (counts, normals, offsets, mshape, mbytes, moff, dims, emb)
    images, ioff = r.get("images", "u8", (-1,)), r.get("image_offsets", "i", (2 * N + 1,))
    mg = r.get("matches_given", "b", (N,))
    matches = _split_rows(r, "matches", (2,), "i", r.get("matches_count", "i", (N,)))
    sg = r.get("match_scores_given", "b", (N,))
    scores = _split_rows(r, "match_scores", (), "f", np.where(sg, [len(m) for m in matches], 0))
    ig, iR, it = r.get("initial_given", "b", (N,)), r.get("initial_R", "f", (N, 3, 3)), r.get("initial_t", "f", (N, 3))
    gg, gR, gt = r.get("gt_pose_given", "b", (N,)), r.get("gt_R", "f", (N, 3, 3)), r.get("gt_t", "f", (N, 3))
    gmg = r.get("gt_matches_given", "b", (N,))
    gms = _split_rows(r, "gt_matches", (2,), "i", r.get("gt_matches_count", "i", (N,)))
    out = []
    for i in range(N):
        field = "planes"
        try:
            sets = []
            for v in (1, 2):
                counts, normals, offsets, mshape, mbytes, moff, dims, emb = views[v]
                field = f"masks{v}"
                masks = None
                if mshape[i].any():
                    H, W = (int(x) for x in mshape[i])
                    blob = mbytes[moff[i]:moff[i + 1]]
                    bits = int(counts[i]) * H * W
                    if H <= 0 or W <= 0 or len(blob) != (bits + 7) // 8:
                        raise ValueError(f"{len(blob)} bytes do not hold {counts[i]} masks of {H} x {W}")
                    masks = np.unpackbits(blob, count=bits).astype(bool).reshape(int(counts[i]), H, W)
                field = f"planes{v}"
                embeddings = emb[i].reshape(int(counts[i]), int(dims[i])) if dims[i] > 0 else None
                sets.append(PlaneSet(normals[i], offsets[i], masks=masks, embeddings=embeddings))
            field = "images"
            imgs = [_decode_png(images[ioff[k]:ioff[k + 1]]) for k in (2 * i, 2 * i + 1)]
            field = "initial"
            initial = Pose(iR[i], it[i]) if ig[i] else None
            field = "gt"
            truth = PairTruth(Pose(gR[i], gt[i]), gms[i] if gmg[i] else None) if gg[i] else None
            if gmg[i] and not gg[i]:
                raise ValueError("ground-truth matches without a ground-truth pose")
            field = "matches"
            out.append(ObservedPair(sets[0], sets[1], K[i], matches[i] if mg[i] else None,
                                    scores[i] if sg[i] else None, initial, imgs[0], imgs[1], truth, names[i]))
        except ValueError as e:
            r.fail(f"{field}: {e}", i, names[i])
    return out


def _decode_png(blob: np.ndarray) -> np.ndarray | None:
    if len(blob) == 0:
        return None
    import cv2

    img = cv2.imdecode(blob, cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint8 or img.ndim not in (2, 3):
        raise ValueError("not a decodable 8-bit PNG")
    if img.ndim == 3:
        if img.shape[2] == 4:
            raise ValueError("PNG with an alpha channel; expected RGB or grey")
        img = np.ascontiguousarray(img[..., ::-1])
    return img
