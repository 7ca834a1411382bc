"""The on-disk format of synthetic pair sets (npz, versioned) and ``load_dataset``.

A file holds N view pairs. Each item has ``.problem`` (the ``PairProblem`` a refiner sees: detected
planes with masks and embeddings, candidate matches and scores, initial pose, K, template
probabilities, images when rendered) and ``.gt`` (``GroundTruth``: the pose, the true
correspondences among the detected planes, the true planes of the visible instances with their
masks, which true plane each detection came from, overlap and normal rank).

Layout (every array plain numeric, loaded with ``allow_pickle=False``): ``format`` and ``meta`` are
JSON text stored as uint8; per-pair arrays have a leading N; ragged per-pair lists (planes, matches)
are concatenated with a ``*_count`` (N,) array; masks are bit-packed per plane (``np.packbits`` of the
flattened (H, W) mask; ``mask_shape`` gives (H, W)); images are PNG bytes concatenated with
``image_offsets``.

Convention: OpenCV camera frames, metres, poses ``cam2_from_cam1``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..files import atomic_write
from ..planes import PlaneSet
from ..pose import Pose
from ..problem import PairProblem
from ..templates import TEMPLATE_SETS

__all__ = ["GroundTruth", "PairItem", "Dataset", "save_dataset", "load_dataset", "FORMAT"]

FORMAT = "planegeom-pairs/1"
_PLANE_LISTS = ("det1", "det2", "gt1", "gt2")


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """Ground truth beside a problem (never inside it).

    pose: ``cam2_from_cam1``; matches: (K, 2) the true correspondences among the problem's detected
    planes; planes1, planes2: the true planes of the instances visible in each view, with (M, H, W)
    masks; gt_matches: (K', 2) correspondences among those true planes; source1, source2: (M1,), (M2,)
    the true plane each detected plane came from (-1 for spurious detections); overlap: image overlap
    in [0, 1]; rank: rank of the true matched normals; world_from_cam1, world_from_cam2: the cameras.
    """

    pose: Pose
    matches: np.ndarray
    planes1: PlaneSet
    planes2: PlaneSet
    gt_matches: np.ndarray
    source1: np.ndarray
    source2: np.ndarray
    overlap: float
    rank: int
    world_from_cam1: Pose
    world_from_cam2: Pose

    @property
    def masks1(self) -> np.ndarray:
        return self.planes1.masks

    @property
    def masks2(self) -> np.ndarray:
        return self.planes2.masks


@dataclass(frozen=True, eq=False)
class PairItem:
    problem: PairProblem
    gt: GroundTruth


def _json_bytes(obj) -> np.ndarray:
    return np.frombuffer(json.dumps(obj, sort_keys=True).encode("utf-8"), dtype=np.uint8)


def save_dataset(path, items: Sequence[PairItem], meta: dict) -> None:
    """Write ``items`` and the JSON-serialisable ``meta`` (preset, seed, versions) to ``path`` (npz; the path
    is used as given, no suffix is appended), atomically (``planegeom.files.atomic_write``)."""
    items = list(items)
    if not items:
        raise ValueError("items: expected at least one pair")
    arrays: dict[str, np.ndarray] = {"format": _json_bytes(FORMAT), "meta": _json_bytes(meta)}
    probs = [it.problem.template_probs for it in items]
    if any(p is None for p in probs) and not all(p is None for p in probs):
        raise ValueError("items: template_probs must be given for all pairs or none")
    arrays["template_set"] = _json_bytes([it.problem.template_set for it in items])
    if probs[0] is not None:
        arrays["template_probs"] = np.stack([np.stack(p) for p in probs])
    for key, get in (("pose", lambda it: it.gt.pose), ("initial", lambda it: it.problem.initial),
                     ("world_from_cam1", lambda it: it.gt.world_from_cam1),
                     ("world_from_cam2", lambda it: it.gt.world_from_cam2)):
        arrays[key + "_R"] = np.stack([get(it).R for it in items])
        arrays[key + "_t"] = np.stack([get(it).t for it in items])
    arrays["K"] = np.stack([it.problem.K for it in items])
    mask_shape = items[0].gt.planes1.masks.shape[1:]
    arrays["mask_shape"] = np.array(mask_shape, np.int64)
    arrays["overlap"] = np.array([it.gt.overlap for it in items], float)
    arrays["rank"] = np.array([it.gt.rank for it in items], np.int64)
    lists = {"det1": lambda it: it.problem.planes1, "det2": lambda it: it.problem.planes2,
             "gt1": lambda it: it.gt.planes1, "gt2": lambda it: it.gt.planes2}
    for key, get in lists.items():
        sets = [get(it) for it in items]
        arrays[key + "_count"] = np.array([len(s) for s in sets], np.int64)
        arrays[key + "_normals"] = np.concatenate([s.normals for s in sets]).reshape(-1, 3)
        arrays[key + "_offsets"] = np.concatenate([s.offsets for s in sets])
        if any(s.masks is None for s in sets):
            raise ValueError(f"items: every plane set needs masks ({key})")
        shapes = {s.masks.shape[1:] for s in sets}
        if len(shapes) != 1 or shapes != {mask_shape}:
            raise ValueError(f"items: all masks must share one resolution, got {sorted(shapes | {mask_shape})}")
        flat = np.concatenate([s.masks.reshape(len(s), int(np.prod(mask_shape))) for s in sets])
        arrays[key + "_masks"] = np.packbits(flat, axis=1)
        if key.startswith("det"):
            if any(s.embeddings is None for s in sets):
                raise ValueError(f"items: every detected plane set needs embeddings ({key})")
            dim = sets[0].embeddings.shape[-1]
            arrays[key + "_embeddings"] = np.concatenate([s.embeddings for s in sets]).reshape(-1, dim)
    for key, get in (("matches", lambda it: it.problem.matches), ("gt_matches_det", lambda it: it.gt.matches),
                     ("gt_matches", lambda it: it.gt.gt_matches)):
        ms = [get(it) for it in items]
        arrays[key + "_count"] = np.array([len(m) for m in ms], np.int64)
        arrays[key] = np.concatenate(ms).reshape(-1, 2).astype(np.int64)
    arrays["match_scores"] = np.concatenate([
        it.problem.match_scores if it.problem.match_scores is not None else np.full(it.problem.num_matches, np.nan)
        for it in items])
    arrays["source1"] = np.concatenate([it.gt.source1 for it in items]).astype(np.int64)
    arrays["source2"] = np.concatenate([it.gt.source2 for it in items]).astype(np.int64)
    has_images = [it.problem.image1 is not None for it in items]
    if any(has_images):
        if not all(has_images) or any(it.problem.image2 is None for it in items):
            raise ValueError("items: images must be given for both views of all pairs or for none")
        import cv2

        blobs = []
        for it in items:
            for img in (it.problem.image1, it.problem.image2):
                ok, buf = cv2.imencode(".png", img if img.ndim == 2 else img[..., ::-1])
                if not ok:
                    raise RuntimeError("PNG encoding failed")
                blobs.append(buf.ravel())
        arrays["image_offsets"] = np.cumsum([0] + [len(b) for b in blobs]).astype(np.int64)
        arrays["images"] = np.concatenate(blobs)
    with atomic_write(path, "wb", name="path") as f:
        np.savez_compressed(f, **arrays)


def _json_field(arrays, key: str, where: str):
    a = arrays[key]
    if a.dtype != np.uint8 or a.ndim != 1:
        raise ValueError(f"{where}: field {key!r}: expected JSON text stored as uint8 (L,), got {a.dtype} {a.shape}")
    try:
        return json.loads(bytes(a).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{where}: field {key!r}: not JSON text ({exc})") from None


#: array -> (dtype kind: "f" float, "i" integer, "u" uint8; trailing shape; what its length counts)
#: where the length is "pairs" (N), "pairs+1", the name of a count array whose sum it is, or None (free).
_SCHEMA = {
    **{f"{k}_R": ("f", (3, 3), "pairs") for k in ("pose", "initial", "world_from_cam1", "world_from_cam2")},
    **{f"{k}_t": ("f", (3,), "pairs") for k in ("pose", "initial", "world_from_cam1", "world_from_cam2")},
    "K": ("f", (3, 3), "pairs"), "mask_shape": ("i", (), None), "overlap": ("f", (), "pairs"), "rank": ("i", (), "pairs"),
    **{f"{k}_count": ("i", (), "pairs") for k in _PLANE_LISTS + ("matches", "gt_matches_det", "gt_matches")},
    **{f"{k}_normals": ("f", (3,), f"{k}_count") for k in _PLANE_LISTS},
    **{f"{k}_offsets": ("f", (), f"{k}_count") for k in _PLANE_LISTS},
    **{f"{k}_masks": ("u", None, f"{k}_count") for k in _PLANE_LISTS},
    "det1_embeddings": ("f", None, "det1_count"), "det2_embeddings": ("f", None, "det2_count"),
    "matches": ("i", (2,), "matches_count"), "gt_matches_det": ("i", (2,), "gt_matches_det_count"),
    "gt_matches": ("i", (2,), "gt_matches_count"), "match_scores": ("f", (), "matches_count"),
    "source1": ("i", (), "det1_count"), "source2": ("i", (), "det2_count"),
}
_OPTIONAL = {"template_probs": ("f", (2, 32), "pairs"), "image_offsets": ("i", (), "pairs+1"), "images": ("u", (), None)}


def check_arrays(arrays: dict, path: str) -> tuple[dict, list]:
    """Check the arrays of a pair file against the format (see ``load_dataset``); returns (meta, template
    sets). ValueError naming the file, the field and, where one is at fault, the pair."""
    where = f"path: {path!r}"
    for key in ("meta", "template_set") + tuple(_SCHEMA):
        if key not in arrays:
            raise ValueError(f"{where}: field {key!r} is missing (not a complete planegeom pair file)")
    meta = _json_field(arrays, "meta", where)
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: field 'meta': expected a JSON object, got a {type(meta).__name__}")
    kinds = {"f": "a float", "i": "an integer", "u": "a uint8"}
    schema = {**_SCHEMA, **{k: v for k, v in _OPTIONAL.items() if k in arrays}}
    for key, (kind, trailing, _) in schema.items():
        a = arrays[key]
        ok_kind = a.dtype == np.uint8 if kind == "u" else (a.dtype.kind == kind if kind == "f" else a.dtype.kind in "iu")
        if not ok_kind:
            raise ValueError(f"{where}: field {key!r}: expected {kinds[kind]} array, got {a.dtype}")
        if trailing is not None and (a.ndim != 1 + len(trailing) or a.shape[1:] != trailing) and key != "mask_shape":
            want = "(n" + "".join(f", {d}" for d in trailing) + ")"
            raise ValueError(f"{where}: field {key!r}: expected shape {want}, got {a.shape}")
        if kind == "f" and not np.all(np.isfinite(a)) and key != "match_scores":
            raise ValueError(f"{where}: field {key!r}: contains NaN or infinite values")
    N = len(arrays["overlap"])
    for key, (_, _, length) in schema.items():
        if length == "pairs" and len(arrays[key]) != N:
            raise ValueError(f"{where}: field {key!r} has {len(arrays[key])} entries, but 'overlap' has {N} pairs")
    template_set = _json_field(arrays, "template_set", where)
    if not isinstance(template_set, list) or any(t not in TEMPLATE_SETS for t in template_set):
        raise ValueError(f"{where}: field 'template_set': expected a JSON list of names from {list(TEMPLATE_SETS)}")
    if len(template_set) != N:
        raise ValueError(f"{where}: field 'template_set' has {len(template_set)} entries, but 'overlap' has {N} pairs")
    for key, (_, _, length) in schema.items():
        if length is None or not length.endswith("_count"):
            continue
        counts = arrays[length]
        if np.any(counts < 0):
            i = int(np.argmax(counts < 0))
            raise ValueError(f"{where}: pair {i}: field {length!r} is negative ({int(counts[i])})")
        if len(arrays[key]) != int(counts.sum()):
            raise ValueError(f"{where}: field {key!r} has {len(arrays[key])} rows, but {length!r} adds up to {int(counts.sum())}")
    shape = arrays["mask_shape"]
    if shape.shape != (2,) or np.any(shape < 1):
        raise ValueError(f"{where}: field 'mask_shape': expected two positive integers (H, W), got {shape.tolist()}")
    packed = (int(shape[0]) * int(shape[1]) + 7) // 8
    for key in _PLANE_LISTS:
        masks = arrays[key + "_masks"]
        if masks.ndim != 2 or masks.shape[1] != packed:
            raise ValueError(f"{where}: field {key + '_masks'!r}: expected packed masks ({key}_count, {packed}) for "
                             f"mask_shape {tuple(int(x) for x in shape)}, got {masks.shape}")
    for key in ("det1_embeddings", "det2_embeddings"):
        if arrays[key].ndim != 2 or arrays[key].shape[1] != arrays["det1_embeddings"].shape[-1]:
            raise ValueError(f"{where}: field {key!r}: expected (n, E) with the E of 'det1_embeddings', got {arrays[key].shape}")

    def pair_of(count_key):
        return np.repeat(np.arange(N), arrays[count_key])

    for key in ("pose_R", "initial_R", "world_from_cam1_R", "world_from_cam2_R"):
        R = arrays[key]
        err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1)) if len(R) else np.zeros(0)
        bad = (err > 1e-6) | (np.linalg.det(R) <= 0) if len(R) else np.zeros(0, bool)
        if np.any(bad):
            raise ValueError(f"{where}: pair {int(np.argmax(bad))}: field {key!r}: not a rotation")
    for key in _PLANE_LISTS:
        norms = np.linalg.norm(arrays[key + "_normals"], axis=-1)
        bad = (np.abs(norms - 1.0) > 1e-6) | (arrays[key + "_offsets"] <= 0)
        if np.any(bad):
            i = int(pair_of(key + "_count")[np.argmax(bad)])
            raise ValueError(f"{where}: pair {i}: fields {key + '_normals'!r} / {key + '_offsets'!r}: expected unit normals "
                             "and positive offsets")

    for key, count_key, cols in (("matches", "matches_count", ("det1_count", "det2_count")),
                                 ("gt_matches_det", "gt_matches_det_count", ("det1_count", "det2_count")),
                                 ("gt_matches", "gt_matches_count", ("gt1_count", "gt2_count"))):
        pair = pair_of(count_key)
        for col, n_key in enumerate(cols):
            bad = (arrays[key][:, col] < 0) | (arrays[key][:, col] >= arrays[n_key][pair])
            if np.any(bad):
                i = int(pair[np.argmax(bad)])
                raise ValueError(f"{where}: pair {i}: field {key!r}: column {col} indexes planes outside 0..{int(arrays[n_key][i]) - 1} "
                                 f"({n_key})")
    for key, det, gt in (("source1", "det1_count", "gt1_count"), ("source2", "det2_count", "gt2_count")):
        pair = pair_of(det)
        bad = (arrays[key] < -1) | (arrays[key] >= arrays[gt][pair])
        if np.any(bad):
            i = int(pair[np.argmax(bad)])
            raise ValueError(f"{where}: pair {i}: field {key!r}: expected -1 or an index below {int(arrays[gt][i])} ({gt})")
    if ("images" in arrays) != ("image_offsets" in arrays):
        raise ValueError(f"{where}: fields 'images' and 'image_offsets' come together; one is missing")
    if "images" in arrays:
        off = arrays["image_offsets"]
        if len(off) != 2 * N + 1 or off[0] != 0 or off[-1] != len(arrays["images"]) or np.any(np.diff(off) < 0):
            raise ValueError(f"{where}: field 'image_offsets': expected {2 * N + 1} non-decreasing offsets from 0 to "
                             f"{len(arrays['images'])} (the length of 'images')")
    return meta, template_set


class Dataset(Sequence):
    """The pairs of one file, decoded lazily per item; ``meta`` holds the generating preset and seed."""

    def __init__(self, arrays: dict[str, np.ndarray], path: str):
        self._a = arrays
        self.path = path
        self.meta, self._template_set = check_arrays(arrays, path)
        self._starts = {}
        for key in _PLANE_LISTS + ("matches", "gt_matches_det", "gt_matches"):
            self._starts[key] = np.concatenate([[0], np.cumsum(arrays[key + "_count"])])

    def __len__(self) -> int:
        return int(self._a["overlap"].shape[0])

    @property
    def family(self) -> str | None:
        """"mp3d" or "scannet": the family recorded with the set (files written before it was recorded:
        the template set all its problems share), None for a set that mixes families."""
        if "family" in self.meta:
            return self.meta["family"]
        families = set(self._template_set)
        return families.pop() if len(families) == 1 else None

    def __repr__(self) -> str:
        return f"Dataset({self.path!r}, {len(self)} pairs, preset {self.meta.get('preset')!r})"

    def _span(self, key: str, i: int) -> slice:
        s = self._starts[key]
        return slice(int(s[i]), int(s[i + 1]))

    def _planes(self, key: str, i: int, embeddings: bool) -> PlaneSet:
        a = self._a
        sl = self._span(key, i)
        n = a[key + "_normals"][sl]
        H, W = (int(x) for x in a["mask_shape"])
        masks = np.unpackbits(a[key + "_masks"][sl], axis=1, count=H * W).astype(bool).reshape(-1, H, W)
        emb = a[key + "_embeddings"][sl] if embeddings else None
        return PlaneSet(n, a[key + "_offsets"][sl], masks=masks, embeddings=emb)

    def _pose(self, key: str, i: int) -> Pose:
        return Pose(self._a[key + "_R"][i], self._a[key + "_t"][i])

    def _images(self, i: int):
        if "images" not in self._a:
            return None, None
        import cv2

        off = self._a["image_offsets"]
        out = []
        for k in (2 * i, 2 * i + 1):
            img = cv2.imdecode(self._a["images"][off[k]:off[k + 1]], cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ValueError(f"path: {self.path}: image {k} is not a decodable PNG")
            out.append(img if img.ndim == 2 else np.ascontiguousarray(img[..., ::-1]))
        return out[0], out[1]

    def __getitem__(self, i):
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if not -len(self) <= int(i) < len(self):
            raise IndexError(f"pair {i} out of range for {len(self)} pairs")
        i = int(i) % len(self)
        try:
            return self._item(i)
        except ValueError as exc:
            raise ValueError(f"path: {self.path!r}: pair {i}: {exc}") from None

    def _item(self, i: int) -> PairItem:
        a = self._a
        ms = self._span("matches", i)
        scores = a["match_scores"][ms]
        tp = a["template_probs"][i] if "template_probs" in a else None
        img1, img2 = self._images(i)
        problem = PairProblem(
            self._planes("det1", i, True), self._planes("det2", i, True), a["matches"][ms], self._pose("initial", i),
            a["K"][i], image1=img1, image2=img2, match_scores=None if np.isnan(scores).any() else scores,
            template_probs=None if tp is None else (tp[0], tp[1]), template_set=self._template_set[i])
        s1 = slice(int(self._starts["det1"][i]), int(self._starts["det1"][i + 1]))
        s2 = slice(int(self._starts["det2"][i]), int(self._starts["det2"][i + 1]))
        gt = GroundTruth(
            pose=self._pose("pose", i), matches=a["gt_matches_det"][self._span("gt_matches_det", i)],
            planes1=self._planes("gt1", i, False), planes2=self._planes("gt2", i, False),
            gt_matches=a["gt_matches"][self._span("gt_matches", i)], source1=a["source1"][s1],
            source2=a["source2"][s2], overlap=float(a["overlap"][i]), rank=int(a["rank"][i]),
            world_from_cam1=self._pose("world_from_cam1", i), world_from_cam2=self._pose("world_from_cam2", i))
        return PairItem(problem, gt)

    def problems(self) -> list[PairProblem]:
        return [item.problem for item in self]

    def ground_truth_poses(self) -> Pose:
        """All ground-truth poses as one batched ``Pose`` (N,)."""
        return Pose(self._a["pose_R"], self._a["pose_t"])


def load_dataset(path) -> Dataset:
    """Open a pair set written by ``save_dataset`` / ``planegeom generate``.

    The file's schema is checked on load (``check_arrays``): every required array present with its
    dtype and shape, the per-pair arrays of one length N, the counts adding up to the concatenated
    lists, indices in range, ``mask_shape`` consistent with the packed masks, ``meta`` a JSON object.
    Errors are ValueErrors naming the file, the field and, where one is at fault, the pair."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"path: no such file {path!r}") from None
    except Exception as e:  # zip / npy decoding errors come in several types
        raise ValueError(f"path: {path!r} is not a readable planegeom pair file ({type(e).__name__}: {e})") from None
    fmt = bytes(arrays["format"]).decode("utf-8", "replace") if "format" in arrays else ""
    if fmt != json.dumps(FORMAT):
        raise ValueError(f"path: {path!r} has format {fmt or 'none'}, expected {FORMAT!r}")
    return Dataset(arrays, path)
