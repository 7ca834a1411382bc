"""Training configurations of NOPE-SAC on the synthetic streams: ``paper`` (official sizes) and ``small``.

The official schedule (research/nopesac_official.md section 4.4; paper Sec. 6.1): AdamW, lr 1e-4,
weight decay 1e-4 (0 on norm layers), 16 pairs per batch; on MP3D a stage without the refinement
(50k iterations, lr / 10 at 34k and 44k; RIM, AIM and matching) and then a stage with it (14k, lr / 10
at 6k). Here there is no image stage (no plane detector, no RIM: the initial pose comes with the
problem), so ``paper`` keeps the two pose stages at full length and ``small`` scales them by 1/10 with
the same relative step positions, and reduces every width so that it trains on two CPU cores in under
an hour. The refinement-run weights W_ref / W_pp are per family (MP3D 0.5 / 0.1, ScanNet 1.0 / 0.5).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from planegeom import validate

__all__ = ["CONFIGS", "FAMILY_WEIGHTS", "Stage", "TrainConfig", "family_of", "get_config"]

#: family -> (W_ref for ground-truth planes, W_pp for detected planes), official PLANE_CAM_WEIGHT(_PREDPLANE)
FAMILY_WEIGHTS = {"mp3d": (0.5, 0.1), "scannet": (1.0, 0.5)}


def _positive_int(name: str, v) -> None:
    validate.integer(v, name, minimum=1)


@dataclass(frozen=True)
class Stage:
    """One training stage: name, iterations, lr_steps (iterations within the stage after which the
    learning rate is divided by 10), refine (whether the refinement losses are on). Each stage starts
    a fresh AdamW at the base learning rate, as each official stage is its own run."""

    name: str
    iterations: int
    lr_steps: tuple[int, ...]
    refine: bool

    def __post_init__(self):
        _positive_int("iterations", self.iterations)
        steps = tuple(self.lr_steps)
        if any(isinstance(s, bool) or not isinstance(s, int) or not 0 < s < self.iterations for s in steps) or list(steps) != sorted(steps):
            raise ValueError(f"lr_steps: expected increasing integers in (0, {self.iterations}), got {self.lr_steps!r}")
        object.__setattr__(self, "lr_steps", steps)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (with the family and the output directory).

    Widths: pose_dim, geo_dim, decoder_dim, score_hidden, score_dim and scoring ("mlp50", the official
    hypothesis scoring, or "set", the permutation-invariant one) (``PoseHead``); matcher_dim,
    matcher_heads, matcher_rounds, sinkhorn_iters (``PlaneMatcher``). Optimisation: stages, batch_size
    (pairs), lr, weight_decay, random_pose_batch (AIM random poses per iteration, official 64), seed
    (batch order and random poses). Data: train_pairs and val_pairs (generated once from the family's
    ``*-train`` and ``*-realistic-train`` presets, ``realistic_share`` of them realistic; training
    seed ``data_seed``, validation seed ``data_seed + 1``, both >= 1 so never the test sets' seed 0).
    Logging: log_every, eval_every, checkpoint_every (iterations). Ablation (paper tab:cam_AIM_warpPlane_ab):
    aim and warp_planes, the ``PoseHead`` switches (True, True: the paper's head); a config stored without
    them (files written before they existed) reads back as both True.
    """

    name: str
    pose_dim: int = 256
    geo_dim: int = 1024
    decoder_dim: int = 512
    score_hidden: int = 128
    score_dim: int = 64
    matcher_dim: int = 256
    matcher_heads: int = 8
    matcher_rounds: int = 9
    sinkhorn_iters: int = 200
    stages: tuple[Stage, ...] = (Stage("pose-init", 50_000, (34_000, 44_000), False),
                                 Stage("refine", 14_000, (6_000,), True))
    batch_size: int = 16
    lr: float = 1e-4
    weight_decay: float = 1e-4
    random_pose_batch: int = 64
    seed: int = 42
    train_pairs: int = 20_000
    val_pairs: int = 500
    realistic_share: float = 0.5
    data_seed: int = 1
    log_every: int = 50
    eval_every: int = 1000
    checkpoint_every: int = 500
    scoring: str = "mlp50"
    aim: bool = True
    warp_planes: bool = True

    def __post_init__(self):
        from .pose_head import SCORINGS

        if self.scoring not in SCORINGS:
            raise ValueError(f"scoring: expected one of {', '.join(SCORINGS)}, got {self.scoring!r}")
        for name in ("pose_dim", "geo_dim", "decoder_dim", "score_hidden", "score_dim", "matcher_dim", "matcher_heads",
                     "matcher_rounds", "sinkhorn_iters", "batch_size", "random_pose_batch", "train_pairs", "val_pairs",
                     "data_seed", "log_every", "eval_every", "checkpoint_every"):
            _positive_int(name, getattr(self, name))
        if self.matcher_dim % self.matcher_heads:
            raise ValueError(f"matcher_heads: {self.matcher_heads} does not divide matcher_dim {self.matcher_dim}")
        stages = tuple(self.stages)
        if not stages or not all(isinstance(s, Stage) for s in stages):
            raise ValueError(f"stages: expected a non-empty tuple of Stage, got {self.stages!r}")
        object.__setattr__(self, "stages", stages)
        for name in ("lr", "weight_decay"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{name}: expected a finite non-negative number, got {v!r}")
        if not 0.0 <= self.realistic_share <= 1.0:
            raise ValueError(f"realistic_share: expected a number in [0, 1], got {self.realistic_share!r}")
        for name in ("aim", "warp_planes"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}: expected True or False, got {getattr(self, name)!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"seed: expected a non-negative integer, got {self.seed!r}")

    @property
    def iterations(self) -> int:
        """Total iterations over all stages."""
        return sum(s.iterations for s in self.stages)

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)

    def build_model(self):
        """A ``learned.NopeSAC`` with this config's widths (float32, freshly initialised from torch's global RNG)."""
        from .matcher import PlaneMatcher
        from .model import NopeSAC
        from .pose_head import PoseHead

        head = PoseHead(pose_dim=self.pose_dim, geo_dim=self.geo_dim, decoder_dim=self.decoder_dim,
                        score_hidden=self.score_hidden, score_dim=self.score_dim, scoring=self.scoring,
                        aim=self.aim, warp_planes=self.warp_planes)
        matcher = PlaneMatcher(self.matcher_dim, self.matcher_heads, self.matcher_rounds, sinkhorn_iters=self.sinkhorn_iters)
        return NopeSAC(head, matcher)

    def to_dict(self) -> dict:
        """Plain JSON-able form (stored in every checkpoint)."""
        d = dataclasses.asdict(self)
        d["stages"] = [dict(s, lr_steps=list(s["lr_steps"])) for s in d["stages"]]
        return d

    @classmethod
    def from_dict(cls, d: dict) -> TrainConfig:
        """Inverse of ``to_dict`` (ValueError on unknown or missing keys)."""
        if not isinstance(d, dict):
            raise ValueError(f"config: expected a dict, got {type(d).__name__}")
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - fields)
        if unknown:
            raise ValueError(f"config: unknown keys {unknown}")
        d = dict(d)
        if "stages" in d:
            d["stages"] = tuple(Stage(s["name"], int(s["iterations"]), tuple(int(x) for x in s["lr_steps"]), bool(s["refine"]))
                                for s in d["stages"])
        return cls(**d)


def _scaled(stages: tuple[Stage, ...], factor: int) -> tuple[Stage, ...]:
    return tuple(Stage(s.name, s.iterations // factor, tuple(x // factor for x in s.lr_steps), s.refine) for s in stages)


#: The official sizes and schedule.
PAPER = TrainConfig("paper")
#: Reduced widths (a quarter of the head's, a 3-round 64-d matcher with 100 Sinkhorn iterations; 1.4 M
#: parameters, 5.5 MB) and the schedule scaled by 1/10 (6400 iterations of 16 pairs): about 0.2 s an
#: iteration on one CPU thread, so well under an hour with the data generation.
SMALL = TrainConfig("small", pose_dim=64, geo_dim=256, decoder_dim=128, score_hidden=64, score_dim=32,
                    matcher_dim=64, matcher_heads=4, matcher_rounds=3, sinkhorn_iters=100,
                    stages=_scaled(PAPER.stages, 10), batch_size=16, train_pairs=4000, val_pairs=200,
                    log_every=50, eval_every=500, checkpoint_every=200)

#: ``small`` with the permutation-invariant hypothesis scoring (``PoseHead(scoring="set")``), beyond the paper
SMALL_PI = SMALL.replace(name="small-pi", scoring="set")

#: ``small`` without the AIM (the paper's "Warp Plane" row of tab:cam_AIM_warpPlane_ab: ``PoseHead(aim=False)``)
SMALL_NOAIM = SMALL.replace(name="small-noaim", aim=False)
#: ``small`` without the plane warping (the paper's "AIM" row: ``PoseHead(warp_planes=False)``)
SMALL_NOWARP = SMALL.replace(name="small-nowarp", warp_planes=False)

#: ``small-pi`` with twice its pose-head widths, four times its training pairs (16000, fresh from the same
#: streams) and 1.5 times its schedule (9600 iterations, the same relative step positions); the matcher
#: stays ``small``'s (no refiner uses it). Beyond the paper: the head of ``nopesac-map``'s MP3D start.
MEDIUM_PI = SMALL_PI.replace(name="medium-pi", pose_dim=128, geo_dim=512, decoder_dim=256, score_hidden=128,
                             score_dim=64, train_pairs=16_000,
                             stages=(Stage("pose-init", 7_500, (5_100, 6_600), False), Stage("refine", 2_100, (900,), True)))

CONFIGS = {"small": SMALL, "small-pi": SMALL_PI, "medium-pi": MEDIUM_PI, "small-noaim": SMALL_NOAIM,
           "small-nowarp": SMALL_NOWARP, "paper": PAPER}


def get_config(name: str) -> TrainConfig:
    if name not in CONFIGS:
        raise ValueError(f"config: no training config called {name!r}; available: {', '.join(sorted(CONFIGS))}")
    return CONFIGS[name]


def family_of(preset: str) -> str:
    """The dataset family ("mp3d" or "scannet") that ``planegeom train --preset`` names: a family, or any
    preset of it (``mp3d-like`` -> ``mp3d``; training reads ``mp3d-train`` and ``mp3d-realistic-train``,
    never the test set)."""
    if not isinstance(preset, str):
        raise ValueError(f"preset: expected a preset name, got {type(preset).__name__}")
    if preset in FAMILY_WEIGHTS:
        return preset
    from planegeom.synth import get_preset

    return get_preset(preset).family
