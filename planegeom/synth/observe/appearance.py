"""Seeded appearance model: a unit embedding per detected plane, alike for planes that look alike.

Model (D = ``dim``, s = ``group_share``; every Gaussian vector below is N(0, I_D / D), so its norm is
about 1):

* each appearance group ("surface", e.g. walls painted the same) has a code g_group, each physical
  plane instance a code u_instance, and the instance's *code* is
  ``c = normalize(sqrt(s) g_group + sqrt(1 - s) u_instance)``;
* a detection's embedding is ``normalize(c + sigma w)`` with fresh per-view noise w: sigma =
  ``view_noise`` for a true detection, ``sqrt(view_noise^2 + fragment_noise^2)`` for a fragment
  (which shows its parent instance's code), and ``view_noise`` for a random spurious plane, whose
  code is built like an instance's from the group code of a group drawn uniformly among the pair's
  groups and a fresh instance part (a fresh code alone when the pair has no labelled plane).

For large D the expected cosine similarities are about ``1 / (1 + sigma^2)`` for two views of the
same instance, ``s / (1 + sigma^2)`` for two instances of one group and 0 otherwise (std about
1 / sqrt(D)).

Determinism: the codes g and u come from a counter-based generator (Philox) keyed by a key drawn
once from the pair's generator, with one stream per group or instance id, so an instance has the
same code in both views whatever else was detected (or missed); the noise and the random spurious
planes' parts then come from the pair's generator, view 1 first. Pairs of one scene can share one
key (``AppearanceModel.scene_codes``): a plane then looks alike in all of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import validate
from . import _knobs
from .detection import Detections

__all__ = ["AppearanceCodes", "AppearanceModel", "PlaneLabels"]

_INSTANCE_STREAM, _GROUP_STREAM = 0, 1


@dataclass(frozen=True, eq=False)
class PlaneLabels:
    """Who each detected plane of one view is, for the appearance model.

    instance: (M,) int64, the physical instance id of the GT plane a detection shows (for a fragment,
    its parent's), -1 for a random spurious plane; group: (M,) int64, that instance's appearance
    group, -1 exactly where instance is -1; spurious: (M,) bool, True for fragments and random planes.
    """

    instance: np.ndarray
    group: np.ndarray
    spurious: np.ndarray

    def __post_init__(self):
        inst = _knobs.indices(self.instance, "instance", low=-1)
        grp = _knobs.indices(self.group, "group", low=-1)
        sp = np.asarray(self.spurious)
        if sp.size == 0 and sp.ndim == 1:
            sp = sp.astype(bool)
        if sp.dtype != np.bool_ or sp.shape != inst.shape or grp.shape != inst.shape:
            raise ValueError(f"instance, group, spurious: expected (M,) int, (M,) int and (M,) bool, got "
                             f"{inst.shape}, {grp.shape} and {sp.dtype} {sp.shape}")
        if np.any((inst < 0) != (grp < 0)):
            raise ValueError("group: must be -1 exactly where instance is -1 (random spurious planes)")
        if np.any((inst < 0) & ~sp):
            raise ValueError("instance: -1 is only allowed for spurious planes")
        for name, a in (("instance", inst), ("group", grp), ("spurious", sp)):
            a = a.copy()
            a.flags.writeable = False
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return self.instance.shape[0]

    @classmethod
    def from_detections(cls, detections: Detections, instance_ids, group_ids) -> PlaneLabels:
        """Labels of ``detections`` from the per-GT-plane instance ids and group ids, (M_gt,) non-negative ints."""
        if not isinstance(detections, Detections):
            raise ValueError(f"detections: expected Detections, got {type(detections).__name__}")
        inst = _knobs.indices(instance_ids, "instance_ids", low=0)
        grp = _knobs.indices(group_ids, "group_ids", low=0)
        if grp.shape != inst.shape:
            raise ValueError(f"group_ids: expected shape {inst.shape} to match instance_ids, got {grp.shape}")
        parent = detections.parent
        if parent.size and parent.max() >= inst.size:
            raise ValueError(f"instance_ids: {inst.size} GT planes, but a detection comes from GT plane {parent.max()}")
        return cls._of(detections, inst, grp)

    @classmethod
    def _of(cls, detections: Detections, inst: np.ndarray, grp: np.ndarray) -> PlaneLabels:
        """``from_detections`` of int64 ids the library owns (one per GT plane the detections index)."""
        parent = detections.parent
        shown = parent >= 0
        instance = np.where(shown, inst[np.where(shown, parent, 0)] if inst.size else -1, -1).astype(np.int64)
        group = np.where(shown, grp[np.where(shown, parent, 0)] if grp.size else -1, -1).astype(np.int64)
        # -1 exactly for random planes (parent -1, so spurious) in both: the invariants hold by construction.
        return validate.unchecked(cls, instance=instance, group=group, spurious=detections.spurious)


@dataclass(frozen=True)
class AppearanceModel:
    """Knobs of the appearance model (see the module docstring).

    dim: embedding size (256, as the official matcher's plane descriptors); group_share: s in [0, 1],
    how much of an instance's code its group shares; view_noise: per-view noise level (>= 0);
    fragment_noise: extra noise of a fragment relative to its parent (>= 0).
    """

    dim: int = 256
    group_share: float = 0.5
    view_noise: float = 0.5
    fragment_noise: float = 0.5

    def __post_init__(self):
        _knobs.count(self.dim, "dim", minimum=1)
        _knobs.probability(self.group_share, "group_share")
        _knobs.nonneg(self.view_noise, "view_noise")
        _knobs.nonneg(self.fragment_noise, "fragment_noise")

    def scene_codes(self, rng) -> AppearanceCodes:
        """The codes of one scene's groups and instances, keyed by one draw from ``rng``, for ``embed``
        to share among the view pairs of that scene."""
        _knobs.generator(rng)
        return AppearanceCodes(self, rng.integers(0, np.iinfo(np.uint64).max, size=2, dtype=np.uint64, endpoint=True))

    def embed(self, labels1: PlaneLabels, labels2: PlaneLabels, rng, *,
              codes: AppearanceCodes | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Unit embeddings (M1, dim) and (M2, dim) of the detected planes of views 1 and 2.

        codes: the scene's codes (``scene_codes``), shared by the pairs of one scene; None keys this
        pair's codes by a first draw from ``rng``, which then gives the noise. Attach the embeddings
        with ``dataclasses.replace(planes, embeddings=e)``. An instance id must have the same group in
        both views.
        """
        for name, lab in (("labels1", labels1), ("labels2", labels2)):
            if not isinstance(lab, PlaneLabels):
                raise ValueError(f"{name}: expected PlaneLabels, got {type(lab).__name__}")
        if codes is None:
            codes = self.scene_codes(rng)
        elif not isinstance(codes, AppearanceCodes) or codes.model != self:
            raise ValueError("codes: expected the AppearanceCodes of this model (AppearanceModel.scene_codes)")
        _knobs.generator(rng)
        inst = np.concatenate([labels1.instance, labels2.instance])
        grp = np.concatenate([labels1.group, labels2.group])
        inst, grp = inst[inst >= 0], grp[inst >= 0]
        ids, first = np.unique(inst, return_index=True)
        id_group = grp[first]
        clash = np.flatnonzero(id_group[np.searchsorted(ids, inst)] != grp)
        if clash.size:
            i = inst[clash[0]]
            raise ValueError(f"labels1, labels2: instance {i} has two groups ({id_group[ids == i][0]} and {grp[clash[0]]})")
        groups = np.unique(id_group)
        group_codes = codes.group_codes(groups) if self.group_share > 0 else None
        instance_codes = codes.instance_codes(ids, id_group)
        return (self._observe(labels1, ids, instance_codes, group_codes, rng),
                self._observe(labels2, ids, instance_codes, group_codes, rng))

    def _mix(self, group: np.ndarray | None, own: np.ndarray) -> np.ndarray:
        """Instance codes (K, D) from group codes (K, D) (None: no group part) and own parts (K, D)."""
        s = self.group_share
        c = own if group is None else np.sqrt(s) * group + np.sqrt(1.0 - s) * own
        return c / np.linalg.norm(c, axis=-1, keepdims=True)

    def _observe(self, labels: PlaneLabels, ids: np.ndarray, codes: np.ndarray, group_codes: np.ndarray | None,
                 rng) -> np.ndarray:
        M, D = len(labels), self.dim
        if M == 0:
            return np.zeros((0, D))
        base = np.empty((M, D))
        random = labels.instance < 0
        base[~random] = codes[np.searchsorted(ids, labels.instance[~random])]
        n_rand = int(random.sum())
        if n_rand:
            own = rng.standard_normal((n_rand, D)) / np.sqrt(D)
            if group_codes is not None and group_codes.shape[0]:
                base[random] = self._mix(group_codes[rng.integers(0, group_codes.shape[0], n_rand)], own)
            else:
                base[random] = self._mix(None, own)
        sigma = np.where(labels.spurious & ~random, np.hypot(self.view_noise, self.fragment_noise), self.view_noise)
        if np.any(sigma > 0):
            noise = rng.standard_normal((M, D))
            noise *= sigma[:, None]
            noise /= np.sqrt(D)
            base += noise
        base /= np.sqrt(np.add.reduce(base * base, axis=-1, keepdims=True))   # np.linalg.norm's arithmetic
        return base


class AppearanceCodes:
    """The codes of one scene under a key: group codes g and instance codes c (module docstring), each
    computed on first use and kept, so pairs of one scene share them.

    Gaussian parts N(0, I_D / D) come from Philox (counter-based) under the key, with the counter's
    two high words set to (id, stream), so every id has its own stream, disjoint from the others (a
    code uses about D / 4 counter steps of the low word): a code does not depend on which other ids
    were asked for, nor when.
    """

    def __init__(self, model: AppearanceModel, key: np.ndarray):
        self.model = model
        self._dim = model.dim
        self._bits = np.random.Philox(key=key)
        self._gen = np.random.Generator(self._bits)
        # A fresh Philox state at counter (0, 0, id, stream): the setter copies it, so one dict serves.
        self._counter = np.zeros(4, dtype=np.uint64)
        self._state = {"bit_generator": "Philox", "state": {"counter": self._counter, "key": key},
                       "buffer": np.zeros(4, dtype=np.uint64), "buffer_pos": 4, "has_uint32": 0, "uinteger": 0}
        self._groups: dict[int, np.ndarray] = {}
        self._instances: dict[int, np.ndarray] = {}

    def _gaussian(self, stream: int, ids: list[int]) -> np.ndarray:
        out = np.empty((len(ids), self._dim))
        self._counter[3] = stream
        for r, ident in enumerate(ids):
            self._counter[2] = ident
            self._bits.state = self._state
            self._gen.standard_normal(out=out[r])
        return out / np.sqrt(self._dim)

    def group_codes(self, groups: np.ndarray) -> np.ndarray:
        """Codes g (K, D) of the group ids (K,)."""
        new = [g for g in dict.fromkeys(groups.tolist()) if g not in self._groups]
        if new:
            self._groups.update(zip(new, self._gaussian(_GROUP_STREAM, new)))
        return np.array([self._groups[g] for g in groups.tolist()]).reshape(len(groups), self._dim)

    def instance_codes(self, ids: np.ndarray, id_group: np.ndarray) -> np.ndarray:
        """Codes c (K, D) of the instance ids (K,) of groups id_group (K,) (a kept code keeps its group)."""
        new = [k for k, i in enumerate(ids.tolist()) if i not in self._instances]
        if new:
            own = self._gaussian(_INSTANCE_STREAM, ids[new].tolist())
            group = self.group_codes(id_group[new]) if self.model.group_share > 0 else None
            self._instances.update(zip(ids[new].tolist(), self.model._mix(group, own)))
        return np.array([self._instances[i] for i in ids.tolist()]).reshape(len(ids), self._dim)
