"""Reproducible npz archives and safe npz reading for the project's own file formats.

``npz_bytes`` builds an npz archive whose bytes depend on the arrays alone: numpy's ``savez`` stamps
the current time into every zip entry, so the same data would give different files. ``write_npz``
writes it atomically (``planegeom.files.atomic_write``). ``read_npz`` loads with ``allow_pickle=False``
and names the file in its errors.
"""

from __future__ import annotations

import io
import json
import os
import zipfile

import numpy as np

from ..files import atomic_write

__all__ = ["npz_bytes", "write_npz", "read_npz", "json_array", "json_from_array"]

#: The zip timestamp of every entry (the earliest a zip can hold), so archives are reproducible.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """An npz archive (deflate-compressed) of ``arrays``, entries in key order with a fixed timestamp."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            arr = np.asarray(arrays[key])
            if arr.dtype.hasobject:
                raise ValueError(f"arrays: {key!r} is an object array; only plain numeric arrays are written")
            entry = io.BytesIO()
            np.lib.format.write_array(entry, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(key + ".npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, entry.getvalue())
    return buf.getvalue()


def write_npz(path, arrays: dict[str, np.ndarray]) -> None:
    """``npz_bytes(arrays)`` written atomically to ``path``."""
    data = npz_bytes(arrays)
    with atomic_write(path, name="path") as f:
        f.write(data)


def read_npz(path, what: str) -> dict[str, np.ndarray]:
    """Every array of the npz file ``path`` (no pickles); ``what`` names the expected kind of file in errors."""
    path = os.fspath(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise ValueError(f"path: no such file {path!r}") from None
    except Exception as e:  # zip and npy decoding errors come in several types
        raise ValueError(f"path: {path!r} is not a readable {what} ({type(e).__name__}: {e})") from None


def json_array(obj) -> np.ndarray:
    """JSON text (sorted keys) as a uint8 array, how the npz formats store their text fields."""
    return np.frombuffer(json.dumps(obj, sort_keys=True).encode("utf-8"), dtype=np.uint8)


def json_from_array(arr: np.ndarray, name: str, path: str):
    """The JSON value stored by ``json_array``; ValueError naming the file and the field when it is not."""
    try:
        return json.loads(bytes(np.asarray(arr, dtype=np.uint8)).decode("utf-8"))
    except (ValueError, TypeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: field {name!r} is not JSON text ({e})") from None
