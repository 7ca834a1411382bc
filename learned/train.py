"""Training NOPE-SAC (pose head and plane matcher) on the synthetic streams, with checkpoints and resume.

One iteration (research/nopesac_official.md section 4.2, without the image parts): a batch of
``batch_size`` training pairs, drawn by ``np.random.default_rng([seed, iteration])`` (so a resumed run
draws exactly what an uninterrupted one would), and

* L_rec of the AIM on the pairs' given initial poses and on ``random_pose_batch`` random poses;
* the matcher's loss on the detected planes (appearance embeddings, ground-truth pose in the
  geometric term as in the official training, true correspondences as the target);
* in the ``refine`` stage, four refinement runs: {true planes with their true correspondences
  (weight W_ref), detected planes with the true correspondences among them (W_pp)} x {initial pose
  "regressed" (the given pose as hypothesis 0 and warp pose, with its AIM features: the RIM's role
  here), "reconstructed" (the AIM output)}, each with ``losses.refinement_loss``.

A head without the AIM (``TrainConfig.aim = False``) has no L_rec and only the "regressed" runs (its
start pose is the given one; the "reconstructed" runs are the official ``initRecCamRef*``, which start
from the AIM); the random poses are still drawn, so its batches are those of the standard run.

L_cam^init would train the RIM; there is none (the initial pose is given and has no parameters), so,
as the official code drops losses without gradient, it is only logged (``init_trans``, ``init_rot``).
Pairs without a correspondence in a run are left out of that run, and pairs with a view without
detected planes out of the matching loss.

Data: ``config.train_pairs`` pairs of the family's ``*-train`` / ``*-realistic-train`` presets with
seed ``data_seed`` and ``config.val_pairs`` with seed ``data_seed + 1``, generated once and cached
(prepared arrays) in the output directory. Validation (eval mode, as the refiners run: the given initial
pose and the problem's candidate matches, at most 50) reports median errors of each fusion and the
validation objective; ``best.pt`` keeps the lowest objective.

Output directory: ``last.pt`` and ``best.pt`` (checkpoints: config, family, iteration, model and
optimiser state, metrics; read with ``weights_only=True``), ``metrics.jsonl`` (one line per log /
validation), ``weights.pt`` at the end (``learned.save_weights`` format) and ``config.json``.
Convention: poses in the head's Habitat form (``planegeom.adapters``), metres.
"""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from planegeom.adapters import planes_to_nd, pose_from_official, pose_to_official
from planegeom.files import atomic_write, check_output_path, write_text
from planegeom.metrics import rotation_error_deg, translation_error_m

from . import losses
from .checkpoint import TRAIN_FORMAT, read_weights, save_weights
from .configs import FAMILY_WEIGHTS, TrainConfig, family_of
from .model import NopeSAC
from .pose_head import FUSIONS, NUM_QUERIES, AimOutput

__all__ = [
    "TRAIN_FORMAT",
    "Checkpoint",
    "TrainingInterrupted",
    "PreparedPair",
    "TrainResult",
    "evaluate",
    "load_checkpoint",
    "prepare",
    "train",
    "training_data",
    "training_terms",
]



@dataclass(frozen=True, eq=False)
class PreparedPair:
    """One training pair as arrays (Habitat poses, OpenCV n*d planes, float64).

    q_init (4,), t_init (3,): the given initial pose; q_gt (4,) w >= 0, t_gt (3,): ground truth;
    R_gt (3, 3), tcv_gt (3,): ground truth in OpenCV form (for the metrics); true_p1, true_p2 (m, 3):
    the true planes of the true correspondences; det_p1, det_p2 (k, 3): the detected planes of the true
    correspondences among them; cand_p1, cand_p2 (c, 3): the candidate matches (what a refiner sees);
    all at most 50 rows. planes1 (K1, 3), planes2 (K2, 3), app1 (K1, E), app2 (K2, E): every detected
    plane and its embedding; det_matches (k, 2): the true correspondences as detection indices.
    """

    q_init: np.ndarray
    t_init: np.ndarray
    q_gt: np.ndarray
    t_gt: np.ndarray
    R_gt: np.ndarray
    tcv_gt: np.ndarray
    true_p1: np.ndarray
    true_p2: np.ndarray
    det_p1: np.ndarray
    det_p2: np.ndarray
    cand_p1: np.ndarray
    cand_p2: np.ndarray
    planes1: np.ndarray
    planes2: np.ndarray
    app1: np.ndarray
    app2: np.ndarray
    det_matches: np.ndarray


def _pairs_nd(ps1, ps2, matches) -> tuple[np.ndarray, np.ndarray]:
    m = np.asarray(matches, dtype=np.int64).reshape(-1, 2)[:NUM_QUERIES]
    return (planes_to_nd(ps1.normals[m[:, 0]], ps1.offsets[m[:, 0]]),
            planes_to_nd(ps2.normals[m[:, 1]], ps2.offsets[m[:, 1]]))


def prepare(items) -> list[PreparedPair]:
    """``PreparedPair``s of ``PairItem``s (from ``planegeom.synth.generate`` or ``load_dataset``)."""
    out = []
    for i, item in enumerate(items):
        pr, gt = getattr(item, "problem", None), getattr(item, "gt", None)
        if pr is None or gt is None:
            raise ValueError(f"items: item {i} is not a PairItem (no .problem / .gt)")
        for name, ps in (("planes1", pr.planes1), ("planes2", pr.planes2)):
            if ps.embeddings is None:
                raise ValueError(f"items: item {i} has no appearance embeddings in problem.{name}")
        t_init, q_init = pose_to_official(pr.initial)
        t_gt, q_gt = pose_to_official(gt.pose)
        true_p1, true_p2 = _pairs_nd(gt.planes1, gt.planes2, gt.gt_matches)
        det_p1, det_p2 = _pairs_nd(pr.planes1, pr.planes2, gt.matches)
        cand_p1, cand_p2 = _pairs_nd(pr.planes1, pr.planes2, pr.matches)
        out.append(PreparedPair(
            q_init, t_init, q_gt, t_gt, gt.pose.R.copy(), gt.pose.t.copy(), true_p1, true_p2, det_p1, det_p2,
            cand_p1, cand_p2, pr.planes1.to_nd(), pr.planes2.to_nd(), np.asarray(pr.planes1.embeddings, dtype=np.float64),
            np.asarray(pr.planes2.embeddings, dtype=np.float64), np.asarray(gt.matches, dtype=np.int64).reshape(-1, 2)))
    if not out:
        raise ValueError("items: empty")
    return out


# ---------------------------------------------------------------------------------------- batching
def _stack(rows, dtype) -> torch.Tensor:
    return torch.as_tensor(np.stack(rows), dtype=dtype)


def _padded(a_list, b_list, dtype) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Correspondence lists (m_b, 3) padded to (B, M, 3) with the plane z = 1, and the counts (B,)."""
    counts = [len(a) for a in a_list]
    M = max(counts)
    p1 = np.tile([0.0, 0.0, 1.0], (len(a_list), M, 1))
    p2 = p1.copy()
    for b, (a, c) in enumerate(zip(a_list, b_list)):
        p1[b, :len(a)], p2[b, :len(c)] = a, c
    return torch.as_tensor(p1, dtype=dtype), torch.as_tensor(p2, dtype=dtype), torch.tensor(counts)


def _padded_views(batch, dtype):
    """(p1 (B, K1, 3), p2, app1 (B, K1, E), app2, valid1 (B, K1), valid2, matches (B, K1, K2) bool)."""
    B = len(batch)
    K1, K2 = max(len(p.planes1) for p in batch), max(len(p.planes2) for p in batch)
    E = batch[0].app1.shape[1]
    p1, p2 = np.tile([0.0, 0.0, 1.0], (B, K1, 1)), np.tile([0.0, 0.0, 1.0], (B, K2, 1))
    a1, a2 = np.zeros((B, K1, E)), np.zeros((B, K2, E))
    v1, v2 = np.zeros((B, K1), bool), np.zeros((B, K2), bool)
    gt = np.zeros((B, K1, K2), bool)
    for b, p in enumerate(batch):
        n1, n2 = len(p.planes1), len(p.planes2)
        p1[b, :n1], p2[b, :n2], a1[b, :n1], a2[b, :n2] = p.planes1, p.planes2, p.app1, p.app2
        v1[b, :n1], v2[b, :n2] = True, True
        gt[b, p.det_matches[:, 0], p.det_matches[:, 1]] = True
    t = lambda x: torch.as_tensor(x, dtype=dtype)
    return t(p1), t(p2), t(a1), t(a2), torch.as_tensor(v1), torch.as_tensor(v2), torch.as_tensor(gt)


def training_terms(model: NopeSAC, batch: list[PreparedPair], config: TrainConfig, family: str, rng: np.random.Generator,
                   *, refine: bool) -> dict:
    """The weighted loss terms (name -> scalar tensor) of one iteration on ``batch`` (model in training mode).

    ``rng`` draws the AIM's random poses. ``init_*`` entries are detached (logged, not optimised).
    """
    head, matcher = model.pose_head, model.matcher
    dtype = next(model.parameters()).dtype
    w_ref, w_pp = FAMILY_WEIGHTS[family]
    q_init, t_init = _stack([p.q_init for p in batch], dtype), _stack([p.t_init for p in batch], dtype)
    q_gt, t_gt = _stack([p.q_gt for p in batch], dtype), _stack([p.t_gt for p in batch], dtype)
    terms = {}
    with torch.no_grad():
        l_t, l_q = losses.pose_loss(q_init, t_init, q_gt, t_gt)
    terms["init_trans"], terms["init_rot"] = l_t, l_q
    q_rand, t_rand = losses.random_poses(config.random_pose_batch, rng, dtype=dtype)  # drawn either way: same batches
    if head.uses_aim:
        terms.update(losses.reconstruction_loss(head, q_init, t_init, "rec_init"))
        terms.update(losses.reconstruction_loss(head, q_rand, t_rand, "rec_random"))

    seen = [b for b, p in enumerate(batch) if len(p.planes1) and len(p.planes2)]  # a view without planes has no transport
    if seen:
        p1, p2, a1, a2, v1, v2, gt = _padded_views([batch[b] for b in seen], dtype)
        match = matcher(a1, a2, p1, p2, q_gt[seen], t_gt[seen], v1, v2)
        terms.update(losses.matching_loss(match.log_assignment, gt, v1, v2))

    if refine:
        aim = head.aim(q_init, t_init)
        aim_given = AimOutput(aim.q_used, aim.q_used, t_init, aim.feat_rot, aim.feat_trans)
        # without the AIM the start pose is the given one, so the two runs would be one run twice
        starts = (("given", aim_given), ("rec", aim)) if head.uses_aim else (("given", aim_given),)
        for planes, weight in (("true", w_ref), ("det", w_pp)):
            keep = [b for b, p in enumerate(batch) if len(getattr(p, f"{planes}_p1"))]
            if not keep:
                continue
            idx = torch.tensor(keep)
            r1, r2, m = _padded([getattr(batch[b], f"{planes}_p1") for b in keep], [getattr(batch[b], f"{planes}_p2") for b in keep], dtype)
            for init, a in starts:
                sub = AimOutput(a.q_used[idx], a.q[idx], a.t[idx], a.feat_rot[idx], a.feat_trans[idx])
                out = head.refine(sub, r1, r2, m)
                terms.update(losses.refinement_loss(out, q_gt[idx], t_gt[idx], weight, f"ref_{planes}_{init}_"))
    return terms


def _optimised(terms: dict) -> torch.Tensor:
    return losses.total({k: v for k, v in terms.items() if not k.startswith("init_")})


def evaluate(model: NopeSAC, pairs: list[PreparedPair], config: TrainConfig, family: str) -> dict:
    """Validation metrics: median rotation (deg) and translation (m) errors of the initial pose and of each
    fusion (eval mode, candidate matches, as the refiners run) and ``objective``, the mean training
    objective in training mode (no gradient; random poses from a fixed seed)."""
    if not pairs:
        raise ValueError("pairs: empty")
    was_training = model.training
    head = model.pose_head
    dtype = next(model.parameters()).dtype
    metrics = {}
    try:
        with torch.no_grad():
            model.eval()
            poses = {name: ([], []) for name in FUSIONS}
            for start in range(0, len(pairs), 64):
                chunk = pairs[start:start + 64]
                q0, t0 = _stack([p.q_init for p in chunk], dtype), _stack([p.t_init for p in chunk], dtype)
                if max(len(p.cand_p1) for p in chunk):
                    c1, c2, m = _padded([p.cand_p1 for p in chunk], [p.cand_p2 for p in chunk], dtype)
                else:
                    c1 = c2 = torch.zeros(len(chunk), 0, 3, dtype=dtype)
                    m = torch.zeros(len(chunk), dtype=torch.long)
                out = head(q0, t0, c1, c2, m)
                for name in FUSIONS:
                    q, t = out.poses[name]
                    poses[name][0].append(q.double().numpy())
                    poses[name][1].append(t.double().numpy())
            R_gt, t_gt = np.stack([p.R_gt for p in pairs]), np.stack([p.tcv_gt for p in pairs])
            init = pose_from_official(np.stack([p.t_init for p in pairs]), np.stack([p.q_init for p in pairs]), normalize=True)
            rows = {"init": init}
            for name in FUSIONS:
                rows[name] = pose_from_official(np.concatenate(poses[name][1]), np.concatenate(poses[name][0]), normalize=True)
            for name, pose in rows.items():
                metrics[f"{name}_rot_med_deg"] = float(np.median(rotation_error_deg(pose.R, R_gt)))
                metrics[f"{name}_trans_med_m"] = float(np.median(translation_error_m(pose.t, t_gt)))
            model.train()
            total, count = 0.0, 0
            for start in range(0, len(pairs), config.batch_size):
                chunk = pairs[start:start + config.batch_size]
                terms = training_terms(model, chunk, config, family, np.random.default_rng([config.seed, 2**31 - 1, start]), refine=True)
                total += float(_optimised(terms)) * len(chunk)
                count += len(chunk)
            metrics["objective"] = total / count
    finally:
        model.train(was_training)
    return metrics


# ---------------------------------------------------------------------------------------- checkpoints
@dataclass(frozen=True, eq=False)
class Checkpoint:
    """A training checkpoint: model (NopeSAC with the config's widths, float32), config, family,
    iteration (completed), optimizer_state (the current stage's AdamW state_dict), metrics (list of
    dicts), best_objective."""

    model: NopeSAC
    config: TrainConfig
    family: str
    iteration: int
    optimizer_state: dict
    metrics: list
    best_objective: float


def _save_checkpoint(path: Path, model, config, family, iteration, optimizer, metrics, best) -> None:
    with atomic_write(path, "wb", name="out_dir") as f:
        torch.save({"planegeom_train_format": TRAIN_FORMAT, "config": config.to_dict(), "family": family,
                    "iteration": int(iteration), "model": {k: v.detach().clone() for k, v in model.state_dict().items()},
                    "optimizer": optimizer.state_dict(), "metrics": json.dumps(metrics), "best_objective": float(best)}, f)


def _write_metrics(path: Path, metrics: list) -> None:
    """``metrics.jsonl``, one JSON line per row, rewritten whole (atomically): it always holds exactly the
    rows of the run so far, and after a resume those of its checkpoint (no rows past it, none twice)."""
    write_text(path, "".join(json.dumps(row) + "\n" for row in metrics), name="out_dir")


def load_checkpoint(path) -> Checkpoint:
    """Read a checkpoint written by ``train`` (``weights_only=True``); ValueError naming the path when it is not one."""
    obj = read_weights(path)
    if not isinstance(obj, dict) or obj.get("planegeom_train_format") != TRAIN_FORMAT:
        raise ValueError(f"{path}: not a planegeom training checkpoint (expected format {TRAIN_FORMAT!r})")
    config = TrainConfig.from_dict(obj["config"])
    model = config.build_model()
    try:
        model.load_state_dict(obj["model"], strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{path}: the weights do not fit the stored config ({str(exc).splitlines()[0]})") from None
    return Checkpoint(model, config, str(obj["family"]), int(obj["iteration"]), obj["optimizer"], json.loads(obj["metrics"]),
                      float(obj["best_objective"]))


def _optimizer(model: NopeSAC, config: TrainConfig) -> torch.optim.AdamW:
    """AdamW with weight decay on every parameter but the LayerNorms' (detectron2's WEIGHT_DECAY_NORM = 0)."""
    norm, other = [], []
    for module in model.modules():
        for p in module.parameters(recurse=False):
            (norm if isinstance(module, torch.nn.LayerNorm) else other).append(p)
    return torch.optim.AdamW([{"params": other, "weight_decay": config.weight_decay},
                              {"params": norm, "weight_decay": 0.0}], lr=config.lr)


def _stage_at(config: TrainConfig, iteration: int):
    """(stage index, iteration within the stage) of global iteration ``iteration`` (0-based)."""
    start = 0
    for k, s in enumerate(config.stages):
        if iteration < start + s.iterations:
            return k, iteration - start
        start += s.iterations
    raise ValueError(f"iteration: {iteration} is past the schedule's {config.iterations} iterations")


def _lr(config: TrainConfig, stage: int, local: int) -> float:
    return config.lr * 0.1 ** sum(local >= s for s in config.stages[stage].lr_steps)


# ---------------------------------------------------------------------------------------- data
_PREPARED_FORMAT = "planegeom-nopesac-prepared-1"
_FIELDS = [f.name for f in dataclasses.fields(PreparedPair)]


def _save_prepared(path: Path, pairs: list[PreparedPair], meta: dict) -> None:
    with atomic_write(path, "wb", name="out_dir") as f:
        torch.save({"format": _PREPARED_FORMAT, "meta": json.dumps(meta),
                    "fields": {f: [torch.from_numpy(np.array(getattr(p, f))) for p in pairs] for f in _FIELDS}}, f)


def _load_prepared(path: Path, meta: dict) -> list[PreparedPair]:
    obj = read_weights(path)
    if not isinstance(obj, dict) or obj.get("format") != _PREPARED_FORMAT or json.loads(obj["meta"]) != meta:
        raise ValueError(f"{path}: not a cached pair set of {meta} (delete it to regenerate)")
    cols = obj["fields"]
    return [PreparedPair(**{f: cols[f][i].numpy() for f in _FIELDS}) for i in range(len(cols[_FIELDS[0]]))]


def training_data(config: TrainConfig, family: str, out_dir: Path, *, workers: int = 1, progress: bool = True):
    """(train, val) ``PreparedPair`` lists; the pairs are generated once and cached in ``out_dir`` as
    ``{preset}-seed{seed}-n{count}.pt`` (the prepared arrays only, read with ``weights_only=True``)."""
    from planegeom.synth import DATA_VERSION, generate

    def one(n, seed):
        pairs = []
        n_real = round(n * config.realistic_share)
        for preset, count in ((f"{family}-train", n - n_real), (f"{family}-realistic-train", n_real)):
            if not count:
                continue
            path = out_dir / f"{preset}-seed{seed}-n{count}.pt"
            meta = {"preset": preset, "seed": seed, "n": count, "data_version": DATA_VERSION}
            if path.is_file():
                pairs.extend(_load_prepared(path, meta))
            else:
                made = prepare(generate(preset, count, seed, workers=workers, progress=progress))
                _save_prepared(path, made, meta)
                pairs.extend(made)
        return pairs

    return one(config.train_pairs, config.data_seed), one(config.val_pairs, config.data_seed + 1)


# ---------------------------------------------------------------------------------------- the loop
class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C (SIGINT) during ``train``: the iteration under way was finished and saved to ``checkpoint``
    (``last.pt``); ``iteration`` is the number of completed iterations. A KeyboardInterrupt, so code that
    catches ``Exception`` does not swallow it; str() is the message for the user."""

    def __init__(self, iteration: int, checkpoint: Path):
        self.iteration, self.checkpoint = iteration, Path(checkpoint)
        super().__init__(f"training interrupted after iteration {iteration}; checkpoint saved to {self.checkpoint} "
                         f"(continue with --resume, or resume=True)")


class _InterruptFlag:
    """Turns the first SIGINT into a flag the loop reads between iterations (a second one interrupts at
    once); installed only in the main thread, where Python delivers signals."""

    def __init__(self):
        self.raised = False
        self._previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum, frame):
        if self.raised:
            raise KeyboardInterrupt
        self.raised = True

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        return False


def _output_dir(out_dir) -> Path:
    """``out_dir`` as a Path, created if needed; ValueError naming it when it cannot hold the run's files."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out_dir: {str(out)!r} exists and is not a folder; give a folder for the run")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"out_dir: cannot create the folder {str(out)!r} ({exc.strerror or exc})") from None
    check_output_path(out / "config.json", "out_dir")
    return out


@dataclass(frozen=True, eq=False)
class TrainResult:
    """model: the trained NopeSAC (last iteration); iteration: completed iterations; metrics: the log;
    out_dir: where the checkpoints are; seconds: wall time of this call."""

    model: NopeSAC
    iteration: int
    metrics: list
    out_dir: Path
    seconds: float


def train(config: TrainConfig, preset: str, out_dir, *, data=None, resume: bool = False, max_iterations: int | None = None,
          threads: int | None = 1, workers: int = 1, progress: bool = True) -> TrainResult:
    """Train ``config`` on the family of ``preset`` (e.g. ``mp3d-like``), writing to ``out_dir``.

    data: optional (train, val) lists of ``PairItem`` or ``PreparedPair`` (default: ``training_data``);
    resume: continue from ``out_dir/last.pt`` (its config and family must equal these); max_iterations:
    stop after this many iterations in total (the schedule is unchanged, so a later resume continues
    it); threads: torch threads (None leaves torch's setting); workers: processes generating the data.
    Same config, data and seed give the same weights, with or without interruptions.

    Ctrl-C (SIGINT) in the loop finishes the iteration under way, saves ``last.pt`` and raises
    ``TrainingInterrupted`` (a second Ctrl-C interrupts at once, keeping the previous checkpoint).
    ``metrics.jsonl`` is rewritten whole at every log line, so after a resume it holds exactly the
    checkpoint's rows and then the new ones.
    """
    if not isinstance(config, TrainConfig):
        raise ValueError(f"config: expected a TrainConfig, got {type(config).__name__}")
    family = family_of(preset)
    if max_iterations is not None and (isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1):
        raise ValueError(f"max_iterations: expected a positive integer or None, got {max_iterations!r}")
    if threads is not None:
        torch.set_num_threads(threads)
    out_dir = _output_dir(out_dir)
    t_start = time.perf_counter()
    last_path, best_path = out_dir / "last.pt", out_dir / "best.pt"

    if resume:
        ck = load_checkpoint(last_path)
        if ck.config != config or ck.family != family:
            raise ValueError(f"resume: {last_path} was trained with config {ck.config.name!r} on {ck.family!r}, which "
                             f"differs from the requested {config.name!r} on {family!r}")
        model, start, metrics, best = ck.model, ck.iteration, ck.metrics, ck.best_objective
    else:
        if last_path.exists():
            raise ValueError(f"out_dir: {out_dir} already holds a run (last.pt); pass resume=True or use another directory")
        torch.manual_seed(config.seed)
        model = config.build_model()
        start, metrics, best = 0, [], math.inf
        write_text(out_dir / "config.json", json.dumps({"family": family, **config.to_dict()}, indent=2), name="out_dir")
    model.train()

    if data is None:
        train_pairs, val_pairs = training_data(config, family, out_dir, workers=workers, progress=progress)
    else:
        train_pairs, val_pairs = (list(d) if d and isinstance(d[0], PreparedPair) else prepare(d) for d in data)
    stop = config.iterations if max_iterations is None else min(config.iterations, max_iterations)

    optimizer, stage_of_optimizer = None, None
    if start < config.iterations:
        stage_of_optimizer = _stage_at(config, start)[0]
        optimizer = _optimizer(model, config)
        if resume and ck.optimizer_state and _stage_at(config, max(start - 1, 0))[0] == stage_of_optimizer:
            optimizer.load_state_dict(ck.optimizer_state)

    from tqdm import tqdm

    bar = tqdm(total=stop, initial=min(start, stop), desc=f"train {config.name}", unit="it", disable=not progress, smoothing=0.05)
    window: dict = {}
    metrics_path = out_dir / "metrics.jsonl"
    _write_metrics(metrics_path, metrics)  # on resume: the checkpoint's rows, none past it
    it = start
    interrupted = None
    try:
        with _InterruptFlag() as sigint:
            for it in range(start, stop):
                stage, local = _stage_at(config, it)
                if stage != stage_of_optimizer:
                    optimizer, stage_of_optimizer = _optimizer(model, config), stage
                for group in optimizer.param_groups:
                    group["lr"] = _lr(config, stage, local)
                rng = np.random.default_rng([config.seed, it])
                idx = rng.choice(len(train_pairs), size=min(config.batch_size, len(train_pairs)), replace=False)
                terms = training_terms(model, [train_pairs[i] for i in idx], config, family, rng, refine=config.stages[stage].refine)
                loss = _optimised(terms)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"iteration {it}: the loss is not finite ({float(loss)}); terms: "
                                             + ", ".join(f"{k} {float(v):.4g}" for k, v in terms.items()))
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                optimizer.step()
                for k, v in terms.items():
                    window.setdefault(k, []).append(float(v.detach()))
                window.setdefault("loss", []).append(float(loss.detach()))
                done = it + 1
                bar.update(1)
                bar.set_postfix(stage=config.stages[stage].name, loss=f"{float(loss.detach()):.3f}")
                if done % config.log_every == 0 or done == stop:
                    row = {"iteration": done, "stage": config.stages[stage].name, "lr": _lr(config, stage, local),
                           "seconds": round(time.perf_counter() - t_start, 1), **{k: float(np.mean(v)) for k, v in window.items()}}
                    window = {}
                    metrics.append(row)
                    _write_metrics(metrics_path, metrics)
                if done % config.eval_every == 0 or done == config.iterations:
                    val = {"iteration": done, "validation": evaluate(model, val_pairs, config, family)}
                    metrics.append(val)
                    _write_metrics(metrics_path, metrics)
                    if val["validation"]["objective"] < best:
                        best = val["validation"]["objective"]
                        _save_checkpoint(best_path, model, config, family, done, optimizer, metrics, best)
                if done % config.checkpoint_every == 0 or done == stop or sigint.raised:
                    _save_checkpoint(last_path, model, config, family, done, optimizer, metrics, best)
                if sigint.raised:
                    interrupted = TrainingInterrupted(done, last_path)
                    break
            else:
                it = max(stop, start)
    finally:
        bar.close()
    if interrupted is not None:
        raise interrupted
    if it >= config.iterations:
        save_weights(model, out_dir / "weights.pt", config.to_dict())
    return TrainResult(model, it, metrics, out_dir, time.perf_counter() - t_start)
