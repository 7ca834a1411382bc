import json

import numpy as np
import pytest

import planegeom as pg
import planegeom.io as pio
from planegeom.adapters import camera_from_habitat, camera_to_habitat

from .synthetic_pairs import synthetic_observed

# Two views of entry 0 of PlaneFormers' multiview_set3_v2/val.json (MIT licence): their cameras and the
# planes of instance ids 605, 622 and 662, which both views see.
VIEW0 = {"position": [2.5032733660925626, 1.519085852089317, 1.6492315991098052],
         "rotation": [-0.7964959576573916, 0.07669383765601724, 0.5969989791944931, 0.05748446348153989]}
VIEW1 = {"position": [3.620262998672295, 1.546861007517968, 3.6614181323159563],
         "rotation": [0.9817904471976863, -0.094535667690101, 0.16401557705047215, 0.01579290380376002]}
PLANES0 = [[0.0003464434566355593, 0.567154228655619, 0.10871339957990583],
           [-1.3158605196883755, -0.06946372362905297, 0.3859167494408917],
           [0.006880210535275483, 1.511168997600543, 0.2971104803886593]]
PLANES1 = [[-0.0015895015987665332, 0.5941614728227211, 0.1151986177016455],
           [1.1150639742536181, -0.595555300188239, 3.1341539292417426],
           [0.0030147982638294418, 1.5295059465507248, 0.29006990698626517]]


def _transfer_error(pair: pio.ObservedPair) -> float:
    """Largest |n d| difference between view-1 planes warped by the GT pose and their view-2 partners."""
    m = pair.truth.matches
    R, t = pair.truth.pose.R, pair.truth.pose.t
    n, d = pg.warp_planes(pair.planes1.normals[m[:, 0]], pair.planes1.offsets[m[:, 0]], R, t)
    n, d = pg.canonical_planes(n, d)
    return float(np.abs(n * d[:, None] - pair.planes2.to_nd()[m[:, 1]]).max())


def _view(cam, planes, ids, size=(8, 6)):
    W, H = size
    anns = [{"plane": p, "segmentation": [[1.0, 1.0, 5.0, 1.0, 5.0, 4.0, 1.0, 4.0]]} for p in planes]
    return {"camera": cam, "height": H, "width": W, "file_name": "", "plane_instance_id": ids, "annotations": anns}


def _write(tmp_path, doc, name="set.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_real_annotations_transfer_exactly(tmp_path):
    """The conventions on real annotations: planes transfer through the cameras to 1e-14."""
    doc = {"data": [{"0": _view(VIEW0, PLANES0, [605, 622, 662]), "1": _view(VIEW1, PLANES1, [605, 622, 662])}]}
    (pair,) = pio.read_sparseplanes_json(_write(tmp_path, doc))
    assert pair.truth.matches.tolist() == [[0, 0], [1, 1], [2, 2]]
    assert _transfer_error(pair) < 1e-14
    assert pair.initial is None and pair.image1 is None
    np.testing.assert_array_equal(pair.K, pg.MP3D_K)


def test_multiview_entries_give_every_view_pair(tmp_path):
    doc = {"data": [{"0": _view(VIEW0, PLANES0, [605, 622, 662]), "1": _view(VIEW1, PLANES1, [605, 622, 662]),
                     "2": _view(VIEW1, PLANES1[:2], [622, 7])}]}
    pairs = pio.read_sparseplanes_json(_write(tmp_path, doc))
    assert [p.name for p in pairs] == ["0:0-1", "0:0-2", "0:1-2"]
    assert pairs[1].truth.matches.tolist() == [[1, 0]]
    assert pairs[2].truth.matches.tolist() == [[1, 0]]
    np.testing.assert_allclose(pairs[2].truth.pose.R, np.eye(3), atol=1e-15)


def test_synthetic_round_trip_is_exact(tmp_path):
    """Done criterion: a file made from synthetic scenes reads back, and plane transfer through its GT
    poses is exact to 1e-12."""
    pairs, cameras = synthetic_observed(3)
    path = tmp_path / "synthetic.json"
    pio.write_sparseplanes_json(path, pairs, cameras)
    back = pio.read_sparseplanes_json(path)
    assert len(back) == len(pairs)
    for a, b in zip(pairs, back):
        assert len(b.truth.matches) > 0
        assert _transfer_error(b) < 1e-12
        np.testing.assert_array_equal(b.truth.matches, a.truth.matches)
        np.testing.assert_allclose(b.truth.pose.R, a.truth.pose.R, atol=1e-14)
        np.testing.assert_allclose(b.truth.pose.t, a.truth.pose.t, atol=1e-14)
        for v in (1, 2):
            pa, pb = getattr(a, f"planes{v}"), getattr(b, f"planes{v}")
            np.testing.assert_allclose(pb.to_nd(), pa.to_nd(), atol=1e-15)
            np.testing.assert_array_equal(pb.masks, pa.masks)  # RLE: exact
    doc = json.loads(path.read_text())
    # Both flavours' keys, consistent: the reader checks rel_pose against the cameras and gt_corrs
    # against the instance ids, so one file serves SparsePlanes and PlaneFormers readers.
    assert {"gt_corrs", "rel_pose"} <= set(doc["data"][0]) and "plane_instance_id" in doc["data"][0]["0"]


def test_round_trip_with_polygons_and_images(tmp_path):
    pairs, cameras = synthetic_observed(1, rgb=True)
    path = tmp_path / "poly.json"
    pio.write_sparseplanes_json(path, pairs, cameras, masks="polygon")
    (b,) = pio.read_sparseplanes_json(path)
    a = pairs[0]
    np.testing.assert_array_equal(b.image1, a.image1)
    np.testing.assert_array_equal(b.image2, a.image2)
    # Outer boundaries fill back their masks; holes (e.g. furniture in front of a wall) fill in.
    inter = (b.planes1.masks & a.planes1.masks).sum((1, 2))
    assert np.all(inter == a.planes1.masks.sum((1, 2)))
    assert _transfer_error(b) < 1e-12
    (c,) = pio.read_sparseplanes_json(path, load_images=False)
    assert c.image1 is None


def test_written_files_are_reproducible(tmp_path):
    pairs, cameras = synthetic_observed(2)
    pio.write_sparseplanes_json(tmp_path / "a.json", pairs, cameras)
    pio.write_sparseplanes_json(tmp_path / "b.json", pairs, cameras)
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json", "b.json"]  # no temporary file left


def test_default_cameras_put_camera_1_at_the_origin(tmp_path):
    pairs, _ = synthetic_observed(1)
    pio.write_sparseplanes_json(tmp_path / "c.json", pairs)
    (b,) = pio.read_sparseplanes_json(tmp_path / "c.json")
    assert _transfer_error(b) < 1e-12
    cam = json.loads((tmp_path / "c.json").read_text())["data"][0]["0"]["camera"]
    np.testing.assert_allclose(cam["position"], 0.0, atol=0)


def test_habitat_cameras_round_trip():
    cam = camera_from_habitat(VIEW0["position"], VIEW0["rotation"], normalize=True)
    position, rotation = camera_to_habitat(cam)
    again = camera_from_habitat(position, rotation)
    np.testing.assert_allclose(again.R, cam.R, atol=1e-15)
    np.testing.assert_allclose(again.t, VIEW0["position"], atol=0)


@pytest.mark.parametrize("change, message", [
    (lambda d: d["data"][0]["0"]["annotations"][1].__setitem__("plane", [0.0, 0.0, 0.0]), "view 0: .*zero-length"),
    (lambda d: d["data"][0]["1"]["annotations"][0].pop("segmentation"), "view 1: annotation 0: needs"),
    (lambda d: d["data"][0]["1"].__setitem__("plane_instance_id", [1]), "view 1: plane_instance_id"),
    (lambda d: d["data"][0].__setitem__("gt_corrs", [[0, 1]]), "views 0-1: gt_corrs disagree"),
    (lambda d: d["data"][0].__setitem__("rel_pose", {"position": [0, 0, 0], "rotation": [1, 0, 0, 0]}),
     "views 0-1: rel_pose disagrees"),
    (lambda d: d["data"][0]["0"].pop("camera"), "views 0-1: no ground-truth pose"),
    (lambda d: d["data"][0].pop("1"), "entry 0: expected at least two views"),
    (lambda d: d["data"][0]["0"]["annotations"][0].__setitem__("segmentation", [[1.0, 2.0]]), "polygon 0"),
    (lambda d: d["data"][0]["0"]["annotations"][0].__setitem__("segmentation", {"size": [2, 2], "counts": [5]}),
     "RLE counts"),
])
def test_bad_files_name_the_entry_view_and_field(tmp_path, change, message):
    doc = {"data": [{"0": _view(VIEW0, PLANES0, [605, 622, 662]), "1": _view(VIEW1, PLANES1, [605, 622, 662])}]}
    change(doc)
    with pytest.raises(ValueError, match=message) as info:
        pio.read_sparseplanes_json(_write(tmp_path, doc, "bad.json"))
    assert "bad.json: entry 0" in str(info.value)


def test_unreadable_files(tmp_path):
    with pytest.raises(ValueError, match="no such file"):
        pio.read_sparseplanes_json(tmp_path / "missing.json")
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a readable JSON"):
        pio.read_sparseplanes_json(tmp_path / "junk.json")
    (tmp_path / "list.json").write_text("[]")
    with pytest.raises(ValueError, match="'data' list"):
        pio.read_sparseplanes_json(tmp_path / "list.json")


def test_writer_refuses_pairs_without_truth_or_masks(tmp_path):
    pairs, cameras = synthetic_observed(1)
    p = pairs[0]
    no_truth = pio.ObservedPair(p.planes1, p.planes2, p.K)
    with pytest.raises(ValueError, match="no ground-truth pose"):
        pio.write_sparseplanes_json(tmp_path / "x.json", [no_truth])
    no_masks = pio.ObservedPair(pg.PlaneSet(p.planes1.normals, p.planes1.offsets), p.planes2, p.K, truth=p.truth)
    with pytest.raises(ValueError, match="needs masks"):
        pio.write_sparseplanes_json(tmp_path / "x.json", [no_masks])
    with pytest.raises(ValueError, match="does not agree"):
        pio.write_sparseplanes_json(tmp_path / "x.json", [p], [(cameras[0][1], cameras[0][0])])
    with pytest.raises(ValueError, match="masks: expected one of"):
        pio.write_sparseplanes_json(tmp_path / "x.json", [p], masks="bitmap")
    assert not (tmp_path / "x.json").exists()
