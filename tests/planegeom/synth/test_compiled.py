"""Tests of planegeom.synth._compiled: each kernel equals its plain numpy formulation (tests/planegeom/
numpy_reference.py) element by element, on inputs that reach every branch."""

import numpy as np
from hypothesis import given, settings

from planegeom import Pose
from planegeom.synth import _compiled
from planegeom.camera import MP3D_K
from planegeom.camera import scale_intrinsics
from planegeom.synth import RoomConfig, generate_scene
from planegeom.synth.layout import _rectangle
from planegeom.synth.scene import _box_frames
from planegeom.camera import pixel_rays
from planegeom.synth.views import image_overlap
from tests.planegeom.synth import numpy_reference as ref
from tests.strategies import rng_of, rotations, seeds


def _plane_depths(rng, R, t, K, W, H):
    """z-depths (n, H * W) of one random plane seen by cameras a and b = (R, t) a (n, H * W), with holes
    (inf), occluders in b (nearer) and cameras that see the plane's back or nothing."""
    n = len(R)
    rays = pixel_rays(K, (W, H)).reshape(-1, 3)
    normal = rng.normal(size=(n, 3)) * [0.3, 0.3, 1.0]
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    offset = rng.uniform(1.0, 6.0, n)
    with np.errstate(divide="ignore"):
        depth_a = offset[:, None] / (rays @ normal.T).T
    # The same plane in camera b: n_b = R n, d_b = d + (R n) . t
    normal_b = np.einsum("nij,nj->ni", R, normal)
    offset_b = offset + np.einsum("ni,ni->n", normal_b, t)
    with np.errstate(divide="ignore"):
        depth_b = offset_b[:, None] / (rays @ normal_b.T).T
    for d in (depth_a, depth_b):
        d[~(d > 0)] = np.inf
        d[rng.random(d.shape) < 0.1] = np.inf
    depth_b[rng.random(depth_b.shape) < 0.2] *= 0.5
    return depth_a, depth_b


@given(seed=seeds)
@settings(max_examples=20, deadline=None)
def test_seen_counts_equal_the_numpy_formula(seed):
    rng = rng_of(seed)
    W, H = 32, 24
    K = scale_intrinsics(MP3D_K, (W, H))
    n = 12
    R = rotations(rng, (n,))
    R[: n // 2] = np.eye(3) + 0.0                       # half small motions, half arbitrary rotations
    t = rng.normal(scale=0.5, size=(n, 3))
    depth_a, depth_b = _plane_depths(rng, R, t, K, W, H)
    expected = ref.seen_counts(depth_a, depth_b, R, t, K, W, H)
    assert expected.max() > 0 and expected.min() < W * H
    out = np.empty(n, dtype=np.int64)
    rays = pixel_rays(K, (W, H)).reshape(-1, 3)
    _compiled.seen_counts(depth_a, depth_b, R, t, rays, K[0, 0], K[0, 2], K[1, 1], K[1, 2], W, H, 0.03, 0.02, out)
    np.testing.assert_array_equal(out, expected)
    # image_overlap averages both ways, for any memory layout of its inputs
    Rt = np.swapaxes(R, -1, -2)
    back = -np.einsum("nij,nj->ni", Rt, t)
    both = 0.5 * (expected / (W * H) + ref.seen_counts(depth_b, depth_a, Rt, back, K, W, H) / (W * H))
    pose = Pose(np.asfortranarray(R), t)
    overlap = image_overlap(np.asfortranarray(depth_a.reshape(n, H, W)), depth_b.reshape(n, H, W), pose, K)
    np.testing.assert_array_equal(overlap, both)


@given(seed=seeds)
@settings(max_examples=10, deadline=None)
def test_free_space_equals_the_numpy_formula(seed):
    rng = rng_of(seed)
    s = generate_scene(rng, RoomConfig(l_shape_probability=0.5, furniture_count_range=(2, 12)))
    lo, hi = s.footprint.min(axis=0) - 0.5, s.footprint.max(axis=0) + 0.5
    X = np.concatenate([rng.uniform(lo, hi, (400, 2)), rng.uniform(-0.2, s.ceiling_height + 0.2, (400, 1))], axis=1)
    for m in (0.0, 0.4):
        expected = ref.free_space(s, X, m)
        assert expected.any() and not expected.all()
        np.testing.assert_array_equal(s.free_space(X, m), expected)
        np.testing.assert_array_equal(s.free_space(X.reshape(20, 20, 3), m), expected.reshape(20, 20))


def test_free_points_keep_the_euclidean_distance_to_a_box():
    # One 2 m x 1 m x 0.8 m box rotated 30 degrees in a 20 m room: each point (higher above the floor
    # than its distance to the box) is free for margins below that distance and not above.
    yaw = np.radians(30.0)
    u, v = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    box = _rectangle([1.0, 2.0], u, 1.0, 0.5)
    frames = _box_frames(box[None], np.array([0.8]))
    ring = np.array([[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]])
    centre = np.r_[1.0, 2.0, 0.4]
    points = np.array([centre + np.r_[1.3 * u, 0.3],               # 0.3 m beyond the short face
                       centre + np.r_[1.3 * u + 0.9 * v, 0.3],     # diagonal to a vertical edge: 0.5 m
                       centre + np.r_[0.0, 0.0, 0.9],              # 0.5 m above the top
                       centre + np.r_[1.3 * u + 0.9 * v, 0.6]])    # diagonal to a top corner
    distance = np.array([0.3, 0.5, 0.5, np.sqrt(0.09 + 0.16 + 0.04)])
    np.testing.assert_allclose(ref.box_signed_distance(points, box[None], [0.8])[:, 0], distance, atol=1e-12)
    # inside: minus the distance to the nearest face (the top and bottom, 0.4 m)
    np.testing.assert_allclose(ref.box_signed_distance(centre[None], box[None], [0.8]), [[-0.4]], atol=1e-12)
    for below, expected in ((True, True), (False, False)):
        for p, d in zip(points, distance):
            out = np.empty(1, dtype=bool)
            _compiled.free_points(p[None], ring, 10.0, d - 1e-9 if below else d + 1e-9, *frames, out)
            assert out[0] == expected, (p, d)
    out = np.empty(1, dtype=bool)
    _compiled.free_points(centre[None], ring, 10.0, 0.0, *frames, out)       # inside the box
    assert not out[0]


@given(seed=seeds)
@settings(max_examples=20, deadline=None)
def test_hit_depths_equal_the_numpy_formula(seed):
    rng = rng_of(seed)
    B, N, P = 5, 300, 7
    pid = rng.integers(-1, P, (B, N))
    height = rng.normal(size=B * P)                    # both signs: cameras on either side of a plane
    m = rng.normal(size=(3, B * P))
    for views in (1, B):
        cam = np.concatenate([rng.normal(size=(views, N, 2)), np.ones((views, N, 1))], axis=-1)
        depth, valid = np.empty((B, N)), np.empty((B, N), dtype=bool)
        rejected = _compiled.hit_depths(pid, cam, height, m, P, depth, valid)
        expected_depth, expected_valid = ref.hit_depths(pid, cam, height, m, P)
        np.testing.assert_array_equal(valid, expected_valid)
        np.testing.assert_array_equal(depth, expected_depth)
        assert rejected == np.count_nonzero(~expected_valid) and 0 < rejected < B * N


@given(seed=seeds)
@settings(max_examples=20, deadline=None)
def test_plane_pixel_counts_equal_bincount(seed):
    rng = rng_of(seed)
    n, N, Q = 4, 200, 9
    pid = rng.integers(-1, Q, (n, N)).astype(rng.choice([np.int32, np.int64]))
    pid[0] = -1                                        # an image without any plane
    out = np.empty((n, Q), dtype=np.int64)
    _compiled.plane_pixel_counts(pid, out)
    np.testing.assert_array_equal(out, ref.plane_pixel_counts(pid, Q))
    assert out[0].sum() == 0 and out.sum() == np.count_nonzero(pid >= 0)


@given(seed=seeds)
@settings(max_examples=30, deadline=None)
def test_common_indices_equal_intersect1d(seed):
    rng = rng_of(seed)
    a = np.flatnonzero(rng.random(40) < rng.uniform(0, 1))
    b = np.flatnonzero(rng.random(40) < rng.uniform(0, 1))
    out = np.empty((min(len(a), len(b)), 2), dtype=np.int64)
    k = _compiled.common_indices(a, b, out)
    np.testing.assert_array_equal(out[:k], ref.common_indices(a, b).reshape(-1, 2))


@given(seed=seeds)
@settings(max_examples=30, deadline=None)
def test_fragment_mask_equals_the_numpy_formula(seed):
    rng = rng_of(seed)
    parent = rng.random((24, 32)) < rng.uniform(0.05, 1.0)
    parent[0, 0] = True                                # at least one pixel
    for k in (0, int(rng.integers(np.count_nonzero(parent))), np.count_nonzero(parent) - 1):
        phi = rng.uniform(0.0, 2.0 * np.pi)
        out = np.empty_like(parent)
        _compiled.fragment_mask(parent, k, float(np.cos(phi)), float(np.sin(phi)), out)
        expected = ref.fragment_mask(parent, k, phi)
        np.testing.assert_array_equal(out, expected)
        y, x = divmod(int(np.flatnonzero(parent)[k]), 32)
        assert out[y, x]                               # the line's own pixel is kept


@given(seed=seeds)
@settings(max_examples=20, deadline=None)
def test_cannot_overlap_equals_the_numpy_formula(seed):
    from planegeom.synth.views import views_cannot_overlap

    rng = rng_of(seed)
    W, H = 16, 12
    K = scale_intrinsics(MP3D_K, (W, H))
    lo = rng.uniform(-6.0, -1.0, 3)
    box = np.stack([lo, lo + rng.uniform(2.0, 10.0, 3)])
    n = 200
    c1 = rng.uniform(box[0], box[1], (n, 3))
    c2 = c1 + rng.normal(scale=2.0, size=(n, 3))
    R1, R2 = rotations(rng, (n,)), rotations(rng, (n,))
    R2[: n // 4] = R1[: n // 4]                          # a quarter with one orientation, moved apart
    expected = ref.cannot_overlap(R1, c1, R2, c2, K, W, H, box)
    assert 0 < expected.sum() < n
    got = views_cannot_overlap(Pose(R1, c1), Pose(np.asfortranarray(R2), c2), K, (W, H), box)
    np.testing.assert_array_equal(got, expected)
