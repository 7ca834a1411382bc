"""Inference throughput of the paper-size NOPE-SAC pose head on CPU, against torch's own matmul.

Three measures in one run, float32, eval mode, ``torch.no_grad()``, ``threads`` torch threads:

1. **batched**: one ``learned.PoseHead`` call on ``pairs`` pairs of about ``matches`` correspondences
   each (the head computes on the valid rows only), as pairs/s and achieved GFLOP/s;
2. **per-pair loops**: the same pairs one at a time (B = 1), once padded to 50 rows as the official
   inference runs (``num_matches`` = 50, the padding filled with the pair's own planes repeated so
   that every row is a valid one: the layers then execute exactly the official 50 G rows and 51
   scoring rows), and once on the valid rows only;
3. **matmul reference**: ``torch.mm`` of a (rows x 1024) @ (1024 x 1024) float32 product, rows the
   batched run's number of G rows (the 1024-wide G / E_t layers hold ~80 % of the head's FLOPs).

FLOPs are counted analytically from the layers the head executes (``head_flops``): 2 * in * out per
row through each ``nn.Linear`` (one multiply and one add per weight; bias adds, activations and the
plane geometry are not counted), with the rows of each submodule: one per pair for AIM's encoders,
one per valid correspondence for G, E_r, E_t, D_r, D_t, one per valid hypothesis (m + 1) for the
scoring layers, and the shared decoders once per correspondence plus three times per pair (AIM
and the Soft / Avg fusions). It matches ``torch.utils.flop_counter.FlopCounterMode`` exactly on every
submodule (tests/bench/test_learned_throughput.py). The target of the issue is batched GFLOP/s >=
50 % of the matmul reference.

Inputs are ``planegeom.synth.random_pairs`` problems converted to the head's convention (Habitat pose,
OpenCV n*d planes, ``planegeom.adapters``); random weights from a fixed torch seed. Timing: one
warm-up round, then ``repeats`` rounds that visit every measure in turn (``bench.core_throughput``),
median reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planegeom.adapters import planes_to_nd, pose_to_official
from planegeom.pose import Pose
from planegeom.synth import RandomPairsConfig, random_pairs

from .core_throughput import _times

__all__ = ["TARGET_MATMUL_SHARE", "OFFICIAL_ROWS", "LearnedThroughputReport", "head_flops",
           "learned_headline", "run_learned_throughput", "format_learned_report"]

#: the issue's target: batched head GFLOP/s at least this share of the matmul reference
TARGET_MATMUL_SHARE = 0.5
#: rows the official inference pads every pair to (learned.NUM_QUERIES)
OFFICIAL_ROWS = 50

# Which rows each PoseHead submodule sees: per pair, per valid correspondence, per valid hypothesis.
_ROWS_PER_PAIR = ("rot_enc", "trans_enc")
_ROWS_PER_MATCH = ("g_in", "g_out", "e_r", "e_t_in", "e_t_out", "d_r", "d_t")
_ROWS_PER_HYPOTHESIS = ("rot_score_mlp", "rot_score_out", "trans_score_mlp", "trans_score_out")
_SHARED_DECODERS = ("linear_rot", "linear_trans")  # AIM, every hypothesis, Soft and Avg fusion


@dataclass(frozen=True)
class LearnedThroughputReport:
    """Measured throughput of the head (seconds are medians over ``repeats``; FLOPs are Linear FLOPs).

    pairs, loop_pairs: pairs in the batched and in the per-pair runs; counts (pairs,): correspondences
    per pair; threads: torch threads; repeats; batched_s / batched_flops: one batched call;
    padded_loop_s / padded_loop_flops: the per-pair loop padded to 50 rows over the first loop_pairs
    pairs; valid_loop_s / valid_loop_flops: the same loop on the valid rows only; matmul_rows,
    matmul_s: the reference (matmul_rows x 1024) @ (1024 x 1024) product; torch_version.
    """

    pairs: int
    loop_pairs: int
    counts: tuple[int, ...]
    threads: int
    repeats: int
    batched_s: float
    batched_flops: int
    padded_loop_s: float
    padded_loop_flops: int
    valid_loop_s: float
    valid_loop_flops: int
    matmul_rows: int
    matmul_s: float
    torch_version: str

    @property
    def matmul_flops(self) -> int:
        return 2 * self.matmul_rows * 1024 * 1024

    @property
    def batched_gflops(self) -> float:
        return self.batched_flops / self.batched_s / 1e9

    @property
    def matmul_gflops(self) -> float:
        return self.matmul_flops / self.matmul_s / 1e9

    @property
    def matmul_share(self) -> float:
        """Batched head GFLOP/s over the matmul reference's (the issue's target: >= 0.5)."""
        return self.batched_gflops / self.matmul_gflops


def _linear_flops_per_row(module) -> int:
    from torch import nn

    return sum(2 * layer.in_features * layer.out_features for layer in module.modules() if isinstance(layer, nn.Linear))


def head_flops(head, counts) -> dict[str, int]:
    """Linear FLOPs of one eval forward of ``head`` on pairs with ``counts`` correspondences, per submodule.

    head: a ``learned.PoseHead`` (any widths); counts: (B,) non-negative ints, the num_matches of the
    call. Returns {submodule name: FLOPs} (names as ``named_children``; 2 * in * out per Linear per
    row, see the module docstring) plus "total".
    """
    m = np.asarray(counts)
    if m.ndim != 1 or m.size == 0 or not np.issubdtype(m.dtype, np.integer) or np.any(m < 0):
        raise ValueError(f"counts: expected a non-empty 1-D array of non-negative integers, got {counts!r}")
    B, matches = int(m.size), int(m.sum())
    rows = {**{n: B for n in _ROWS_PER_PAIR}, **{n: matches for n in _ROWS_PER_MATCH},
            **{n: matches + B for n in _ROWS_PER_HYPOTHESIS}, **{n: matches + 3 * B for n in _SHARED_DECODERS}}
    out = {}
    for name, module in head.named_children():
        if name not in rows:
            raise ValueError(f"head: submodule {name!r} is not in the FLOP model of bench.learned_throughput")
        out[name] = rows[name] * _linear_flops_per_row(module)
    out["total"] = sum(out.values())
    return out


def _head_inputs(pairs: int, matches: int, spread: int, seed: int):
    """(q (B, 4), t (B, 3), p1, p2 (B, matches + spread, 3), counts (B,)) numpy, the head's convention."""
    rng = np.random.default_rng(seed)
    counts = rng.integers(matches - spread, matches + spread + 1, pairs)
    P = random_pairs(pairs, RandomPairsConfig(num_planes=matches + spread, outlier_ratio=0.3,
                                              normal_noise_deg=3.0, offset_noise_m=0.05), seed=seed)
    t_h, q_h = pose_to_official(Pose(P.R0, P.t0))
    return q_h, t_h, planes_to_nd(P.n1, P.d1), planes_to_nd(P.n2, P.d2), counts


def _check_args(pairs, matches, spread, loop_pairs, repeats, threads) -> None:
    for name, v, low in (("pairs", pairs, 1), ("matches", matches, 1), ("spread", spread, 0),
                         ("loop_pairs", loop_pairs, 1), ("repeats", repeats, 1), ("threads", threads, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
            raise ValueError(f"{name}: expected an integer >= {low}, got {v!r}")
    if matches - spread < 1 or matches + spread > OFFICIAL_ROWS:
        raise ValueError(f"spread: matches +- spread must stay within 1..{OFFICIAL_ROWS}, got {matches} +- {spread}")
    if loop_pairs > pairs:
        raise ValueError(f"loop_pairs: expected at most pairs ({pairs}), got {loop_pairs}")


def run_learned_throughput(*, pairs: int = 512, matches: int = 8, spread: int = 2, loop_pairs: int = 16,
                           repeats: int = 3, threads: int = 1, seed: int = 0) -> LearnedThroughputReport:
    """Time the paper-size head batched, in per-pair loops, and torch's matmul (see the module docstring).

    pairs: pairs in the batched call; matches, spread: each pair has a uniform random number of
    correspondences in matches +- spread (within 1..50); loop_pairs: the first this many pairs are
    also run one at a time; repeats: timed rounds (median); threads: ``torch.set_num_threads``
    during the run (restored after); seed: inputs and weights.
    """
    _check_args(pairs, matches, spread, loop_pairs, repeats, threads)
    import torch

    from learned import PoseHead

    q_np, t_np, p1_np, p2_np, counts = _head_inputs(pairs, matches, spread, seed)
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32)  # noqa: E731
    q, t, p1, p2, m = as_t(q_np), as_t(t_np), as_t(p1_np), as_t(p2_np), torch.as_tensor(counts)
    # Per pair padded to 50 rows with its own planes repeated (all rows valid: the official work load).
    pad_index = [np.arange(OFFICIAL_ROWS) % int(c) for c in counts[:loop_pairs]]
    padded = [(as_t(p1_np[b, idx][None]), as_t(p2_np[b, idx][None])) for b, idx in enumerate(pad_index)]
    full = torch.tensor([OFFICIAL_ROWS])
    rows = int(counts.sum())

    previous_threads = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            head = PoseHead().eval()
            a = torch.randn(rows, 1024)
            w = torch.randn(1024, 1024)

        def batched():
            head(q, t, p1, p2, m)

        def padded_loop():
            for b, (pp1, pp2) in enumerate(padded):
                head(q[b:b + 1], t[b:b + 1], pp1, pp2, full)

        def valid_loop():
            for b in range(loop_pairs):
                head(q[b:b + 1], t[b:b + 1], p1[b:b + 1], p2[b:b + 1], m[b:b + 1])

        def matmul():
            torch.mm(a, w)

        with torch.no_grad():
            times = _times({"batched": batched, "padded": padded_loop, "valid": valid_loop, "matmul": matmul}, repeats)
    finally:
        torch.set_num_threads(previous_threads)

    return LearnedThroughputReport(
        pairs=pairs, loop_pairs=loop_pairs, counts=tuple(int(c) for c in counts), threads=threads, repeats=repeats,
        batched_s=times["batched"][0], batched_flops=head_flops(head, counts)["total"],
        padded_loop_s=times["padded"][0], padded_loop_flops=head_flops(head, [OFFICIAL_ROWS] * loop_pairs)["total"],
        valid_loop_s=times["valid"][0],
        valid_loop_flops=sum(head_flops(head, counts[b:b + 1])["total"] for b in range(loop_pairs)),
        matmul_rows=rows, matmul_s=times["matmul"][0], torch_version=torch.__version__)


def learned_headline(r: LearnedThroughputReport) -> dict[str, str]:
    """The results-record headline: the batched head and the official per-pair loop."""
    return {"batched head": f"{r.pairs / r.batched_s:.0f} pairs/s, {r.batched_gflops:.0f} GFLOP/s "
                            f"({r.matmul_share:.0%} of matmul)",
            "official per-pair loop": f"{r.loop_pairs / r.padded_loop_s:.0f} pairs/s"}


def format_learned_report(r: LearnedThroughputReport) -> str:
    """A small table: pairs/s, GFLOP/s and share of the matmul reference per measure."""
    mean_m = float(np.mean(r.counts))
    lines = [f"NOPE-SAC pose head (paper size, float32, eval, no_grad) on CPU: torch {r.torch_version}, "
             f"{r.threads} thread(s), median of {r.repeats}",
             f"  batched: {r.pairs} pairs, {min(r.counts)}..{max(r.counts)} matches (mean {mean_m:.2f}); "
             f"loops: first {r.loop_pairs} pairs",
             f"  {'measure':<44} {'pairs/s':>9} {'GFLOP/s':>8} {'of matmul':>9}"]
    rows = (("batched head (valid rows)", r.pairs / r.batched_s, r.batched_flops / r.batched_s),
            (f"per-pair loop, padded to {OFFICIAL_ROWS} rows (official)", r.loop_pairs / r.padded_loop_s,
             r.padded_loop_flops / r.padded_loop_s),
            ("per-pair loop, valid rows only", r.loop_pairs / r.valid_loop_s, r.valid_loop_flops / r.valid_loop_s))
    for name, rate, flops in rows:
        lines.append(f"  {name:<44} {rate:9.1f} {flops / 1e9:8.1f} {flops / 1e9 / r.matmul_gflops:8.0%}")
    lines.append(f"  {f'torch.mm ({r.matmul_rows} x 1024) @ (1024 x 1024)':<44} {'':>9} {r.matmul_gflops:8.1f} {1:8.0%}")
    verdict = "met" if r.matmul_share >= TARGET_MATMUL_SHARE else "NOT met"
    lines.append(f"  batched head at {r.matmul_share:.0%} of torch's matmul GFLOP/s: target >= "
                 f"{TARGET_MATMUL_SHARE:.0%} {verdict}; {r.batched_flops / r.pairs / 1e9:.3f} GFLOP per pair batched, "
                 f"{r.padded_loop_flops / r.loop_pairs / 1e9:.3f} padded")
    return "\n".join(lines)
