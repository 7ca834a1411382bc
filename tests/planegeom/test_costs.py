"""Tests of planegeom.costs.plane_costs (paper Eq. (16), the official cost matrices)."""

import numpy as np
import pytest
from hypothesis import given

from planegeom.costs import plane_costs
from planegeom.planes import warp_planes
from tests.strategies import exact_correspondences, offsets, rng_of, rotations, seeds, translations, unit_vectors

I3 = np.eye(3)


def naive_costs(R, t, n1, d1, n2, d2, eps=0.0):
    """Per-element loops: C_r = |R n1 - n2|, C_t = |s n' - d2 n2| with s = (d1 + n'.t) (d1 / (d1 + eps))^2."""
    K, M = R.shape[0], n1.shape[0]
    cr, ct = np.zeros((K, M)), np.zeros((K, M))
    for k in range(K):
        for j in range(M):
            nw = R[k] @ n1[j]
            s = (d1[j] + nw @ t[k]) * (d1[j] / (d1[j] + eps)) ** 2
            cr[k, j] = np.linalg.norm(nw - n2[j])
            ct[k, j] = np.linalg.norm(s * nw - d2[j] * n2[j])
    return cr, ct


def random_problem(rng, K, M):
    R, t = rotations(rng, (K,)), translations(rng, (K,))
    n1, d1 = unit_vectors(rng, (M,)), offsets(rng, (M,))
    n2, d2 = unit_vectors(rng, (M,)), offsets(rng, (M,))
    return R, t, n1, d1, n2, d2


# ----------------------------------------------------------------------------- values


@given(seeds)
def test_zero_at_ground_truth(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 7)
    others_R, others_t = rotations(rng, (3,)), translations(rng, (3,))
    hyp_R = np.concatenate([others_R[:1], R[None], others_R[1:]])
    hyp_t = np.concatenate([others_t[:1], t[None], others_t[1:]])
    cr, ct = plane_costs(hyp_R, hyp_t, n1, d1, n2, d2)
    assert cr.shape == ct.shape == (4, 7)
    np.testing.assert_allclose(cr[1], 0.0, atol=1e-9)
    np.testing.assert_allclose(ct[1], 0.0, atol=1e-9)
    assert np.all(cr >= 0) and np.all(ct >= 0)


@given(seeds)
def test_zero_translation_cost_for_plane_seen_from_other_side(seed):
    """An exact correspondence whose warped offset is negative: view 2 reports it as (-n', -s), the same foot point."""
    rng = rng_of(seed)
    R, t = rotations(rng), translations(rng, scale=4.0)
    n1, d1 = unit_vectors(rng, (40,)), offsets(rng, (40,))
    nw, s = warp_planes(n1, d1, R, t)
    behind = s < -0.3
    if not behind.any():  # rare: make one plane lie between the cameras
        n1[0], d1[0] = -np.linalg.solve(R, t) / np.linalg.norm(t), 0.5 * np.linalg.norm(t)
        nw, s = warp_planes(n1, d1, R, t)
        behind = s < -0.3
    cr, ct = plane_costs(R[None], t[None], n1[behind], d1[behind], -nw[behind], -s[behind])
    np.testing.assert_allclose(cr, 2.0, atol=1e-12)  # the normals are opposite
    np.testing.assert_allclose(ct, 0.0, atol=1e-9)


@given(seeds)
def test_matches_naive_loops(seed):
    rng = rng_of(seed)
    K, M = int(rng.integers(1, 5)), int(rng.integers(1, 7))
    R, t, n1, d1, n2, d2 = random_problem(rng, K, M)
    for eps in (0.0, 1e-5):
        cr, ct = plane_costs(R, t, n1, d1, n2, d2, offset_eps=eps)
        er, et = naive_costs(R, t, n1, d1, n2, d2, eps)
        np.testing.assert_allclose(cr, er, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ct, et, rtol=1e-12, atol=1e-12)


def test_known_values():
    """Identity rotation, t = (0, 0, 1): plane z = 2 moves to z = 3; a view-2 plane x = 1 is far from it."""
    cr, ct = plane_costs(I3[None], np.array([[0.0, 0.0, 1.0]]), [[0.0, 0.0, 1.0]] * 2, [2.0, 2.0],
                         [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], [3.0, 1.0])
    np.testing.assert_allclose(cr, [[0.0, np.sqrt(2.0)]], atol=1e-15)
    np.testing.assert_allclose(ct, [[0.0, np.sqrt(10.0)]], atol=1e-14)


@given(seeds)
def test_offset_eps_scales_warped_offset(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = random_problem(rng, 3, 5)
    d1[0] = 0.05  # the scale matters most for small offsets
    eps = 1e-5
    cr0, ct0 = plane_costs(R, t, n1, d1, n2, d2)
    cr, ct = plane_costs(R, t, n1, d1, n2, d2, offset_eps=eps)
    np.testing.assert_array_equal(cr, cr0)  # the rotation cost does not see the offsets
    nw = np.einsum("kij,mj->kmi", R, n1)
    s = (d1 + np.einsum("kmi,ki->km", nw, t)) * (d1 / (d1 + eps)) ** 2
    expected = np.linalg.norm(s[..., None] * nw - (d2[:, None] * n2)[None], axis=-1)
    np.testing.assert_allclose(ct, expected, rtol=1e-12, atol=1e-12)
    # Exact data: the residual is then |s - d2| = d2 |1 - (d1/(d1+eps))^2| exactly.
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 5)
    _, ct = plane_costs(R[None], t[None], n1, d1, n2, d2, offset_eps=eps)
    np.testing.assert_allclose(ct[0], np.abs(d2 * (1.0 - (d1 / (d1 + eps)) ** 2)), rtol=1e-6, atol=1e-13)


@given(seeds)
def test_invariant_to_rotating_view_two(seed):
    """n2 -> G n2, R -> G R, t -> G t leaves both costs unchanged."""
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = random_problem(rng, 4, 6)
    G = rotations(rng)
    cr, ct = plane_costs(R, t, n1, d1, n2, d2)
    gr, gt = plane_costs(G @ R, t @ G.T, n1, d1, n2 @ G.T, d2)
    np.testing.assert_allclose(gr, cr, atol=1e-12)
    np.testing.assert_allclose(gt, ct, atol=1e-12)


# ----------------------------------------------------------------------------- padding and batches


@given(seeds)
def test_padding_columns_are_zero_and_may_hold_garbage(seed):
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = random_problem(rng, 3, 6)
    valid = np.array([True, False, True, True, False, False])
    n1g, d1g, n2g, d2g = n1.copy(), d1.copy(), n2.copy(), d2.copy()
    n1g[~valid] = 0.0   # zero normals
    n2g[~valid] = 5.0   # non-unit normals
    d1g[~valid] = 0.0   # non-positive offsets
    d2g[~valid] = -3.0
    cr, ct = plane_costs(R, t, n1g, d1g, n2g, d2g, valid)
    np.testing.assert_array_equal(cr[:, ~valid], 0.0)
    np.testing.assert_array_equal(ct[:, ~valid], 0.0)
    er, et = plane_costs(R, t, n1[valid], d1[valid], n2[valid], d2[valid])
    np.testing.assert_allclose(cr[:, valid], er, atol=1e-15)
    np.testing.assert_allclose(ct[:, valid], et, atol=1e-14)


@given(seeds)
def test_batched_equals_loop(seed):
    rng = rng_of(seed)
    B, K, M = 3, 2, 4
    R, t = rotations(rng, (B, K)), translations(rng, (B, K))
    n1, d1 = unit_vectors(rng, (B, M)), offsets(rng, (B, M))
    n2, d2 = unit_vectors(rng, (B, M)), offsets(rng, (B, M))
    valid = rng.random((B, M)) > 0.3
    cr, ct = plane_costs(R, t, n1, d1, n2, d2, valid, offset_eps=1e-5)
    assert cr.shape == ct.shape == (B, K, M)
    for b in range(B):
        er, et = plane_costs(R[b], t[b], n1[b], d1[b], n2[b], d2[b], valid[b], offset_eps=1e-5)
        np.testing.assert_allclose(cr[b], er, atol=1e-15)
        np.testing.assert_allclose(ct[b], et, atol=1e-14)
    # Shared hypotheses broadcast against a batch of problems.
    cr, ct = plane_costs(R[0], t[0], n1, d1, n2, d2)
    assert cr.shape == (B, K, M)
    er, et = plane_costs(R[0], t[0], n1[2], d1[2], n2[2], d2[2])
    np.testing.assert_allclose(ct[2], et, atol=1e-14)


def test_single_pose_and_empty_sets():
    rng = rng_of(2)
    R, t, n1, d1, n2, d2 = random_problem(rng, 1, 3)
    cr, ct = plane_costs(R[0][None], t[0][None], n1, d1, n2, d2)
    assert cr.shape == (1, 3)
    cr, ct = plane_costs(R, t, n1[:0], d1[:0], n2[:0], d2[:0])
    assert cr.shape == ct.shape == (1, 0)
    cr, ct = plane_costs(R[:0], t[:0], n1, d1, n2, d2)
    assert cr.shape == ct.shape == (0, 3)


def test_float32_accepted():
    rng = rng_of(4)
    R, t, n1, d1, n2, d2 = random_problem(rng, 2, 3)
    args32 = [x.astype(np.float32) for x in (R, t, n1, d1, n2, d2)]
    cr, ct = plane_costs(*args32)
    assert cr.dtype == np.float64 and ct.dtype == np.float64
    er, et = plane_costs(*[x.astype(np.float64) for x in args32])
    np.testing.assert_array_equal(cr, er)
    np.testing.assert_array_equal(ct, et)


# ----------------------------------------------------------------------------- bad input


def _good():
    rng = rng_of(0)
    R, t, n1, d1, n2, d2 = random_problem(rng, 2, 3)
    return dict(R=R, t=t, n1=n1, d1=d1, n2=n2, d2=d2)


@pytest.mark.parametrize("R", [
    np.stack([I3, np.diag([1.0, 1.0, 1.1])]),   # not orthonormal
    np.stack([I3, np.diag([-1.0, 1.0, 1.0])]),  # reflection
    np.stack([I3, np.full((3, 3), np.nan)]),
    np.stack([I3, np.diag([1.0, np.inf, 1.0])]),
    np.zeros((2, 3, 2)),
])
def test_bad_rotations(R):
    with pytest.raises(ValueError, match="^R"):
        plane_costs(**{**_good(), "R": R})


def test_rotation_needs_hypothesis_axis():
    with pytest.raises(ValueError, match="^R, t"):
        plane_costs(**{**_good(), "R": I3, "t": np.zeros(3)})


@pytest.mark.parametrize("t", [np.zeros((2, 2)), np.full((2, 3), np.nan), np.zeros((3, 3)), np.zeros(3)])
def test_bad_translations(t):
    with pytest.raises(ValueError, match="^(t|R, t)"):
        plane_costs(**{**_good(), "t": t})


@pytest.mark.parametrize("name", ["n1", "n2"])
@pytest.mark.parametrize("bad", ["zero", "non-unit", "nan", "inf", "shape", "count"])
def test_bad_normals(name, bad):
    args = _good()
    n = args[name].copy()
    if bad == "zero":
        n[1] = 0.0
    elif bad == "non-unit":
        n[1] *= 1.01
    elif bad == "nan":
        n[1, 0] = np.nan
    elif bad == "inf":
        n[1, 0] = np.inf
    elif bad == "shape":
        n = n[:, :2]
    else:
        n = n[:2]
    args[name] = n
    # A count mismatch names both arrays ("d1 and n1 disagree ..."); the others start with the name.
    with pytest.raises(ValueError, match=name if bad == "count" else f"^{name}"):
        plane_costs(**args)


@pytest.mark.parametrize("name", ["d1", "d2"])
@pytest.mark.parametrize("value", [0.0, -1.0, np.nan, np.inf])
def test_bad_offsets(name, value):
    args = _good()
    args[name] = args[name].copy()
    args[name][2] = value
    with pytest.raises(ValueError, match=f"^{name}"):
        plane_costs(**args)


@pytest.mark.parametrize("name", ["d1", "d2"])
def test_offset_count_mismatch(name):
    args = _good()
    args[name] = np.ones(4)
    with pytest.raises(ValueError, match=f"^{name}"):
        plane_costs(**args)


@pytest.mark.parametrize("valid", [np.ones(3), np.ones(3, int), np.ones(4, bool), np.ones((2, 3), bool)[:, :2]])
def test_bad_valid(valid):
    with pytest.raises(ValueError, match="^valid"):
        plane_costs(**_good(), valid=valid)


@pytest.mark.parametrize("eps", [-1e-5, np.nan, np.inf, "x"])
def test_bad_offset_eps(eps):
    with pytest.raises(ValueError, match="^offset_eps"):
        plane_costs(**_good(), offset_eps=eps)


def test_batch_mismatch():
    args = _good()
    rng = rng_of(1)
    args["R"], args["t"] = rotations(rng, (4, 2)), translations(rng, (4, 2))
    args["n1"], args["n2"] = unit_vectors(rng, (3, 3)), unit_vectors(rng, (3, 3))
    with pytest.raises(ValueError, match="do not broadcast"):
        plane_costs(**args)
