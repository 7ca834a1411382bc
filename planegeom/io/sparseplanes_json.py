"""The SparsePlanes / PlaneFormers JSON annotation format: view pairs with ground truth.

Reads both flavours of the released dataset files (research/baselines.md sections 0 and 4):

* SparsePlanes pairs (``mp3d_planercnn_json/cached_set_*.json``): each entry of ``data`` holds views
  ``"0"`` and ``"1"``, ``"gt_corrs"`` (pairs [i, j] of corresponding annotation indices) and
  ``"rel_pose"`` (view 0 expressed in view 1: ``position`` and ``rotation`` [w, x, y, z] in Habitat axes);
* PlaneFormers multi-view sets (``multiview_dataset/*/val.json``): each entry holds views ``"0"``,
  ``"1"``, ... with a ``"plane_instance_id"`` list beside ``"annotations"``; planes of two views that
  share an instance id correspond. Every pair of views (a < b) becomes one pair.

Each view holds ``camera`` (the camera-to-world pose in Habitat axes: ``position``, ``rotation``
[w, x, y, z]), ``height``, ``width``, ``file_name`` and ``annotations``: per plane ``"plane"`` = n * d in
the view's OpenCV frame and ``"segmentation"`` (COCO polygons or RLE; ``planegeom.io.coco_masks``).
Only ``planegeom.adapters`` converts Habitat axes. View ``"0"`` is this toolkit's camera 1, so the
ground-truth pose is ``cam2_from_cam1`` = view 0 in view 1's OpenCV frame. When an entry has both
``rel_pose`` and cameras, they must agree (to 1e-6), and so must ``gt_corrs`` and instance ids.

Pairs come back as ``ObservedPair``s whose planes are the annotated planes (with masks), whose
candidate matches are the annotated correspondences (oracle matching) and whose ``truth`` holds the
pose and those correspondences; they have no initial pose (the files hold none). Images are read
when ``file_name`` (absolute, or relative to the JSON file) exists. The files give no intrinsics; K
defaults to the Matterport3D ones (f = 517.97, 640 x 480), as SparsePlanes assumes.

``write_sparseplanes_json`` writes pairs in the SparsePlanes pair flavour with instance ids too (both
readers' keys), masks as COCO RLE (exact) or polygons, and images as PNG files beside the JSON.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence

import numpy as np

from .. import validate
from ..adapters import camera_from_habitat, camera_to_habitat, planes_from_nd, pose_from_official, pose_to_official
from ..camera import MP3D_K
from ..planes import PlaneSet
from ..pose import Pose
from .coco_masks import mask_to_polygons, rle_encode, segmentation_to_mask
from ..files import atomic_write, check_output_path, write_text
from .observations import ObservedPair, PairTruth

__all__ = ["read_sparseplanes_json", "write_sparseplanes_json", "POSE_AGREEMENT_TOL"]

#: How closely ``rel_pose`` and the two cameras of an entry must agree (rotation matrix entries and metres).
POSE_AGREEMENT_TOL = 1e-6


class _Fail(ValueError):
    pass


def _view_keys(entry: dict) -> list[str]:
    return sorted((k for k in entry if k.isdigit()), key=int)


def _camera(view: dict) -> Pose | None:
    cam = view.get("camera")
    if cam is None:
        return None
    try:
        return camera_from_habitat(cam["position"], cam["rotation"], normalize=True)
    except (KeyError, TypeError):
        raise _Fail("camera: expected {'position': [x, y, z], 'rotation': [w, x, y, z]}") from None


def _planes(view: dict, load_images: bool, folder: str):
    try:
        H, W = int(view["height"]), int(view["width"])
    except (KeyError, TypeError, ValueError):
        raise _Fail("height, width: missing or not integers") from None
    anns = view.get("annotations")
    if not isinstance(anns, list):
        raise _Fail("annotations: expected a list")
    nd, masks = [], []
    for k, ann in enumerate(anns):
        if not isinstance(ann, dict) or "plane" not in ann or "segmentation" not in ann:
            raise _Fail(f"annotation {k}: needs 'plane' and 'segmentation'")
        nd.append(validate.as_float(ann["plane"], f"annotation {k}: plane", trailing=(3,)))
        try:
            masks.append(segmentation_to_mask(ann["segmentation"], H, W))
        except ValueError as e:
            raise _Fail(f"annotation {k}: {e}") from None
    try:
        normals, offsets = planes_from_nd(np.array(nd).reshape(-1, 3), "plane")
    except ValueError as e:
        raise _Fail(str(e)) from None
    planes = PlaneSet(normals, offsets, masks=np.array(masks, bool).reshape(len(anns), H, W))
    image = _image(view.get("file_name"), folder, (H, W)) if load_images else None
    ids = view.get("plane_instance_id")
    if ids is not None and (not isinstance(ids, list) or len(ids) != len(anns)):
        raise _Fail(f"plane_instance_id: expected a list of {len(anns)} ids, one per annotation")
    return planes, image, ids


def _image(name, folder: str, shape) -> np.ndarray | None:
    if not isinstance(name, str) or not name:
        return None
    path = name if os.path.isabs(name) else os.path.join(folder, name)
    if not os.path.isfile(path):
        return None
    import cv2

    img = cv2.imread(path, cv2.IMREAD_COLOR)
    if img is None:
        raise _Fail(f"file_name: {path!r} is not a readable image")
    if img.shape[:2] != tuple(shape):
        raise _Fail(f"file_name: {path!r} is {img.shape[1]} x {img.shape[0]}, the view says {shape[1]} x {shape[0]}")
    return np.ascontiguousarray(img[..., ::-1])


def _instance_matches(ids1, ids2) -> np.ndarray | None:
    if ids1 is None or ids2 is None:
        return None
    where = {i: j for j, i in enumerate(ids2)}
    pairs = [(a, where[i]) for a, i in enumerate(ids1) if i in where]
    return np.array(pairs, np.int64).reshape(-1, 2)


def _agree(a: Pose, b: Pose) -> bool:
    return bool(np.abs(a.R - b.R).max() <= POSE_AGREEMENT_TOL and np.abs(a.t - b.t).max() <= POSE_AGREEMENT_TOL)


def _pair(entry: dict, a: str, b: str, views: dict, K, name: str) -> ObservedPair:
    (p1, img1, ids1, cam1), (p2, img2, ids2, cam2) = views[a], views[b]
    from_cameras = None if cam1 is None or cam2 is None else cam2.inverse().compose(cam1)
    by_ids = _instance_matches(ids1, ids2)
    pose, matches = from_cameras, by_ids
    if (a, b) == ("0", "1") and "rel_pose" in entry:
        rel = entry["rel_pose"]
        try:
            pose = pose_from_official(rel["position"], rel["rotation"], normalize=True)
        except (KeyError, TypeError):
            raise _Fail("rel_pose: expected {'position': [x, y, z], 'rotation': [w, x, y, z]}") from None
        if from_cameras is not None and not _agree(pose, from_cameras):
            raise _Fail("rel_pose disagrees with the two cameras")
    if (a, b) == ("0", "1") and "gt_corrs" in entry:
        try:
            matches = np.array(entry["gt_corrs"], dtype=np.int64).reshape(-1, 2)
        except (TypeError, ValueError):
            raise _Fail("gt_corrs: expected a list of [i, j] index pairs") from None
        if by_ids is not None and {tuple(m) for m in matches} != {tuple(m) for m in by_ids}:
            raise _Fail("gt_corrs disagree with plane_instance_id")
    if pose is None:
        raise _Fail("no ground-truth pose: neither rel_pose nor both cameras")
    if matches is None:
        raise _Fail("no correspondences: neither gt_corrs nor plane_instance_id")
    return ObservedPair(p1, p2, K, matches=matches, image1=img1, image2=img2, truth=PairTruth(pose, matches), name=name)


def read_sparseplanes_json(path, *, K=MP3D_K, load_images: bool = True) -> list[ObservedPair]:
    """The view pairs of a SparsePlanes / PlaneFormers dataset JSON as ``ObservedPair``s with ground truth.

    K: (3, 3) intrinsics of every view (default the Matterport3D ones); load_images: read the images
    named by ``file_name`` where they exist. Pair names are ``"<entry>:<view a>-<view b>"``. Errors
    (ValueError) name the file, the entry, the view or annotation and the field.
    """
    path = os.fspath(path)
    K = validate.intrinsics(K)
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise ValueError(f"path: no such file {path!r}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"path: {path!r} is not a readable JSON file ({e})") from None
    data = doc.get("data") if isinstance(doc, dict) else None
    if not isinstance(data, list):
        raise ValueError(f"{path}: expected a JSON object with a 'data' list of entries")
    folder = os.path.dirname(os.path.abspath(path))
    out = []
    for e, entry in enumerate(data):
        where = f"{path}: entry {e}"
        if not isinstance(entry, dict):
            raise ValueError(f"{where}: expected an object of views")
        keys = _view_keys(entry)
        if len(keys) < 2:
            raise ValueError(f"{where}: expected at least two views ('0', '1', ...), got {keys}")
        views = {}
        for k in keys:
            try:
                views[k] = (*_planes(entry[k], load_images, folder), _camera(entry[k]))
            except ValueError as err:
                raise ValueError(f"{where}, view {k}: {err}") from None
        for i, a in enumerate(keys):
            for b in keys[i + 1:]:
                try:
                    out.append(_pair(entry, a, b, views, K, f"{e}:{a}-{b}"))
                except ValueError as err:
                    raise ValueError(f"{where}, views {a}-{b}: {err}") from None
    return out


def _annotations(planes: PlaneSet, view_id: str, first_id: int, masks: str) -> list[dict]:
    anns = []
    for k in range(len(planes)):
        m = planes.masks[k]
        rows, cols = np.nonzero(m)
        bbox = [0.0, 0.0, 0.0, 0.0] if rows.size == 0 else [float(cols.min()), float(rows.min()),
                                                            float(cols.max() - cols.min() + 1),
                                                            float(rows.max() - rows.min() + 1)]
        anns.append({"id": first_id + k, "image_id": view_id, "category_id": 0, "iscrowd": 0, "area": int(m.sum()),
                     "bbox": bbox, "bbox_mode": 1, "width": int(m.shape[1]), "height": int(m.shape[0]),
                     "segmentation": rle_encode(m) if masks == "rle" else mask_to_polygons(m),
                     "plane": [float(v) for v in planes.normals[k] * planes.offsets[k]]})
    return anns


def _png_name(path: str, e: int, v: int) -> str:
    stem = os.path.splitext(os.path.basename(path))[0]
    return f"{stem}_images/{e:05d}_{v}.png"


def write_sparseplanes_json(path, pairs: Sequence[ObservedPair], cameras: Sequence[tuple[Pose, Pose]] | None = None,
                            *, masks: str = "rle", info: str = "") -> None:
    """Write ``pairs`` as a SparsePlanes pair JSON (with PlaneFormers instance ids) to ``path``.

    pairs: ``ObservedPair``s with masks on both views and ``truth`` holding the pose and the
    correspondences; cameras: per pair (world_from_cam1, world_from_cam2) in OpenCV camera axes, or
    None to put camera 1 at the world origin (then camera 2 is ``truth.pose.inverse()``); masks: "rle"
    (exact) or "polygon" (outer boundaries; holes fill in). Images, when a pair has them, are written
    as PNG files in ``<stem>_images/`` beside the JSON. Every file is written atomically.
    """
    path = os.fspath(check_output_path(path, "path"))
    validate.option(masks, "masks", ("rle", "polygon"))
    pairs = list(pairs)
    if cameras is not None and len(cameras) != len(pairs):
        raise ValueError(f"cameras: expected one (world_from_cam1, world_from_cam2) per pair, got {len(cameras)} for {len(pairs)}")
    data, images = [], []
    for e, p in enumerate(pairs):
        if not isinstance(p, ObservedPair):
            raise ValueError(f"pairs: item {e} is a {type(p).__name__}, not an ObservedPair")
        if p.truth is None or p.truth.matches is None:
            raise ValueError(f"pairs: item {e} has no ground-truth pose and correspondences")
        if p.planes1.masks is None or p.planes2.masks is None:
            raise ValueError(f"pairs: item {e} needs masks on both views")
        w1, w2 = (Pose.identity(), p.truth.pose.inverse()) if cameras is None else cameras[e]
        if not (isinstance(w1, Pose) and isinstance(w2, Pose)):
            raise ValueError(f"cameras: item {e} must be two Poses")
        if not _agree(w2.inverse().compose(w1), p.truth.pose):
            raise ValueError(f"cameras: item {e} does not agree with truth.pose")
        ids1 = list(range(len(p.planes1)))
        partner = {int(j): int(i) for i, j in p.truth.matches}
        ids2 = [partner.get(j, len(ids1) + j) for j in range(len(p.planes2))]
        entry = {}
        first = 0
        for v, (planes, cam, ids, img) in enumerate(((p.planes1, w1, ids1, p.image1), (p.planes2, w2, ids2, p.image2))):
            position, rotation = camera_to_habitat(cam)
            view_id = f"{e}_{v}"
            name = ""
            if img is not None:
                name = _png_name(path, e, v)
                images.append((name, img))
            H, W = planes.masks.shape[1:]
            entry[str(v)] = {"file_name": name, "image_id": view_id, "height": int(H), "width": int(W),
                             "camera": {"position": [float(x) for x in position], "rotation": [float(x) for x in rotation]},
                             "plane_instance_id": ids, "annotations": _annotations(planes, view_id, first, masks)}
            first += len(planes)
        position, rotation = pose_to_official(p.truth.pose)
        entry["gt_corrs"] = [[int(i), int(j)] for i, j in p.truth.matches]
        entry["rel_pose"] = {"position": [float(x) for x in position], "rotation": [float(x) for x in rotation]}
        data.append(entry)
    folder = os.path.dirname(os.path.abspath(path))
    if images:
        import cv2

        os.makedirs(os.path.join(folder, os.path.dirname(images[0][0])), exist_ok=True)
        for name, img in images:
            ok, buf = cv2.imencode(".png", img if img.ndim == 2 else img[..., ::-1])
            with atomic_write(os.path.join(folder, name), name="path") as f:
                f.write(buf.tobytes())
    doc = {"info": info or "planegeom", "categories": [{"id": 0, "name": "plane"}], "data": data}
    write_text(path, json.dumps(doc), name="path")
