"""NOPE-SAC refiners: the learned one-plane head refining a problem's initial pose with its matches.

``nopesac-soft``, ``nopesac-avg``, ``nopesac-mincost`` and ``nopesac-maxscore`` run ``PoseHead``
(AIM, one-plane hypotheses, learned scoring) on each problem's candidate correspondences, in match
order, and fuse with the named rule (official inference semantics: no match gives the AIM pose, one
match its hypothesis). The matcher is not used: the problem's matches are the correspondences.
The returned inliers are the official post-filter's verdict under the final pose.

``nopesac-pi`` (beyond the paper) is the same refinement, Soft fusion, with a head whose hypothesis
scoring is permutation invariant over the planes (``PoseHead(scoring="set")``, config ``small-pi``);
its shipped weights are ``PI_WEIGHTS`` (``learned/weights/nopesac-pi-<family>.pt``).

``nopesac-noaim`` and ``nopesac-nowarp`` are the paper's ablation tab:cam_AIM_warpPlane_ab (rows
"Warp Plane" and "AIM"): Soft fusion with a head trained without the AIM (``PoseHead(aim=False)``,
config ``small-noaim``) or without the plane warping (``warp_planes=False``, ``small-nowarp``); their
shipped weights are ``NOAIM_WEIGHTS`` / ``NOWARP_WEIGHTS`` (``learned/weights/nopesac-noaim-<family>.pt``,
``nopesac-nowarp-<family>.pt``). Own refiners rather than ``nopesac-soft`` with ``weights=``: they
pick the file of each problem's family, refuse a file whose head lacks their switch, and say which
family has no ablated weights (``unavailable_for``) instead of running another head.

Frames: ``PairProblem`` is OpenCV (``cam2_from_cam1``, unit normals and offsets); the head works in
the official Habitat axes with n*d planes. Both directions go through ``planegeom.adapters``, once
per batch.

Weights are required: ``Options.weights`` (a ``learned.save_weights`` file, a training checkpoint or
an official checkpoint, used for every problem), else the shipped file of each problem's family
(``learned.checkpoint.SHIPPED_WEIGHTS[problem.template_set]``, loaded on first use). The refiner never
runs on random weights: a problem whose family has none keeps its initial pose with the status
"no-weights", and the rest of the batch is refined as usual.

A learned head can leave its training distribution (other scenes, noise-free planes) and return a
pose worse than the one it started from. Where the refined pose explains the matched planes worse than
the initial pose by both totals of ``planegeom.plane_costs`` (rotation and translation costs summed over
the matches; worse in one and better in the other is not called worse), the pose is kept as computed and
the status says "worse-than-initial".
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from planegeom.adapters import planes_to_nd, pose_from_official, pose_to_official
from planegeom.costs import plane_costs
from planegeom.pose import Pose
from planegeom.problem import RefineResult, pad_problems
from planegeom.refiners import Refiner, register

from .checkpoint import SHIPPED_WEIGHTS, load_weights
from .geometry import post_filter
from .pose_head import NUM_QUERIES

__all__ = ["NopeSACOptions", "NopeSACRefiner", "worse_than_initial", "worse_than_start", "NopeSACSoftRefiner", "NopeSACAvgRefiner",
           "NopeSACMinCostRefiner", "NopeSACMaxScoreRefiner", "NopeSACClsRefiner", "NopeSACPiRefiner",
           "NopeSACNoAimRefiner", "NopeSACNoWarpRefiner", "PI_WEIGHTS", "NOAIM_WEIGHTS", "NOWARP_WEIGHTS"]

_DTYPES = {"float32": torch.float32, "float64": torch.float64}

#: the shipped weights of ``nopesac-pi`` (permutation-invariant scoring, ``small-pi`` config), per family
def _weights_named(kind: str) -> dict:
    return {family: Path(SHIPPED_WEIGHTS[family]).parent / f"nopesac-{kind}-{family}.pt" for family in SHIPPED_WEIGHTS}


PI_WEIGHTS = _weights_named("pi")
#: the shipped weights of ``nopesac-noaim`` (``small-noaim``) and ``nopesac-nowarp`` (``small-nowarp``), per family
NOAIM_WEIGHTS = _weights_named("noaim")
NOWARP_WEIGHTS = _weights_named("nowarp")


@dataclass(frozen=True)
class NopeSACOptions:
    """weights: path of the weights file (str or path-like; None: the shipped weights, when they exist); device: a torch
    device name; dtype: "float32" or "float64"; batch_size: problems per forward pass, every pass exactly this
    many with the same number of matches (so results do not depend on the batch; memory about 0.5 MB per
    correspondence in float32). 16: small enough that a single problem (one pass of 16) stays cheap, large
    enough to keep most of the batched throughput."""

    weights: str | None = None
    device: str = "cpu"
    dtype: str = "float32"
    batch_size: int = 16

    def __post_init__(self):
        if isinstance(self.weights, os.PathLike):
            object.__setattr__(self, "weights", os.fspath(self.weights))
        if self.weights is not None and not isinstance(self.weights, str):
            raise ValueError(f"weights: expected a path string or None, got {type(self.weights).__name__}")
        if self.dtype not in _DTYPES:
            raise ValueError(f"dtype: expected one of {sorted(_DTYPES)}, got {self.dtype!r}")
        try:
            device = torch.device(self.device)
        except (RuntimeError, TypeError) as exc:
            raise ValueError(f"device: {exc}") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError(f"device: {self.device!r} requested but CUDA is not available")
        if isinstance(self.batch_size, bool) or not isinstance(self.batch_size, int) or self.batch_size < 1:
            raise ValueError(f"batch_size: expected a positive integer, got {self.batch_size!r}")


def _numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().to(torch.float64).numpy()


def _shipped(family: str, shipped: dict) -> str | None:
    """The shipped weights of ``family``, or None when there are none."""
    path = shipped.get(family)
    return str(path) if path is not None and path.is_file() else None


def worse_than_start(R0, t0, R, t, n1, d1, n2, d2, valid) -> np.ndarray:
    """(B,) bool: the poses R (B, 3, 3), t (B, 3) explain the padded correspondences n1, n2 (B, M, 3), d1,
    d2, valid (B, M) (``pad_problems``) worse than the start poses R0, t0, both the rotation and the
    translation totals of ``plane_costs`` being higher. False for problems without matches."""
    cost_r, cost_t = plane_costs(np.stack([R0, R], axis=1), np.stack([t0, t], axis=1), n1, d1, n2, d2, valid)
    total_r, total_t = (np.add.accumulate(c, axis=-1)[..., -1] if c.shape[-1] else np.zeros(c.shape[:-1])
                        for c in (cost_r, cost_t))  # in index order: independent of the batch's padding
    return (total_r[:, 1] > total_r[:, 0]) & (total_t[:, 1] > total_t[:, 0]) & valid.any(axis=1)


def worse_than_initial(problems, results) -> np.ndarray:
    """(B,) bool: the result's pose explains the problem's matched planes worse than its initial pose
    (``worse_than_start``)."""
    R0, t0, n1, d1, n2, d2, valid = pad_problems(problems)
    return worse_than_start(R0, t0, np.stack([r.pose.R for r in results]), np.stack([r.pose.t for r in results]),
                            n1, d1, n2, d2, valid)


class NopeSACRefiner(Refiner):
    """The learned one-plane refinement with a fixed fusion rule (set by the subclasses)."""

    Options = NopeSACOptions
    fusion = "soft"
    #: the ``PoseHead.scoring`` the weights must have (None: any)
    scoring = None
    #: the ``PoseHead`` switches the weights must have: (uses_aim, warp_planes), None: any
    switches = None

    @classmethod
    def shipped_weights(cls) -> dict:
        """family -> path of the shipped weights this refiner loads when ``Options.weights`` is None."""
        return SHIPPED_WEIGHTS

    @classmethod
    def unavailable(cls) -> str | None:
        shipped = cls.shipped_weights()
        if any(path.is_file() for path in shipped.values()):
            return None
        return f"no trained weights shipped yet (expected at {', '.join(map(str, shipped.values()))})"

    def unavailable_for(self, family: str) -> str | None:
        """Why problems of ``family`` cannot be refined with these options (no weights for it), or None."""
        if self.options.weights is not None:
            return None
        path = self.shipped_weights().get(family)
        if path is None or not path.is_file():
            return f"no trained {self.name} weights for {family!r} problems (expected at {path})"
        return None

    def __init__(self, options=None):
        super().__init__(options)
        self._heads = {}
        if self.options.weights is not None:
            self._heads[None] = self._load(self.options.weights)
        elif self.unavailable():
            raise ValueError(f"weights: {self.unavailable()}; pass weights=<path>")

    def num_parameters(self, family: str = "mp3d") -> int:
        """Learned parameters of the model this refiner runs for ``family`` problems (pose head and plane
        matcher; the image backbone and plane detector of the paper's network are not part of it)."""
        path = self.options.weights if self.options.weights is not None else _shipped(family, self.shipped_weights())
        return sum(p.numel() for p in load_weights(path).parameters())

    def _load(self, path: str):
        o = self.options
        head = load_weights(path).pose_head
        if self.scoring is not None and head.scoring != self.scoring:
            raise ValueError(f"weights: {path} holds a head with {head.scoring!r} hypothesis scoring; "
                             f"{self.name} needs {self.scoring!r} (a small-pi training run)")
        if self.switches is not None and (head.uses_aim, head.warp_planes) != self.switches:
            raise ValueError(f"weights: {path} holds a head with aim={head.uses_aim}, warp_planes={head.warp_planes}; "
                             f"{self.name} needs aim={self.switches[0]}, warp_planes={self.switches[1]}")
        return head.to(device=o.device, dtype=_DTYPES[o.dtype]).eval()

    def _head_for(self, family: str):
        """The head for ``family``'s problems, or None when no weights are given and none are shipped for it."""
        key = None if self.options.weights is not None else family
        if key not in self._heads:
            path = _shipped(family, self.shipped_weights())
            self._heads[key] = None if path is None else self._load(path)
        return self._heads[key]

    def _solve(self, problems):
        # Problems run in forward passes of one fixed shape: ``batch_size`` problems with the same number of
        # matches (the last pass of a group filled up with copies of its first problem). torch's CPU kernels
        # pick their blocking by the tensors' sizes, so a problem's bytes would otherwise depend on the batch
        # it came in (about 1e-7 in float32); with one shape per match count they do not.
        out = [None] * len(problems)
        size = self.options.batch_size
        groups = {}
        for i, p in enumerate(problems):
            groups.setdefault((p.template_set, p.num_matches), []).append(i)
        for (family, _), index in sorted(groups.items()):
            head = self._head_for(family)
            if head is None:
                for i in index:
                    out[i] = RefineResult(problems[i].initial, status="no-weights")
                continue
            for start in range(0, len(index), size):
                chunk = index[start:start + size]
                filled = chunk + [chunk[0]] * (size - len(chunk))
                for i, r in zip(chunk, self._solve_chunk([problems[i] for i in filled], head)):
                    out[i] = r
        return out

    def _initial_poses(self, problems) -> Pose:
        """The poses the head starts from (AIM embeds them): the problems' initial poses."""
        return Pose.trusted(np.stack([p.initial.R for p in problems]), np.stack([p.initial.t for p in problems]))

    def _solve_chunk(self, problems, head):
        for i, p in enumerate(problems):
            if p.num_matches > NUM_QUERIES:
                raise ValueError(f"problems: item {i} has {p.num_matches} matches; the NOPE-SAC head takes at most {NUM_QUERIES}")
        B = len(problems)
        M = max(p.num_matches for p in problems)
        p1 = np.zeros((B, M, 3))
        p2 = np.zeros((B, M, 3))
        for b, p in enumerate(problems):
            n1, d1, n2, d2 = p.correspondences()
            p1[b, :p.num_matches], p2[b, :p.num_matches] = planes_to_nd(n1, d1), planes_to_nd(n2, d2)
        initial = self._initial_poses(problems)
        t_h, q_h = pose_to_official(initial)
        counts = [p.num_matches for p in problems]
        ref = next(head.parameters())

        def as_t(a):
            return torch.as_tensor(a, dtype=ref.dtype, device=ref.device)

        with torch.no_grad():
            res = head(as_t(q_h), as_t(t_h), as_t(p1), as_t(p2), torch.tensor(counts))
            q, t = res.poses[self.fusion]
            keep = post_filter(as_t(p1), as_t(p2), q[:, None], t[:, None]).cpu().numpy()
        final = pose_from_official(_numpy(t), _numpy(q), normalize=True)
        hyp_q, hyp_t = _numpy(res.hyp_q), _numpy(res.hyp_t)
        s_rot, s_trans = _numpy(res.score_rot), _numpy(res.score_trans)
        results = []
        for b, m in enumerate(counts):
            hyps = pose_from_official(hyp_t[b, :m + 1], hyp_q[b, :m + 1], normalize=True)
            results.append(RefineResult(final[b], hyps, (s_rot[b, :m + 1].copy(), s_trans[b, :m + 1].copy()),
                                        inliers=keep[b, :m].copy()))
        worse = worse_than_initial(problems, results)
        return [dataclasses.replace(r, status="no-matches" if m == 0 else ("worse-than-initial" if w else "ok"))
                for r, m, w in zip(results, counts, worse)]


def _make(fusion: str, suffix: str, cls_name: str):
    cls = type(cls_name, (NopeSACRefiner,), {
        "name": f"nopesac-{suffix}", "fusion": fusion, "__module__": __name__,
        "__doc__": f"NOPE-SAC learned one-plane refinement, {fusion} fusion (paper Sec. 4.2).",
    })
    return register(cls)


@register
class NopeSACClsRefiner(NopeSACRefiner):
    """NOPE-SAC-Cls: the head starts from the top-1 k-means template of the problem's pose classifier
    (``PairProblem.template_probs``: the rotation and translation centres with the largest
    probabilities, ``planegeom.load_templates(problem.template_set)``) instead of the problem's
    initial pose; AIM embeds it (research/nopesac_official.md §3.2). Soft fusion."""

    name = "nopesac-cls"
    fusion = "soft"
    requires = frozenset({"template_probs"})

    def _initial_poses(self, problems) -> Pose:
        from planegeom.templates import top1_poses

        return top1_poses(problems)


NopeSACSoftRefiner = _make("soft", "soft", "NopeSACSoftRefiner")
NopeSACAvgRefiner = _make("avg", "avg", "NopeSACAvgRefiner")
NopeSACMinCostRefiner = _make("min-cost", "mincost", "NopeSACMinCostRefiner")
NopeSACMaxScoreRefiner = _make("max-score", "maxscore", "NopeSACMaxScoreRefiner")


@register
class NopeSACPiRefiner(NopeSACRefiner):
    """NOPE-SAC with permutation-invariant hypothesis scoring (beyond the paper): the head of a
    ``small-pi`` run (``PoseHead(scoring="set")``, a set function of each hypothesis' per-plane costs
    instead of the fixed 50-column MLP), Soft fusion; weights ``PI_WEIGHTS[problem.template_set]``."""

    name = "nopesac-pi"
    fusion = "soft"
    scoring = "set"

    @classmethod
    def shipped_weights(cls) -> dict:
        return PI_WEIGHTS


def _ablated(cls_name: str, name: str, switches: tuple, weights: dict, doc: str):
    """A registered Soft-fusion refiner whose head must have ``switches`` (uses_aim, warp_planes), weights ``weights``."""
    cls = type(cls_name, (NopeSACRefiner,), {
        "name": name, "fusion": "soft", "switches": switches, "__module__": __name__, "__doc__": doc,
        "shipped_weights": classmethod(lambda cls: weights),
    })
    return register(cls)


NopeSACNoAimRefiner = _ablated(
    "NopeSACNoAimRefiner", "nopesac-noaim", (False, True), NOAIM_WEIGHTS,
    """NOPE-SAC without the AIM (the paper's "Warp Plane" row of tab:cam_AIM_warpPlane_ab): a ``small-noaim``
    head (``PoseHead(aim=False)``: start features linear in the initial pose, which is used as given), Soft
    fusion; weights ``NOAIM_WEIGHTS[problem.template_set]``.""")
NopeSACNoWarpRefiner = _ablated(
    "NopeSACNoWarpRefiner", "nopesac-nowarp", (True, False), NOWARP_WEIGHTS,
    """NOPE-SAC without the plane warping (the paper's "AIM" row of tab:cam_AIM_warpPlane_ab): a
    ``small-nowarp`` head (``PoseHead(warp_planes=False)``: G reads the local planes), Soft fusion;
    weights ``NOWARP_WEIGHTS[problem.template_set]``.""")
