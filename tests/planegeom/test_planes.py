"""Tests of planegeom.planes: PlaneSet, warp_planes, canonical_planes, normal_rank."""

import numpy as np
import pytest
from hypothesis import given

from planegeom.planes import DEFAULT_RANK_TOL, PlaneSet, canonical_planes, normal_rank, warp_planes
from tests.strategies import offsets, rng_of, rotations, seeds, translations, unit_vectors, well_spread_normals

I3 = np.eye(3)


def tangent_basis(n):
    """Two unit vectors (..., 3) orthogonal to n and to each other."""
    helper = np.where(np.abs(n[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    u = np.cross(n, helper)
    u /= np.linalg.norm(u, axis=-1, keepdims=True)
    return u, np.cross(n, u)


def points_on_planes(rng, n, d, k):
    """k points (..., M, k, 3) on each plane n . X = d."""
    u, v = tangent_basis(n)
    a, b = rng.normal(0.0, 3.0, n.shape[:-1] + (k, 1)), rng.normal(0.0, 3.0, n.shape[:-1] + (k, 1))
    return (d[..., None, None] * n[..., None, :] + a * u[..., None, :] + b * v[..., None, :])


# ----------------------------------------------------------------------------- warp_planes


@given(seeds)
def test_warp_then_inverse_warp_is_identity(seed):
    rng = rng_of(seed)
    n, d = unit_vectors(rng, (6,)), rng.uniform(-4.0, 4.0, 6)  # signed offsets
    R, t = rotations(rng), translations(rng)
    n2, d2 = warp_planes(n, d, R, t)
    n1, d1 = warp_planes(n2, d2, R.T, -R.T @ t)
    np.testing.assert_allclose(n1, n, atol=1e-14)
    np.testing.assert_allclose(d1, d, atol=1e-12)


@given(seeds)
def test_warped_planes_contain_warped_points(seed):
    rng = rng_of(seed)
    n, d = unit_vectors(rng, (5,)), offsets(rng, (5,))
    R, t = rotations(rng), translations(rng)
    X1 = points_on_planes(rng, n, d, 4)  # (5, 4, 3)
    np.testing.assert_allclose(np.einsum("mi,mki->mk", n, X1), d[:, None] * np.ones((1, 4)), atol=1e-12)
    X2 = X1 @ R.T + t
    n2, d2 = warp_planes(n, d, R, t)
    np.testing.assert_allclose(np.linalg.norm(n2, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(np.einsum("mi,mki->mk", n2, X2), d2[:, None] * np.ones((1, 4)), atol=1e-11)


def test_warp_formula_on_known_case():
    """n' = R n and d' = d + n' . t, signed: a plane behind the translated camera gets d' < 0."""
    c = np.sqrt(0.5)
    R = np.array([[c, -c, 0.0], [c, c, 0.0], [0.0, 0.0, 1.0]])  # 45 degrees about z
    n2, d2 = warp_planes([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], [1.0, 2.0], R, [0.0, 0.0, -3.0])
    np.testing.assert_allclose(n2, [[c, c, 0.0], [0.0, 0.0, 1.0]], atol=1e-15)
    np.testing.assert_allclose(d2, [1.0, -1.0], atol=1e-15)


@given(seeds)
def test_warp_broadcasts_over_poses(seed):
    rng = rng_of(seed)
    n, d = unit_vectors(rng, (4,)), offsets(rng, (4,))
    R, t = rotations(rng, (3,)), translations(rng, (3,))
    n2, d2 = warp_planes(n, d, R, t)
    assert n2.shape == (3, 4, 3) and d2.shape == (3, 4)
    for b in range(3):
        nb, db = warp_planes(n, d, R[b], t[b])
        np.testing.assert_allclose(n2[b], nb, atol=1e-15)
        np.testing.assert_allclose(d2[b], db, atol=1e-14)
    nb, db = warp_planes(np.broadcast_to(n, (3, 4, 3)), np.broadcast_to(d, (3, 4)), R, t)
    np.testing.assert_allclose(nb, n2, atol=1e-15)
    np.testing.assert_allclose(db, d2, atol=1e-14)


def test_warp_float32_accepted():
    rng = rng_of(3)
    n = unit_vectors(rng, (4,)).astype(np.float32)
    n2, d2 = warp_planes(n, np.ones(4, np.float32), rotations(rng).astype(np.float32), np.zeros(3, np.float32))
    assert n2.dtype == np.float64 and d2.dtype == np.float64


# ----------------------------------------------------------------------------- canonical_planes


@given(seeds)
def test_canonical_planes(seed):
    rng = rng_of(seed)
    n, d = unit_vectors(rng, (2, 5)), rng.uniform(-4.0, 4.0, (2, 5))
    nc, dc = canonical_planes(n, d)
    assert nc.shape == n.shape and dc.shape == d.shape
    assert np.all(dc >= 0)
    np.testing.assert_allclose(np.abs(dc), np.abs(d), atol=0)
    # The same plane: every point of the input plane lies on the output plane.
    X = points_on_planes(rng, n, d, 3)
    np.testing.assert_allclose(np.einsum("bmi,bmki->bmk", nc, X), np.repeat(dc[..., None], 3, axis=-1), atol=1e-11)
    # Positive offsets are left alone and the result is a fixed point.
    pos = d > 0
    np.testing.assert_array_equal(nc[pos], n[pos])
    n2, d2 = canonical_planes(nc, dc)
    np.testing.assert_array_equal(n2, nc)
    np.testing.assert_array_equal(d2, dc)


def test_canonical_planes_float32():
    nc, dc = canonical_planes(np.array([[0.0, 0.0, 1.0]], np.float32), np.array([-2.0], np.float32))
    np.testing.assert_array_equal(nc, [[0.0, 0.0, -1.0]])
    np.testing.assert_array_equal(dc, [2.0])


# ----------------------------------------------------------------------------- normal_rank


def coplanar_normals(rng, M, axis):
    """M >= 2 unit normals orthogonal to ``axis``, spread over the half circle."""
    u, v = tangent_basis(axis)
    theta = (np.arange(M) + rng.uniform(-0.2, 0.2, M)) * np.pi / M
    sign = rng.choice([-1.0, 1.0], (M, 1))
    return sign * (np.cos(theta)[:, None] * u + np.sin(theta)[:, None] * v)


@given(seeds)
def test_normal_rank_on_constructed_sets(seed):
    rng = rng_of(seed)
    M = int(rng.integers(3, 9))
    axis = unit_vectors(rng)
    n3 = well_spread_normals(rng, M)
    n2 = coplanar_normals(rng, M, axis)
    n1 = rng.choice([-1.0, 1.0], (M, 1)) * axis  # parallel and antiparallel
    assert normal_rank(n3) == 3
    assert normal_rank(n2) == 2
    assert normal_rank(n1) == 1
    batch = normal_rank(np.stack([n3, n2, n1]))
    assert batch.shape == (3,)
    np.testing.assert_array_equal(batch, [3, 2, 1])


def test_normal_rank_of_empty_and_zero_weight_sets():
    assert normal_rank(np.zeros((0, 3))) == 0
    assert normal_rank(I3, weights=np.zeros(3)) == 0
    assert normal_rank(I3, valid=np.zeros(3, bool)) == 0
    np.testing.assert_array_equal(normal_rank(np.zeros((2, 0, 3))), [0, 0])


@given(seeds)
def test_normal_rank_invariant_to_rotation(seed):
    rng = rng_of(seed)
    M = 6
    sets = np.stack([well_spread_normals(rng, M), coplanar_normals(rng, M, unit_vectors(rng)),
                     np.repeat(unit_vectors(rng)[None], M, axis=0)])
    G = rotations(rng, (3,))
    rotated = sets @ np.swapaxes(G, -1, -2)
    np.testing.assert_array_equal(normal_rank(rotated), normal_rank(sets))
    np.testing.assert_array_equal(normal_rank(rotated), [3, 2, 1])


@given(seeds)
def test_normal_rank_weights_and_valid(seed):
    rng = rng_of(seed)
    axis = unit_vectors(rng)
    n = np.concatenate([coplanar_normals(rng, 4, axis), axis[None]])  # rank 3 only with the last row
    assert normal_rank(n) == 3
    w = rng.uniform(0.5, 2.0, 5)
    assert normal_rank(n, weights=w) == 3
    w[-1] = 0.0
    assert normal_rank(n, weights=w) == 2
    keep = np.array([True, False, False, False, True])
    assert normal_rank(n, valid=keep) == 2
    keep[-1] = False
    assert normal_rank(n, valid=keep) == 1
    assert normal_rank(n, weights=np.ones(5), valid=np.zeros(5, bool)) == 0


@pytest.mark.parametrize("ratio, expected", [(0.9 * DEFAULT_RANK_TOL, 1), (1.1 * DEFAULT_RANK_TOL, 2)])
def test_normal_rank_threshold(ratio, expected):
    """Two unit normals at angle a have singular values in ratio tan(a / 2)."""
    a = 2.0 * np.arctan(ratio)
    rng = rng_of(5)
    G = rotations(rng)
    n = np.array([[0.0, 0.0, 1.0], [np.sin(a), 0.0, np.cos(a)]]) @ G.T
    assert normal_rank(n) == expected
    assert normal_rank(n, tol=ratio * 0.5) == 2
    assert normal_rank(n, tol=ratio * 2.0) == 1


def test_normal_rank_float32():
    assert normal_rank(I3.astype(np.float32), weights=np.ones(3, np.float32)) == 3


# ----------------------------------------------------------------------------- PlaneSet


@given(seeds)
def test_planeset_from_nd_to_nd_round_trip(seed):
    rng = rng_of(seed)
    n, d = unit_vectors(rng, (2, 4)), offsets(rng, (2, 4))
    p = n * d[..., None]
    ps = PlaneSet.from_nd(p)
    np.testing.assert_allclose(ps.normals, n, atol=1e-15)
    np.testing.assert_allclose(ps.offsets, d, atol=1e-14)
    np.testing.assert_allclose(ps.to_nd(), p, atol=1e-14)
    np.testing.assert_allclose(PlaneSet(n, d).to_nd(), p, atol=0)


def test_planeset_fields_and_len():
    rng = rng_of(0)
    n, d = unit_vectors(rng, (4,)), offsets(rng, (4,))
    masks = rng.random((4, 6, 8)) > 0.5
    emb = rng.standard_normal((4, 16))
    ps = PlaneSet(n, d, masks, emb)
    assert len(ps) == 4
    assert ps.masks.dtype == np.bool_ and ps.embeddings.dtype == np.float64
    for a in (ps.normals, ps.offsets, ps.masks, ps.embeddings):
        assert not a.flags.writeable
    d[0] = 100.0
    assert ps.offsets[0] != 100.0
    ps2 = PlaneSet.from_nd(ps.to_nd(), masks=masks, embeddings=emb)
    np.testing.assert_array_equal(ps2.masks, masks)
    np.testing.assert_array_equal(ps2.embeddings, emb)
    assert len(PlaneSet(np.zeros((0, 3)), np.zeros(0))) == 0
    batched = PlaneSet(unit_vectors(rng, (2, 3)), offsets(rng, (2, 3)), rng.random((2, 3, 2, 2)) > 0.5,
                       rng.standard_normal((2, 3, 5)))
    assert len(batched) == 3


def test_planeset_trusted_is_the_checked_set_read_only():
    rng = rng_of(2)
    n, d = unit_vectors(rng, (4,)), offsets(rng, (4,))
    masks, emb = rng.random((4, 3, 5)) > 0.5, rng.standard_normal((4, 8))
    checked, trusted = PlaneSet(n, d, masks, emb), PlaneSet.trusted(n, d, masks, emb)
    for name in ("normals", "offsets", "masks", "embeddings"):
        a, b = getattr(checked, name), getattr(trusted, name)
        assert a.tobytes() == b.tobytes() and a.dtype == b.dtype and not b.flags.writeable
    assert PlaneSet.trusted(n, d).masks is None and len(PlaneSet.trusted(n, d)) == 4


def test_planeset_take():
    rng = rng_of(1)
    ps = PlaneSet(unit_vectors(rng, (4,)), offsets(rng, (4,)), rng.random((4, 3, 3)) > 0.5,
                  rng.standard_normal((4, 8)))
    sub = ps.take([3, 1])
    np.testing.assert_array_equal(sub.normals, ps.normals[[3, 1]])
    np.testing.assert_array_equal(sub.offsets, ps.offsets[[3, 1]])
    np.testing.assert_array_equal(sub.masks, ps.masks[[3, 1]])
    np.testing.assert_array_equal(sub.embeddings, ps.embeddings[[3, 1]])
    sub = ps.take(np.array([True, False, False, True]))
    np.testing.assert_array_equal(sub.offsets, ps.offsets[[0, 3]])
    assert PlaneSet(ps.normals, ps.offsets).take([0]).masks is None


def test_planeset_float32_accepted():
    ps = PlaneSet(I3.astype(np.float32), np.ones(3, np.float32), embeddings=np.ones((3, 2), np.float32))
    assert ps.normals.dtype == np.float64 and ps.offsets.dtype == np.float64


# ----------------------------------------------------------------------------- bad input

_BAD_NORMALS = {
    "zero": np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
    "non-unit": np.array([[0.0, 0.0, 1.1], [0.0, 0.0, 1.0]]),
    "nan": np.array([[np.nan, 0.0, 1.0], [0.0, 0.0, 1.0]]),
    "inf": np.array([[np.inf, 0.0, 1.0], [0.0, 0.0, 1.0]]),
    "shape": np.array([[0.0, 1.0], [1.0, 0.0]]),
    "unbatched": np.array([0.0, 0.0, 1.0]),
}
_BAD_ROT = {
    "non-orthonormal": np.diag([1.0, 1.0, 1.1]),
    "reflection": np.diag([1.0, -1.0, 1.0]),
    "nan": np.full((3, 3), np.nan),
    "shape": np.eye(2),
}


@pytest.mark.parametrize("kind", sorted(_BAD_NORMALS))
def test_planeset_bad_normals(kind):
    n = _BAD_NORMALS[kind]
    with pytest.raises(ValueError, match="^normals"):
        PlaneSet(n, np.ones(n.shape[:-1]) if n.ndim > 1 else np.ones(1))


@pytest.mark.parametrize("d", [[1.0, 0.0], [1.0, -1.0], [1.0, np.nan], [1.0, np.inf], [1.0, 1.0, 1.0], [[1.0, 1.0]]])
def test_planeset_bad_offsets(d):
    with pytest.raises(ValueError, match="^offsets"):
        PlaneSet(I3[:2], d)


@pytest.mark.parametrize("masks", [np.ones((2, 4, 4)), np.ones((3, 4, 4), bool), np.ones((2, 4), bool),
                                   np.ones((1, 2, 4, 4), bool)])
def test_planeset_bad_masks(masks):
    with pytest.raises(ValueError, match="^masks"):
        PlaneSet(I3[:2], np.ones(2), masks=masks)


@pytest.mark.parametrize("emb", [np.ones(2), np.ones((3, 4)), np.full((2, 4), np.nan), np.ones((1, 2, 4))])
def test_planeset_bad_embeddings(emb):
    with pytest.raises(ValueError, match="^embeddings"):
        PlaneSet(I3[:2], np.ones(2), embeddings=emb)


@pytest.mark.parametrize("p", [np.zeros((2, 3)), np.full((1, 3), np.nan), np.ones((2, 2))])
def test_planeset_from_nd_bad_input(p):
    with pytest.raises(ValueError, match="^p"):
        PlaneSet.from_nd(p)


def test_planeset_take_on_batched_set():
    ps = PlaneSet(I3[None], np.ones((1, 3)))
    with pytest.raises(ValueError, match="take"):
        ps.take([0])


@pytest.mark.parametrize("kind", sorted(_BAD_NORMALS))
def test_warp_planes_bad_normals(kind):
    n = _BAD_NORMALS[kind]
    with pytest.raises(ValueError, match="^normals"):
        warp_planes(n, np.ones(n.shape[:-1]) if n.ndim > 1 else np.ones(1), I3, np.zeros(3))


@pytest.mark.parametrize("d", [[1.0, np.nan], [1.0, np.inf], [1.0, 1.0, 1.0], [[1.0, 1.0, 1.0]], 1.0])
def test_warp_planes_bad_offsets(d):
    with pytest.raises(ValueError, match="^offsets"):
        warp_planes(I3[:2], d, I3, np.zeros(3))


def test_warp_planes_offsets_broadcast_over_batch():
    """Offsets (M,) broadcast against normals (B, M, 3), and batched offsets against shared normals."""
    rng = rng_of(4)
    n = unit_vectors(rng, (3, 5))
    d = offsets(rng, (5,))
    R, t = rotations(rng), translations(rng)
    n2, d2 = warp_planes(n, d, R, t)
    n2_loop, d2_loop = warp_planes(n, np.broadcast_to(d, (3, 5)), R, t)
    np.testing.assert_array_equal(n2, n2_loop)
    np.testing.assert_array_equal(d2, d2_loop)
    _, d2b = warp_planes(n[0], np.stack([d, 2 * d]), R, t)
    assert d2b.shape == (2, 5)


@pytest.mark.parametrize("kind", sorted(_BAD_ROT))
def test_warp_planes_bad_rotation(kind):
    with pytest.raises(ValueError, match="^R"):
        warp_planes(I3, np.ones(3), _BAD_ROT[kind], np.zeros(3))


@pytest.mark.parametrize("t", [np.zeros(2), [np.nan, 0.0, 0.0], [0.0, np.inf, 0.0]])
def test_warp_planes_bad_translation(t):
    with pytest.raises(ValueError, match="^t"):
        warp_planes(I3, np.ones(3), I3, t)


def test_warp_planes_batch_mismatch():
    with pytest.raises(ValueError, match=r"R \(2,\), t \(3,\)"):
        warp_planes(I3, np.ones(3), np.broadcast_to(I3, (2, 3, 3)), np.zeros((3, 3)))


def test_warp_planes_keeps_negative_offsets():
    """Offsets may be signed here (unlike PlaneSet); a negative input offset is no error."""
    _, d2 = warp_planes(I3, -np.ones(3), I3, np.zeros(3))
    np.testing.assert_array_equal(d2, -np.ones(3))


@pytest.mark.parametrize("kind", ["zero", "non-unit", "nan", "inf", "shape"])
def test_canonical_planes_bad_normals(kind):
    n = _BAD_NORMALS[kind]
    with pytest.raises(ValueError, match="^normals"):
        canonical_planes(n, np.ones(n.shape[:-1]))


@pytest.mark.parametrize("d", [[1.0, np.nan], [1.0, -np.inf], [1.0, 1.0, 1.0]])
def test_canonical_planes_bad_offsets(d):
    with pytest.raises(ValueError, match="^offsets"):
        canonical_planes(I3[:2], d)


@pytest.mark.parametrize("kind", sorted(_BAD_NORMALS))
def test_normal_rank_bad_normals(kind):
    with pytest.raises(ValueError, match="^normals"):
        normal_rank(_BAD_NORMALS[kind])


@pytest.mark.parametrize("w", [[1.0, -1.0, 1.0], [1.0, np.nan, 1.0], [1.0, 1.0]])
def test_normal_rank_bad_weights(w):
    with pytest.raises(ValueError, match="^weights"):
        normal_rank(I3, weights=w)


@pytest.mark.parametrize("valid", [np.ones(3), np.ones(3, int), np.ones(2, bool)])
def test_normal_rank_bad_valid(valid):
    with pytest.raises(ValueError, match="^valid"):
        normal_rank(I3, valid=valid)


@pytest.mark.parametrize("tol", [0.0, -0.1, np.nan, np.inf, "x"])
def test_normal_rank_bad_tol(tol):
    with pytest.raises(ValueError, match="^tol"):
        normal_rank(I3, tol=tol)
