"""Every refiner that runs on planes alone gives a problem the same bytes alone, in any batch, at any position."""

import dataclasses

import numpy as np
import pytest

import planegeom as pg
from bench.memory import plane_only_refiners
from planegeom.synth import RandomPairsConfig, random_pairs


def _problems():
    """Problems of 0 to 20 matches: noisy with half outliers, exact, rank 1 and 2, a duplicated plane."""
    problems = []
    for k, M in enumerate((0, 1, 2, 3, 5, 8, 20)):
        cfg = RandomPairsConfig(num_planes=M, outlier_ratio=0.5, normal_noise_deg=2.0, offset_noise_m=0.05)
        problems += random_pairs(2, cfg, seed=k).problems()
    exact = random_pairs(2, RandomPairsConfig(num_planes=6), seed=11).problems()
    problems += exact
    p = exact[0]
    for rank in (1, 2):   # every view-1 normal one of `rank` directions, view-2 planes warped exactly
        n1, d1 = p.planes1.normals.copy(), p.planes1.offsets
        n1[:] = n1[np.arange(len(n1)) % rank]
        R, t = p.initial.R, p.initial.t
        n2 = n1 @ R.T
        d2 = d1 + n2 @ t
        keep = d2 > 0.1
        problems.append(dataclasses.replace(p, planes1=pg.PlaneSet(n1[keep], d1[keep]), planes2=pg.PlaneSet(n2[keep], d2[keep]),
                                            matches=np.stack([np.arange(keep.sum())] * 2, axis=1)))
    problems.append(dataclasses.replace(p, matches=np.concatenate([p.matches, p.matches[:2]])))  # repeated matches
    return problems


def _fingerprint(r: pg.RefineResult):
    arrays = [r.pose.R, r.pose.t]
    if r.hypotheses is not None:
        arrays += [r.hypotheses.R, r.hypotheses.t]
    if r.scores is not None:
        arrays += list(r.scores)
    for x in (r.inliers, r.matches):
        if x is not None:
            arrays.append(x)
    return [np.asarray(a).tobytes() for a in arrays], r.status, r.iterations


@pytest.mark.parametrize("name", plane_only_refiners())
def test_refine_equals_refine_batch_byte_for_byte(name):
    refiner = pg.refiners.get(name)
    problems = _problems()
    if refiner.slow:
        problems = problems[7:10]
    alone = [_fingerprint(refiner.refine(p)) for p in problems]
    rng = np.random.default_rng(0)
    for trial in range(2):
        order = rng.permutation(len(problems))
        batch = refiner.refine_batch([problems[i] for i in order])
        for i, r in zip(order, batch):
            assert _fingerprint(r) == alone[i], f"{name}: problem {i} differs in a batch (trial {trial})"
    # among copies of itself, after another problem
    k = len(problems) // 2
    batch = refiner.refine_batch([problems[-1], problems[k], problems[k]])
    assert [_fingerprint(r) for r in batch] == [alone[-1], alone[k], alone[k]]


@pytest.mark.parametrize("name", ["closed-form", "ransac-3pl", "oneplane-soft"])
def test_long_match_lists_in_a_batch_padded_past_them(name):
    # 200 matches alone are summed by one code path, padded to 300 in a batch by another: the same bytes
    cfg = RandomPairsConfig(outlier_ratio=0.3, normal_noise_deg=1.0, offset_noise_m=0.02)
    short = random_pairs(1, dataclasses.replace(cfg, num_planes=200), seed=1).problems()[0]
    long = random_pairs(1, dataclasses.replace(cfg, num_planes=300), seed=2).problems()[0]
    refiner = pg.refiners.get(name)
    assert _fingerprint(refiner.refine_batch([long, short])[1]) == _fingerprint(refiner.refine(short))
