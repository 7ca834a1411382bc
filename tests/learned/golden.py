"""Reading the official NOPE-SAC golden vectors (shared/golden/nopesac) and rebuilding their weights.

The weights are not stored: ``build_state_dict`` regenerates every tensor from its key name with the
fill recipe of ``fill_recipe.md`` and checks each against the checksums of ``keys_*.json``.
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np
import torch

MODULES = {"camera_head": "camera_head_list.0.", "matching_head": "matching_head."}
MODES = ("soft", "avg-all", "min-cost", "max-score")
#: official mode name -> ours
OUR_FUSION = {"soft": "soft", "avg-all": "avg", "min-cost": "min-cost", "max-score": "max-score"}


def golden_dir(shared_dir: Path) -> Path:
    return shared_dir / "golden" / "nopesac"


def fill(key: str, shape, gain: float, mult: dict) -> np.ndarray:
    """One tensor of the fill recipe (fill_recipe.md): seeded by crc32 of the key, scaled by its rule."""
    shape = tuple(shape)
    if key.endswith("num_batches_tracked"):
        return np.zeros(shape, np.int64)
    z = np.random.default_rng(zlib.crc32(key.encode("utf-8"))).standard_normal(shape)
    if key.endswith("running_mean"):
        v = 0.1 * z
    elif key.endswith("running_var"):
        v = 1.0 + 0.1 * np.abs(z)
    elif len(shape) >= 2:
        v = z * gain / np.sqrt(np.prod(shape[1:]))
    elif key.endswith(".weight"):
        v = 1.0 + 0.1 * z
    else:
        v = 0.1 * z
    return np.asarray(v * mult.get(key, 1.0)).astype(np.float32)


def build_state_dict(shared_dir: Path, module: str) -> dict:
    """The full-model-prefixed official state_dict of ``module`` ("camera_head" or "matching_head"),
    in registration order, every tensor checked against its recorded sum and first values."""
    spec = json.loads((golden_dir(shared_dir) / f"keys_{module}.json").read_text())
    out = {}
    for entry in spec["keys"]:
        key = entry["key"]
        value = fill(key, entry["shape"], spec["GAIN"], spec["MULT"])
        if str(value.dtype) != entry["dtype"] or list(value.shape) != entry["shape"]:
            raise AssertionError(f"{key}: built {value.dtype} {value.shape}, recorded {entry['dtype']} {entry['shape']}")
        first = value.reshape(-1)[:3].astype(np.float64).tolist()
        total = float(value.astype(np.float64).sum())
        if first != entry["first"][: len(first)] or not np.isclose(total, entry["sum"], rtol=1e-12, atol=1e-9):
            raise AssertionError(f"{key}: fill checksum mismatch (sum {total} vs {entry['sum']}, first {first} vs {entry['first']})")
        out[MODULES[module] + key] = torch.from_numpy(value)
    if len(out) != spec["n_keys"]:
        raise AssertionError(f"{module}: built {len(out)} keys, recorded {spec['n_keys']}")
    return out


def load_cases(shared_dir: Path, stem: str) -> tuple[dict, list]:
    """(index, [(case, arrays)]) of ``<stem>_cases``: each case's arrays without its name prefix."""
    root = golden_dir(shared_dir)
    index = json.loads((root / f"{stem}_cases_index.json").read_text())
    with np.load(root / f"{stem}_cases.npz") as z:
        arrays = {k: z[k] for k in z.files}
    cases = [(case, {k[len(case["prefix"]):]: v for k, v in arrays.items() if k.startswith(case["prefix"])})
             for case in index["cases"]]
    return index, cases
