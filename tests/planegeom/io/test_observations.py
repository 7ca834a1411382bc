import numpy as np
import pytest

import planegeom as pg
import planegeom.io as pio
from planegeom.io.files import read_npz, write_npz

from .synthetic_pairs import synthetic_observed


def _minimal(seed=0, m1=4, m2=3):
    rng = np.random.default_rng(seed)
    n1 = rng.normal(size=(m1, 3))
    n2 = rng.normal(size=(m2, 3))
    return pio.ObservedPair(pg.PlaneSet(n1 / np.linalg.norm(n1, axis=1, keepdims=True), rng.uniform(1, 3, m1)),
                            pg.PlaneSet(n2 / np.linalg.norm(n2, axis=1, keepdims=True), rng.uniform(1, 3, m2)),
                            pg.MP3D_K, name=f"minimal {seed}")


def _assert_same(a: pio.ObservedPair, b: pio.ObservedPair):
    assert a.name == b.name
    np.testing.assert_array_equal(a.K, b.K)
    for v in (1, 2):
        pa, pb = getattr(a, f"planes{v}"), getattr(b, f"planes{v}")
        np.testing.assert_array_equal(pa.normals, pb.normals)
        np.testing.assert_array_equal(pa.offsets, pb.offsets)
        for field in ("masks", "embeddings"):
            x, y = getattr(pa, field), getattr(pb, field)
            assert (x is None) == (y is None)
            if x is not None:
                np.testing.assert_array_equal(x, y)
    for field in ("matches", "match_scores", "image1", "image2"):
        x, y = getattr(a, field), getattr(b, field)
        assert (x is None) == (y is None), field
        if x is not None:
            np.testing.assert_array_equal(x, y)
    for x, y in ((a.initial, b.initial), (a.truth and a.truth.pose, b.truth and b.truth.pose)):
        assert (x is None) == (y is None)
        if x is not None:
            np.testing.assert_array_equal(x.R, y.R)
            np.testing.assert_array_equal(x.t, y.t)
    if a.truth is not None:
        assert (a.truth.matches is None) == (b.truth.matches is None)


def _full(seed=0):
    pairs, _ = synthetic_observed(1, rgb=True)
    p = pairs[0]
    rng = np.random.default_rng(seed)
    emb = rng.normal(size=(len(p.planes1), 5))
    planes1 = pg.PlaneSet(p.planes1.normals, p.planes1.offsets, p.planes1.masks, emb)
    scores = rng.uniform(0, 1, len(p.matches))
    initial = pg.Pose.from_quat_wxyz([0.9, 0.1, 0.3, 0.2], [0.5, 0.0, 1.0], normalize=True)
    return pio.ObservedPair(planes1, p.planes2, p.K, p.matches, scores, initial, p.image1, p.image2, p.truth, "full")


def test_round_trip_with_everything_and_with_nothing(tmp_path):
    pairs = [_full(), _minimal(1), _minimal(2, m1=0, m2=2)]
    path = tmp_path / "obs.npz"
    pio.save_observations(path, pairs, meta={"source": "test"})
    back = pio.load_observations(path)
    assert len(back) == 3
    for a, b in zip(pairs, back):
        _assert_same(a, b)
    assert pio.file_format(path) == pio.OBSERVATIONS_FORMAT
    assert [p.name for p in pio.load_pairs(path)] == ["full", "minimal 1", "minimal 2"]


def test_same_pairs_same_bytes_and_atomic(tmp_path):
    pairs = [_full(), _minimal(1)]
    pio.save_observations(tmp_path / "a.npz", pairs)
    pio.save_observations(tmp_path / "b.npz", pairs)
    assert (tmp_path / "a.npz").read_bytes() == (tmp_path / "b.npz").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.npz", "b.npz"]


def test_problem_needs_an_initial_pose():
    p = _minimal()
    with pytest.raises(ValueError, match="minimal 0 has no initial pose"):
        p.problem()
    prob = p.problem(pg.Pose.identity())
    assert prob.num_matches == 0
    full = _full()
    assert full.problem().initial is full.initial
    assert full.problem().num_matches == len(full.matches)


@pytest.mark.parametrize("kwargs, message", [
    (dict(matches=np.array([[0, 5]])), "matches: column 1"),
    (dict(match_scores=np.array([0.5])), "match_scores: given without matches"),
    (dict(matches=np.array([[0, 0]]), match_scores=np.array([1.5])), "match_scores"),
    (dict(initial="identity"), "initial: expected an unbatched Pose"),
    (dict(truth=pio.PairTruth(pg.Pose.identity(), np.array([[9, 0]]))), "truth.matches: column 0"),
    (dict(K=np.eye(2)), "K: expected shape"),
    (dict(image1=np.zeros((4, 4), np.float32)), "image1: expected a uint8 image"),
])
def test_bad_pairs_are_refused(kwargs, message):
    p = _minimal()
    fields = dict(planes1=p.planes1, planes2=p.planes2, K=p.K)
    fields.update(kwargs)
    with pytest.raises(ValueError, match=message):
        pio.ObservedPair(**fields)


def _corrupt(tmp_path, key, value):
    path = tmp_path / "obs.npz"
    pio.save_observations(path, [_minimal(0), _full()])
    arrays = read_npz(path, "test")
    if value is None:
        del arrays[key]
    else:
        arrays[key] = value(arrays[key])
    bad = tmp_path / "bad.npz"
    write_npz(bad, arrays)
    return bad


@pytest.mark.parametrize("key, value, message", [
    ("planes1_normals", lambda a: a * 2, r"pair 0 \(minimal 0\): planes1: normals: expected unit vectors"),
    ("planes2_offsets", lambda a: -a, r"pair 0 \(minimal 0\): planes2: offsets: expected positive"),
    ("planes1_count", lambda a: a + 1, "field 'planes1_normals'.*counts add up"),
    ("masks1_shape", lambda a: a + 1, r"pair 0 \(minimal 0\): masks1: 0 bytes do not hold 4 masks of 1 x 1"),
    ("gt_R", lambda a: a * 2, r"pair 1 \(full\): gt: R: not orthonormal"),
    ("matches", lambda a: a + 100, r"pair 1 \(full\): matches: matches: column"),
    ("images", lambda a: a[::-1].copy(), r"pair 1 \(full\): images: not a decodable"),
    ("K", lambda a: a[:1], "field 'K': expected f of shape"),
    ("match_scores", lambda a: a * np.nan, "field 'match_scores' contains NaN"),
    ("gt_pose_given", lambda a: np.zeros_like(a), r"pair 1 \(full\): gt: ground-truth matches without"),
    ("initial_given", None, "field 'initial_given' is missing"),
])
def test_bad_files_name_the_file_pair_and_field(tmp_path, key, value, message):
    bad = _corrupt(tmp_path, key, value)
    with pytest.raises(ValueError, match=message) as info:
        pio.load_observations(bad)
    assert str(info.value).startswith(str(bad))


def test_wrong_or_missing_files(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        pio.load_observations(tmp_path / "none.npz")
    (tmp_path / "junk.npz").write_bytes(b"PK not really")
    with pytest.raises(ValueError, match="not a readable planegeom observation file"):
        pio.load_observations(tmp_path / "junk.npz")
    write_npz(tmp_path / "other.npz", {"format": pio.files.json_array("something/9")})
    with pytest.raises(ValueError, match="format 'something/9'"):
        pio.load_observations(tmp_path / "other.npz")
    assert pio.file_format(tmp_path / "other.npz") == "something/9"
    with pytest.raises(ValueError, match="has format 'something/9'"):
        pio.load_pairs(tmp_path / "other.npz")
    (tmp_path / "text.txt").write_text("hello")
    with pytest.raises(ValueError, match="neither a SparsePlanes JSON nor"):
        pio.file_format(tmp_path / "text.txt")
    with pytest.raises(ValueError, match="at least one"):
        pio.save_observations(tmp_path / "empty.npz", [])
    with pytest.raises(ValueError, match="folder .* does not exist"):
        pio.save_observations(tmp_path / "no" / "such.npz", [_minimal()])


def test_object_arrays_are_never_written(tmp_path):
    with pytest.raises(ValueError, match="object array"):
        write_npz(tmp_path / "x.npz", {"a": np.array([object()])})
