"""The noise-aware MAP pose (planegeom.plane_map): objective, gradient, recovery, priors, invariances, inputs."""

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from scipy.spatial.transform import Rotation

import planegeom as pg
from planegeom import validate
from planegeom.camera import MP3D_UP_AXIS
from planegeom.plane_map import PlaneMapOptions, plane_map, plane_map_objective
from planegeom.solvers.upright import rotation_about_axis
from tests.strategies import exact_correspondences, rng_of, seeds, unit_vectors, well_spread_normals

UPRIGHT = PlaneMapOptions(upright_axis=MP3D_UP_AXIS)


def _turned(rng, R, deg):
    return Rotation.from_rotvec(np.radians(deg) * unit_vectors(rng)).as_matrix() @ R


def _noisy(rng, M, normal_deg=3.0, offset_m=0.05, wrong=0):
    """A rank-3 pair with Gaussian plane noise on both views, ``wrong`` of its matches shuffled."""
    R, t, _, _, _, _ = exact_correspondences(rng, 1)
    n1 = well_spread_normals(rng, M)
    d1 = rng.uniform(1.0, 4.0, M)
    n2 = n1 @ R.T
    d2 = d1 + n2 @ t
    keep = d2 > 0.3
    n1, d1, n2, d2 = n1[keep], d1[keep], n2[keep], d2[keep]
    noise = lambda n: n + np.radians(normal_deg) * rng.standard_normal(n.shape)
    n1 = noise(n1)
    n2 = noise(n2)
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    d1 = np.abs(d1 + offset_m * rng.standard_normal(d1.shape)) + 0.05
    d2 = np.abs(d2 + offset_m * rng.standard_normal(d2.shape)) + 0.05
    if wrong:
        idx = rng.choice(len(d2), size=min(wrong, len(d2)), replace=False)
        n2[idx] = unit_vectors(rng, (len(idx),))
        d2[idx] = rng.uniform(0.5, 5.0, len(idx))
    return R, t, n1, d1, n2, d2


def _left(R, i, h):
    e = np.zeros(3)
    e[i] = h
    return Rotation.from_rotvec(e).as_matrix() @ R


# --- the objective -------------------------------------------------------------------------------


def test_zero_residual_and_zero_gradient_at_ground_truth():
    rng = rng_of(1)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 6)
    for level in (1e-3, 1.0, 3.0):
        for o in (PlaneMapOptions(), PlaneMapOptions(offset_normal_coupling=True), PlaneMapOptions(outlier_prior=0.0)):
            F, g = plane_map_objective(R, t, R, t, n1, d1, n2, d2, level, options=o)
            assert np.all(np.abs(g) < 1e-9 / level**2), (level, g)
            # the pose is the minimiser: any small move raises F
            for i in range(3):
                assert plane_map_objective(_left(R, i, 1e-4), t, R, t, n1, d1, n2, d2, level, options=o)[0] > F
                assert plane_map_objective(R, t + 1e-4 * np.eye(3)[i], R, t, n1, d1, n2, d2, level, options=o)[0] > F


@pytest.mark.parametrize("options", [PlaneMapOptions(), PlaneMapOptions(offset_normal_coupling=True),
                                     PlaneMapOptions(outlier_prior=0.0), PlaneMapOptions(outlier_prior=0.5)])
@settings(max_examples=20)
@given(seed=seeds)
def test_gradient_matches_finite_differences(options, seed):
    rng = rng_of(seed)
    R_gt, t_gt, n1, d1, n2, d2 = _noisy(rng, 7, normal_deg=8.0, offset_m=0.2, wrong=2)
    R0, t0 = _turned(rng, R_gt, 15.0), t_gt + rng.normal(0, 0.5, 3)
    R, t = _turned(rng, R_gt, 6.0), t_gt + rng.normal(0, 0.2, 3)
    level = rng.uniform(0.5, 3.0)
    F, g = plane_map_objective(R, t, R0, t0, n1, d1, n2, d2, level, options=options)
    h = 1e-6
    fd = np.empty(6)
    for i in range(3):
        fd[i] = (plane_map_objective(_left(R, i, h), t, R0, t0, n1, d1, n2, d2, level, options=options)[0]
                 - plane_map_objective(_left(R, i, -h), t, R0, t0, n1, d1, n2, d2, level, options=options)[0]) / (2 * h)
        e = h * np.eye(3)[i]
        fd[3 + i] = (plane_map_objective(R, t + e, R0, t0, n1, d1, n2, d2, level, options=options)[0]
                     - plane_map_objective(R, t - e, R0, t0, n1, d1, n2, d2, level, options=options)[0]) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-5 * (1 + np.abs(fd).max()))


def test_objective_is_batched():
    rng = rng_of(2)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 5, batch=(2, 3))
    R0 = np.stack([[_turned(rng, R[i, j], 10) for j in range(3)] for i in range(2)])
    F, g = plane_map_objective(R, t, R0, t, n1, d1, n2, d2, np.full((2, 3), 0.5))
    assert F.shape == (2, 3) and g.shape == (2, 3, 6)
    F11, g11 = plane_map_objective(R[1, 1], t[1, 1], R0[1, 1], t[1, 1], n1[1, 1], d1[1, 1], n2[1, 1], d2[1, 1], 0.5)
    np.testing.assert_allclose(F[1, 1], F11, rtol=1e-12)
    np.testing.assert_allclose(g[1, 1], g11, rtol=1e-10, atol=1e-12)


# --- the solver ----------------------------------------------------------------------------------


def test_recovers_exact_data():
    """Exact planes are fitted; with few of them (little evidence that they are exact) nearly."""
    rng = rng_of(3)
    for k in range(24):
        M = 3 + k % 6
        R, t, n1, d1, n2, d2 = exact_correspondences(rng, M)
        if np.linalg.matrix_rank(n2, tol=0.2) < 3:
            continue
        R0, t0 = _turned(rng, R, 20.0), t + rng.normal(0, 0.6, 3)
        res = plane_map(R0, t0, n1, d1, n2, d2)
        tol = 1e-5 if M >= 5 else 0.05
        assert pg.rotation_error_deg(res.R, R) < tol and pg.translation_error_m(res.t, t) < tol, M
        assert res.level < (0.01 if M >= 5 else 0.1) and np.all(res.inlier_prob > 0.99)


def test_memory_grows_linearly_with_the_correspondences():
    """Screening is starts x correspondences: beyond ONE_PLANE_START_LIMIT only the first correspondences
    give one-plane starts, so the peak memory grows with M, not M^2, and exact data stay exact."""
    import tracemalloc

    rng = rng_of(8)
    peaks = []
    for M in (1000, 4000):
        R, t, n1, d1, n2, d2 = exact_correspondences(rng, M)
        R0, t0 = _turned(rng, R, 15.0), t + rng.normal(0, 0.5, 3)
        tracemalloc.start()
        res = plane_map(R0, t0, n1, d1, n2, d2)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert pg.rotation_error_deg(res.R, R) < 1e-5 and pg.translation_error_m(res.t, t) < 1e-5
    assert peaks[1] < 6 * peaks[0], peaks  # linear: about 4 times; M^2: about 16


def test_recovers_exact_data_among_wrong_matches():
    rng = rng_of(4)
    R, t, _, _, _, _ = exact_correspondences(rng, 1)
    n1 = well_spread_normals(rng, 6)
    d1 = rng.uniform(2.0, 4.0, 6)
    n2, d2 = pg.warp_planes(n1, d1, R, t)
    keep = d2 > 0.3
    n1, d1, n2, d2 = n1[keep], d1[keep], n2[keep], d2[keep]
    m = len(d1)
    wn1, wn2 = unit_vectors(rng, (3,)), unit_vectors(rng, (3,))
    N1, N2 = np.concatenate([n1, wn1]), np.concatenate([n2, wn2])
    D1, D2 = np.concatenate([d1, rng.uniform(1, 4, 3)]), np.concatenate([d2, rng.uniform(1, 4, 3)])
    res = plane_map(_turned(rng, R, 12.0), t + rng.normal(0, 0.4, 3), N1, D1, N2, D2)
    assert pg.rotation_error_deg(res.R, R) < 1e-4 and pg.translation_error_m(res.t, t) < 1e-4
    np.testing.assert_array_equal(res.inlier_prob > 0.5, np.arange(m + 3) < m)


def test_no_matches_return_the_initial_pose():
    rng = rng_of(5)
    R0, t0 = _turned(rng, np.eye(3), 30.0), rng.normal(0, 1, 3)
    res = plane_map(R0, t0, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0))
    np.testing.assert_array_equal(res.R, R0)
    np.testing.assert_array_equal(res.t, t0)
    assert res.num_matches == 0 and res.inlier_prob.shape == (0,)
    up = plane_map(R0, t0, np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros(0), options=UPRIGHT)
    np.testing.assert_allclose(up.R @ np.array(MP3D_UP_AXIS), MP3D_UP_AXIS, atol=1e-12)


def test_parallel_normals_leave_the_free_directions_to_the_prior():
    """Rank 1: the rotation about the common normal and the translation across it stay at the initial pose."""
    rng = rng_of(6)
    R, t, _, _, _, _ = exact_correspondences(rng, 1)
    n1 = np.tile(unit_vectors(rng), (4, 1))
    d1 = np.array([1.0, 2.0, 3.0, 4.5])
    n2, d2 = pg.warp_planes(n1, d1, R, t)
    if np.any(d2 < 0.2):
        n1, n2, d2 = -n1, -n2, None
        d1 = np.array([1.0, 2.0, 3.0, 4.5])
        n2, d2 = pg.warp_planes(n1, d1, R, t)
    assert np.all(d2 > 0.2)
    R0, t0 = _turned(rng, R, 25.0), t + rng.normal(0, 0.7, 3)
    res = plane_map(R0, t0, n1, d1, n2, d2)
    n = n2[0]
    np.testing.assert_allclose(res.R @ n1[0], n, atol=1e-6)                       # the normal is matched
    omega = Rotation.from_matrix(res.R @ R0.T).as_rotvec()
    assert abs(omega @ n) < 1e-6                                                 # no turn about it
    np.testing.assert_allclose(np.cross(res.t - t0, n), 0.0, atol=1e-6)          # t moves only along it
    np.testing.assert_allclose(d1 + n @ res.t, d2, atol=1e-6)


def test_noise_level_is_estimated():
    rng = rng_of(7)
    levels = []
    for _ in range(40):
        R, t, n1, d1, n2, d2 = _noisy(rng, 10, normal_deg=10.0, offset_m=0.2)   # level 2 in the default units
        levels.append(plane_map(_turned(rng, R, 10.0), t + rng.normal(0, 0.5, 3), n1, d1, n2, d2).level)
    assert 1.4 < np.median(levels) < 2.8


def _initial_pose(rng, R, t):
    """The regression initialiser's error model of DESIGN.md (lognormal magnitudes, MP3D medians)."""
    return _turned(rng, R, min(rng.lognormal(np.log(11.16), 1.145), 180.0)), t + rng.lognormal(np.log(0.69), 0.947) * unit_vectors(rng)


@pytest.mark.parametrize("wrong", [0, 1])
def test_beats_the_initial_pose_and_the_closed_form_on_noisy_pairs(wrong):
    rng = rng_of(8)
    err = {"initial": [], "closed form": [], "map": []}
    for _ in range(150):
        R, t, n1, d1, n2, d2 = _noisy(rng, 6, normal_deg=5.0, offset_m=0.1, wrong=wrong)
        R0, t0 = _initial_pose(rng, R, t)
        cf = pg.solvers.relpose_closed_form(n1, d1, n2, d2, R0=R0, t0=t0)
        res = plane_map(R0, t0, n1, d1, n2, d2)
        for k, (Rx, tx) in (("initial", (R0, t0)), ("closed form", (cf.R, cf.t)), ("map", (res.R, res.t))):
            err[k].append((pg.rotation_error_deg(Rx, R), pg.translation_error_m(tx, t)))
    med = {k: np.median(np.array(v), axis=0) for k, v in err.items()}
    assert np.all(med["map"] < 0.6 * med["initial"]), med
    assert np.all(med["map"] < 0.9 * med["closed form"]), med


@settings(max_examples=25)
@given(seed=seeds)
def test_invariant_to_the_camera_frames(seed):
    """Turning camera 1's frame by Q1 and camera 2's by Q2 turns the answer the same way."""
    rng = rng_of(seed)
    R, t, n1, d1, n2, d2 = _noisy(rng, 6, normal_deg=4.0, offset_m=0.1, wrong=1)
    R0, t0 = _turned(rng, R, 10.0), t + rng.normal(0, 0.4, 3)
    Q1, Q2 = (Rotation.random(random_state=rng).as_matrix() for _ in range(2))
    a = plane_map(R0, t0, n1, d1, n2, d2)
    b = plane_map(Q2 @ R0 @ Q1.T, Q2 @ t0, n1 @ Q1.T, d1, n2 @ Q2.T, d2)
    np.testing.assert_allclose(b.R, Q2 @ a.R @ Q1.T, atol=1e-7)
    np.testing.assert_allclose(b.t, Q2 @ a.t, atol=1e-7)
    np.testing.assert_allclose(b.level, a.level, rtol=1e-6)


@settings(max_examples=15)
@given(seed=seeds)
def test_upright_variant_stays_upright_and_is_invariant_to_a_common_turn(seed):
    rng = rng_of(seed)
    axis = np.array(MP3D_UP_AXIS)
    R = rotation_about_axis(axis, rng.uniform(-np.pi, np.pi))
    t = rng.normal(0, 1.5, 3)
    n1 = well_spread_normals(rng, 6)
    d1 = rng.uniform(2.0, 5.0, 6)
    n2, d2 = pg.warp_planes(n1, d1, R, t)
    keep = d2 > 0.3
    n1, d1, n2, d2 = n1[keep], d1[keep], n2[keep], d2[keep]
    R0, t0 = _turned(rng, R, 10.0), t + rng.normal(0, 0.4, 3)
    a = plane_map(R0, t0, n1, d1, n2, d2, options=UPRIGHT)
    np.testing.assert_allclose(a.R @ axis, axis, atol=1e-9)
    assert pg.rotation_error_deg(a.R, R) < 1e-4 and pg.translation_error_m(a.t, t) < 1e-4
    Q = Rotation.random(random_state=rng).as_matrix()
    o = dataclasses.replace(UPRIGHT, upright_axis=tuple(Q @ axis))
    b = plane_map(Q @ R0 @ Q.T, Q @ t0, n1 @ Q.T, d1, n2 @ Q.T, d2, options=o)
    np.testing.assert_allclose(b.R, Q @ a.R @ Q.T, atol=1e-7)
    np.testing.assert_allclose(b.t, Q @ a.t, atol=1e-7)


def test_each_pair_is_solved_alone_whatever_the_batch():
    """Batched with other pairs (other correspondence counts, other padding) a pair gets the same bytes."""
    rng = rng_of(9)
    pairs = []
    for M in (0, 1, 2, 5, 9, 13, 25):
        R, t, n1, d1, n2, d2 = _noisy(rng, max(M, 1), normal_deg=6.0, offset_m=0.15, wrong=M // 4)
        m = min(M, len(d1))
        pairs.append((_turned(rng, R, 15.0), t + rng.normal(0, 0.5, 3), n1[:m], d1[:m], n2[:m], d2[:m]))
    M = max(len(p[3]) for p in pairs) + 3
    def padded(i):
        x = [p[i] for p in pairs]
        fill = {2: [0, 0, 1.0], 4: [0, 0, 1.0], 3: 1.0, 5: 1.0}[i]
        return np.stack([np.concatenate([a, np.tile(fill, (M - len(a), 1)).reshape((M - len(a),) + a.shape[1:])])
                         for a in x])
    valid = np.stack([np.arange(M) < len(p[3]) for p in pairs])
    for o in (PlaneMapOptions(), UPRIGHT):
        batch = plane_map(np.stack([p[0] for p in pairs]), np.stack([p[1] for p in pairs]), padded(2), padded(3),
                          padded(4), padded(5), valid, options=o)
        for b, p in enumerate(pairs):
            one = plane_map(*p, options=o)
            assert np.array_equal(one.R, batch.R[b]) and np.array_equal(one.t, batch.t[b]), b
            assert one.level == batch.level[b] and one.start == batch.start[b]
            np.testing.assert_array_equal(one.inlier_prob, batch.inlier_prob[b, : len(p[3])])


@settings(max_examples=40)
@given(seed=seeds)
def test_never_returns_nan_or_a_non_rotation(seed):
    """Hostile correspondence sets: opposite normals, duplicated planes, huge and tiny offsets, far-off starts."""
    rng = rng_of(seed)
    M = int(rng.integers(1, 9))
    n1 = unit_vectors(rng, (M,))
    kind = rng.integers(4)
    n2 = -n1 if kind == 0 else (np.tile(n1[:1], (M, 1)) if kind == 1 else unit_vectors(rng, (M,)))
    d1 = 10.0 ** rng.uniform(-3, 3, M)
    d2 = 10.0 ** rng.uniform(-3, 3, M)
    R0 = Rotation.random(random_state=rng).as_matrix()
    t0 = rng.normal(0, 10.0 ** rng.uniform(-2, 2), 3)
    for o in (PlaneMapOptions(), UPRIGHT, PlaneMapOptions(outlier_prior=0.0)):
        res = plane_map(R0, t0, n1, d1, n2, d2, options=o)
        assert np.all(np.isfinite(res.R)) and np.all(np.isfinite(res.t)) and np.isfinite(res.level)
        validate.rotations(res.R, "R")
        assert np.all((res.inlier_prob >= 0) & (res.inlier_prob <= 1))


def test_bad_inputs_name_the_argument():
    rng = rng_of(10)
    R, t, n1, d1, n2, d2 = exact_correspondences(rng, 4)
    with pytest.raises(ValueError, match="n1"):
        plane_map(R, t, 2 * n1, d1, n2, d2)
    with pytest.raises(ValueError, match="d2"):
        plane_map(R, t, n1, d1, n2, -d2)
    with pytest.raises(ValueError, match="R0"):
        plane_map(2 * R, t, n1, d1, n2, d2)
    with pytest.raises(ValueError, match="t0"):
        plane_map(R, t[:2], n1, d1, n2, d2)
    with pytest.raises(ValueError, match="correspondences"):
        plane_map(R, t, n1, d1[:3], n2, d2)
    with pytest.raises(ValueError, match="valid"):
        plane_map(R, t, n1, d1, n2, d2, np.ones(4))
    with pytest.raises(ValueError, match="options"):
        plane_map(R, t, n1, d1, n2, d2, options=pg.RansacOptions())
    with pytest.raises(ValueError, match="level"):
        plane_map_objective(R, t, R, t, n1, d1, n2, d2, 0.0)
    for field, value in (("normal_noise_deg", 0.0), ("offset_noise_m", -1.0), ("outlier_prior", 1.0),
                         ("outlier_prior", float("nan")), ("level_shrink", 1.5), ("level_start", 50.0),
                         ("iterations", 0), ("max_starts", 1), ("upright_axis", (0.0, 0.0, 2.0)),
                         ("offset_normal_coupling", 1), ("rotation_prior_dof", 0.0),
                         ("level_prior_dof", -1.0), ("level_prior_dof", True)):
        with pytest.raises(ValueError, match=field):
            PlaneMapOptions(**{field: value})


@pytest.mark.parametrize("options", [PlaneMapOptions(iterations=200), PlaneMapOptions(iterations=200, upright_axis=None,
                                                                                      offset_normal_coupling=True)])
def test_the_solution_is_a_stationary_point_of_the_objective(options):
    """At convergence the pose zeroes the gradient of F at the level it ends at."""
    rng = rng_of(11)
    for _ in range(5):
        R, t, n1, d1, n2, d2 = _noisy(rng, 8, normal_deg=4.0, offset_m=0.08)
        R0, t0 = _initial_pose(rng, R, t)
        res = plane_map(R0, t0, n1, d1, n2, d2, options=options)
        _, g = plane_map_objective(res.R, res.t, R0, t0, n1, d1, n2, d2, res.level, options=options)
        _, g0 = plane_map_objective(R0, t0, R0, t0, n1, d1, n2, d2, res.level, options=options)
        assert np.abs(g).max() < 1e-6 * max(1.0, np.abs(g0).max()), (g, g0)
