"""planegeom.io: one's own plane observations in and out.

* ``observations``: ``ObservedPair`` (two views' planes, optional masks / embeddings / images,
  candidate matches or none, an initial pose or none, K, and the ground truth when known) and its
  versioned npz format ``planegeom-observations/1`` (``save_observations`` / ``load_observations``);
* ``sparseplanes_json``: the SparsePlanes / PlaneFormers dataset JSON (pairs with ground-truth poses,
  masks and correspondences), read and written;
* ``coco_masks``: COCO polygons and run-length encodings;
* ``files``: reproducible npz archives (written atomically) and pickle-free npz reads.

``file_format(path)`` tells the formats apart and ``load_pairs(path)`` reads either of the two above.
The synthetic set format (``planegeom.synth.load_dataset``) is the data wing's, read there.

Convention: OpenCV camera frames, metres, planes ``n . X = d`` (d > 0), poses ``cam2_from_cam1``.
"""

from __future__ import annotations

import json
import os
import zipfile

from .coco_masks import mask_to_polygons, polygons_to_mask, rle_decode, rle_encode, segmentation_to_mask
from .files import read_npz, write_npz
from .observations import FORMAT as OBSERVATIONS_FORMAT
from .observations import ObservedPair, PairTruth, load_observations, save_observations
from .sparseplanes_json import read_sparseplanes_json, write_sparseplanes_json

__all__ = [
    "OBSERVATIONS_FORMAT", "SPARSEPLANES_JSON",
    "ObservedPair", "PairTruth", "load_observations", "save_observations",
    "read_sparseplanes_json", "write_sparseplanes_json",
    "file_format", "load_pairs",
    "read_npz", "write_npz",
    "mask_to_polygons", "polygons_to_mask", "rle_decode", "rle_encode", "segmentation_to_mask",
]

#: ``file_format``'s name for the SparsePlanes / PlaneFormers JSON.
SPARSEPLANES_JSON = "sparseplanes-json"


def file_format(path) -> str:
    """The format of a pair file: ``SPARSEPLANES_JSON`` for a JSON document, else the ``format`` string
    stored in an npz archive (``OBSERVATIONS_FORMAT``, or e.g. the synthetic sets' ``planegeom-pairs/1``).
    Reads only what it needs; ValueError naming the file when it is neither."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ValueError(f"path: no such file {path!r}")
    with open(path, "rb") as f:
        head = f.read(64).lstrip()
    if head.startswith(b"{"):
        return SPARSEPLANES_JSON
    if zipfile.is_zipfile(path):
        import numpy as np

        try:
            with np.load(path, allow_pickle=False) as z:
                if "format" in z.files:
                    fmt = json.loads(bytes(z["format"]).decode("utf-8"))
                    if isinstance(fmt, str):
                        return fmt
        except Exception as e:  # a damaged archive
            raise ValueError(f"path: {path!r} is not a readable npz file ({type(e).__name__}: {e})") from None
    raise ValueError(f"path: {path!r} is neither a SparsePlanes JSON nor a planegeom npz file")


def load_pairs(path, **options) -> list[ObservedPair]:
    """The pairs of a ``planegeom-observations/1`` file or a SparsePlanes / PlaneFormers JSON (``options``
    go to ``read_sparseplanes_json``: K, load_images)."""
    fmt = file_format(path)
    if fmt == SPARSEPLANES_JSON:
        return read_sparseplanes_json(path, **options)
    if fmt == OBSERVATIONS_FORMAT:
        if options:
            raise ValueError(f"options: {sorted(options)} apply to SparsePlanes JSON files only")
        return load_observations(path)
    raise ValueError(f"path: {os.fspath(path)!r} has format {fmt!r}; load_pairs reads {OBSERVATIONS_FORMAT!r} "
                     f"and SparsePlanes JSON (synthetic sets: planegeom.synth.load_dataset)")
