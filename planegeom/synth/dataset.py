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

from ..planes import PlaneSet
from ..pose import Pose
from ..problem import PairProblem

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
    """Write ``items`` and the JSON-serialisable ``meta`` (preset, seed, versions) to ``path`` (npz)."""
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
    np.savez_compressed(path, **arrays)


class Dataset(Sequence):
    """The pairs of one file, decoded lazily per item; ``meta`` holds the generating preset and seed."""

    def __init__(self, arrays: dict[str, np.ndarray], path: str):
        self._a = arrays
        self.path = path
        self.meta = json.loads(bytes(arrays["meta"]).decode("utf-8"))
        self._template_set = json.loads(bytes(arrays["template_set"]).decode("utf-8"))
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
    """Open a pair set written by ``save_dataset`` / ``planegeom generate``."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"path: no such file {path!r}") from None
    except Exception as e:  # zip / npy decoding errors come in several types
        raise ValueError(f"path: {path!r} is not a readable planegeom pair file ({type(e).__name__}: {e})") from None
    fmt = bytes(arrays.get("format", b"")).decode("utf-8", "replace")
    if fmt != json.dumps(FORMAT):
        raise ValueError(f"path: {path!r} has format {fmt or 'none'}, expected {FORMAT!r}")
    return Dataset(arrays, path)
