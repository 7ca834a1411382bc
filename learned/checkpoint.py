"""Weights: the official NOPE-SAC state_dict layout onto our modules, and safe weight files.

Official layout (research/nopesac_official.md section 7): the camera head's keys start with
``camera_head_list.0.``, the matching head's with ``matching_head.``; a detectron2 checkpoint keeps
the full model's state_dict under ``"model"``. Our modules use self-explaining names, and one table
per module (``POSE_HEAD_KEYS``, ``MATCHER_KEYS``) renames their top-level attributes; the sub-keys
(``layers.{i}``, ``q_proj``, ...) are the same. The image-based parts of the official model (the RIM
inside the camera head, the backbone, the plane detector) have no counterpart here: their keys are
reported as unused, never silently dropped into a module.

Files are read with ``torch.load(..., weights_only=True)``: no arbitrary object is ever unpickled.
Our own files (``save_weights``) hold ``{"planegeom_format": FORMAT, "state_dict": ...}``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch

from planegeom.files import atomic_write

from .model import NopeSAC

__all__ = [
    "POSE_HEAD_KEYS",
    "MATCHER_KEYS",
    "CAMERA_HEAD_PREFIX",
    "MATCHING_HEAD_PREFIX",
    "FORMAT",
    "TRAIN_FORMAT",
    "SHIPPED_WEIGHTS",
    "OfficialLoad",
    "load_official_state_dict",
    "official_state_dict",
    "read_weights",
    "load_weights",
    "save_weights",
]

CAMERA_HEAD_PREFIX = "camera_head_list.0."
MATCHING_HEAD_PREFIX = "matching_head."

#: PoseHead attribute -> official PlaneCameraHead attribute
POSE_HEAD_KEYS = {
    "linear_trans": "trans",
    "linear_rot": "rots",
    "rot_enc": "rot_emb_proj",
    "trans_enc": "trans_emb_proj",
    "g_in": "geo_encoder",
    "g_out": "geo_proj_s1",
    "e_r": "decoder_rot",
    "e_t_in": "geo_proj_s2",
    "e_t_out": "decoder_tran",
    "d_r": "decoder_rot2",
    "d_t": "decoder_tran2",
    "rot_score_mlp": "normal_score_proj",
    "rot_score_out": "rot_score_reg",
    "trans_score_mlp": "param_score_proj",
    "trans_score_out": "trans_score_reg",
}
#: PlaneMatcher attribute -> official MatchingHead attribute
MATCHER_KEYS = {"app_proj": "planeApp_proj", "gnn": "gnn", "desc_proj": "planeDesc_proj", "dustbin": "bin_score"}

#: camera-head attributes of the image-based initialiser (RIM), not implemented here
RIM_ATTRIBUTES = ("pixel_decoder", "convs_backbone", "convs_trans", "convs_rots", "fc_trans", "fc_rots")
#: other parts of the full official model: the image backbone, the plane detector, image normalisation
OTHER_PARTS = ("backbone.", "sem_seg_head.")
OTHER_KEYS = ("pixel_mean", "pixel_std")

FORMAT = "planegeom-nopesac-1"
#: the marker of the training checkpoints ``last.pt`` / ``best.pt`` (``learned.train``)
TRAIN_FORMAT = "planegeom-nopesac-train-1"
#: the trained weights shipped with the package, per dataset family (``PairProblem.template_set``);
#: how each was made is in ``learned/weights/README.md``
SHIPPED_WEIGHTS = {family: Path(__file__).resolve().parent / "weights" / f"nopesac-{family}.pt"
                   for family in ("mp3d", "scannet")}


@dataclass(frozen=True, eq=False)
class OfficialLoad:
    """model: the ``NopeSAC`` holding the loaded weights; unused: the official keys without a counterpart
    here (the RIM, backbone and plane-detector keys), in the input's order."""

    model: NopeSAC
    unused: tuple


def _uninitialised() -> NopeSAC:
    """A NopeSAC with allocated but uninitialised float32 weights (cheap; a strict load fills every entry)."""
    with torch.device("meta"):
        model = NopeSAC()
    return model.to_empty(device="cpu").eval()


def _official_key(ours: str) -> str:
    part, _, rest = ours.partition(".")
    table, prefix = {"pose_head": (POSE_HEAD_KEYS, CAMERA_HEAD_PREFIX), "matcher": (MATCHER_KEYS, MATCHING_HEAD_PREFIX)}[part]
    top, dot, sub = rest.partition(".")
    return prefix + table[top] + dot + sub


def _is_unused(key: str) -> bool:
    if key.startswith(CAMERA_HEAD_PREFIX):
        return key[len(CAMERA_HEAD_PREFIX):].split(".", 1)[0] in RIM_ATTRIBUTES
    return key.startswith(OTHER_PARTS) or key in OTHER_KEYS


def _key_list(keys) -> str:
    return ", ".join(keys)


def _load_strict(model: NopeSAC, values: dict, missing: list, unexpected: list, what: str) -> None:
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing keys: {_key_list(missing)}")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected keys: {_key_list(unexpected)}")
    if problems:
        raise ValueError(f"{what}: " + "; ".join(problems))
    own = model.state_dict()
    for ours, (name, value) in values.items():
        if not isinstance(value, torch.Tensor) or not value.is_floating_point():
            raise ValueError(f"{what}: {name} is not a floating-point tensor ({type(value).__name__})")
        if tuple(value.shape) != tuple(own[ours].shape):
            raise ValueError(f"{what}: {name} has shape {tuple(value.shape)}, expected {tuple(own[ours].shape)}")
        if not bool(torch.isfinite(value).all()):
            raise ValueError(f"{what}: {name} contains NaN or infinite values")
    model.load_state_dict({ours: value for ours, (_, value) in values.items()}, strict=True)


def _unwrap(state_dict, what: str) -> Mapping:
    if isinstance(state_dict, Mapping) and "model" in state_dict:
        state_dict = state_dict["model"]
    if not isinstance(state_dict, Mapping) or not all(isinstance(k, str) for k in state_dict):
        raise ValueError(f"{what}: expected a state_dict (a mapping of key names to tensors) or a checkpoint "
                         f"with one under 'model', got {type(state_dict).__name__}")
    return state_dict


def _require_official_layout(model) -> None:
    if not isinstance(model, NopeSAC):
        raise ValueError(f"model: expected a NopeSAC, got {type(model).__name__}")
    if model.pose_head.scoring != "mlp50":
        raise ValueError(f"model: its pose head scores hypotheses with {model.pose_head.scoring!r}, which has no "
                         "official layout (only the faithful 'mlp50' scoring does)")
    if not model.pose_head.uses_aim:
        raise ValueError("model: its pose head has no AIM (aim=False) but a linear start embedding, which has "
                         "no official layout")


def load_official_state_dict(state_dict, model: NopeSAC | None = None) -> OfficialLoad:
    """Load official NOPE-SAC weights into a ``NopeSAC`` (a new one, float32, eval mode, unless ``model``).

    state_dict: the full model's state_dict (keys ``camera_head_list.0.*``, ``matching_head.*``, ...)
    or a detectron2 checkpoint holding it under ``"model"``. Every key of our pose head and matcher
    must be present with its official shape, and every other key must belong to a part with no
    counterpart here (RIM, backbone, plane detector); otherwise ValueError with the lists of missing
    and unexpected keys. Returns an ``OfficialLoad`` (the model and the unused keys).
    """
    what = "state_dict"
    sd = _unwrap(state_dict, what)
    model = _uninitialised() if model is None else model
    _require_official_layout(model)
    expected = {_official_key(k): k for k in model.state_dict()}
    values, unused, unexpected = {}, [], []
    for key, value in sd.items():
        if key in expected:
            values[expected[key]] = (key, value)
        elif _is_unused(key):
            unused.append(key)
        else:
            unexpected.append(key)
    missing = [k for k in expected if k not in sd]
    _load_strict(model, values, missing, unexpected, what)
    return OfficialLoad(model, tuple(unused))


def official_state_dict(model: NopeSAC) -> dict:
    """Our weights in the official layout (prefixed keys, official names; no RIM keys), tensors detached."""
    _require_official_layout(model)
    return {_official_key(k): v.detach().clone() for k, v in model.state_dict().items()}


def read_weights(path) -> object:
    """The object stored in a torch weights file, read with ``weights_only=True`` onto the CPU.

    ValueError naming the path when it is missing, corrupted, or holds anything but tensors and
    plain containers (nothing is unpickled beyond those).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"weights: no such file {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        raise ValueError(f"{path}: not a readable torch weights file ({type(exc).__name__}: {first})") from None


def load_weights(path) -> NopeSAC:
    """A ``NopeSAC`` (float32, eval mode) from a weights file: our ``save_weights`` format, a training
    checkpoint (``last.pt`` / ``best.pt`` of ``planegeom train``) or an official checkpoint.

    ValueError naming the path when the file is unreadable, foreign (none of these) or incomplete
    (with the missing and unexpected keys).
    """
    obj = read_weights(path)
    what = str(path)
    model = _uninitialised()
    if isinstance(obj, Mapping) and obj.get("planegeom_train_format") is not None:
        if obj["planegeom_train_format"] != TRAIN_FORMAT or not isinstance(obj.get("model"), Mapping):
            raise ValueError(f"{what}: unsupported training checkpoint format {obj['planegeom_train_format']!r} "
                             f"(expected {TRAIN_FORMAT!r})")
        obj = {"planegeom_format": FORMAT, "state_dict": obj["model"], "config": obj.get("config")}
    if isinstance(obj, Mapping) and "planegeom_format" in obj:
        if obj["planegeom_format"] != FORMAT or not isinstance(obj.get("state_dict"), Mapping):
            raise ValueError(f"{what}: unsupported planegeom weights format {obj['planegeom_format']!r} (expected {FORMAT!r})")
        if obj.get("config") is not None:  # widths of a training config (e.g. ``small``)
            from .configs import TrainConfig

            try:
                model = TrainConfig.from_dict(dict(obj["config"])).build_model().eval()
            except (ValueError, TypeError) as exc:
                raise ValueError(f"{what}: its training config is unusable: {exc}") from None
        sd = obj["state_dict"]
        own = model.state_dict()
        values = {k: (k, v) for k, v in sd.items() if k in own}
        _load_strict(model, values, [k for k in own if k not in sd], [k for k in sd if k not in own], what)
        return model
    try:
        sd = _unwrap(obj, what)
    except ValueError:
        raise ValueError(f"{what}: not a NOPE-SAC weights file (holds a {type(obj).__name__}, "
                         f"not a state_dict)") from None
    if not any(isinstance(k, str) and k.startswith((CAMERA_HEAD_PREFIX, MATCHING_HEAD_PREFIX)) for k in sd):
        raise ValueError(f"{what}: not a NOPE-SAC weights file: none of its {len(sd)} keys belongs to the camera head "
                         f"({CAMERA_HEAD_PREFIX}*) or the matching head ({MATCHING_HEAD_PREFIX}*), and it has no "
                         f"'planegeom_format' marker")
    try:
        return load_official_state_dict(sd, model).model
    except ValueError as exc:
        raise ValueError(f"{what}: {exc}") from None


def save_weights(model: NopeSAC, path, config: dict | None = None) -> None:
    """Write ``model``'s weights to ``path`` in our format (readable by ``load_weights``); ``config``: the
    ``TrainConfig.to_dict()`` whose widths built the model (None for the official sizes)."""
    if not isinstance(model, NopeSAC):
        raise ValueError(f"model: expected a NopeSAC, got {type(model).__name__}")
    sd = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    with atomic_write(path, "wb", name="path") as f:
        torch.save({"planegeom_format": FORMAT, "state_dict": sd, "config": config}, f)
