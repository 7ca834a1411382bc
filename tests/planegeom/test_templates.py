"""The packaged k-means pose templates: values, frames and nearest-template classification."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planegeom import Pose
from planegeom.synth.camera_pairs import upright_camera
from planegeom.templates import load_templates


@pytest.mark.parametrize("name", ["mp3d", "scannet"])
def test_packaged_values_equal_the_shared_arrays(shared_dir, name):
    T = load_templates(name)
    folder = shared_dir / "data" / "pose_templates"
    assert np.array_equal(T.quaternions_wxyz, np.load(folder / f"{name}_rot_centers.npy"))
    assert np.array_equal(T.translations_habitat, np.load(folder / f"{name}_trans_centers.npy"))


@pytest.mark.parametrize("name", ["mp3d", "scannet"])
def test_every_template_classifies_as_itself(name):
    T = load_templates(name)
    P = T.all_poses()
    assert P.shape == (32, 32)
    ri, ti = T.classify(P)
    assert np.array_equal(ri, np.broadcast_to(np.arange(32), (32, 32)))
    assert np.array_equal(ti, np.broadcast_to(np.arange(32)[:, None], (32, 32)))


def test_classification_is_sign_free_and_nearest():
    T = load_templates("mp3d")
    p = T.pose(5, 7)
    small = Rotation.from_rotvec([0.0, 0.01, 0.0]).as_matrix()
    ri, ti = T.classify(Pose(small @ p.R, p.t + 0.05))
    assert (ri, ti) == (5, 7)


def test_templates_are_habitat_rel_poses_converted_to_opencv():
    T = load_templates("mp3d")
    q, t = T.quaternions_wxyz[3], T.translations_habitat[11]
    p = T.pose(3, 11)
    F = np.diag([1.0, -1.0, -1.0])
    R_h = Rotation.from_quat(q, scalar_first=True).as_matrix()
    np.testing.assert_allclose(p.R, F @ R_h @ F, atol=1e-12)
    np.testing.assert_allclose(p.t, F @ t, atol=1e-15)


def test_mp3d_rotations_are_yaws_about_the_up_axis_of_a_camera_pitched_11_degrees():
    up = upright_camera(np.zeros(3), 0.0, -11.0).R.T @ np.array([0.0, 0.0, 1.0])
    rv = Rotation.from_matrix(load_templates("mp3d").pose(np.arange(32), 0).R).as_rotvec()
    off_axis = rv - (rv @ up)[:, None] * up
    assert np.abs(off_axis).max() < 1e-12


def test_frequencies_follow_cluster_sizes():
    T = load_templates("scannet")
    assert T.rotation_probs.sum() == pytest.approx(1.0)
    assert T.rotation_probs.argmax() == np.argmax(T.rotation_sizes)


def test_bad_inputs():
    with pytest.raises(ValueError, match="name"):
        load_templates("nyu")
    T = load_templates("mp3d")
    with pytest.raises(ValueError, match="rotation_index"):
        T.pose(32, 0)
    with pytest.raises(ValueError, match="translation_index"):
        T.pose(0, -1)
    with pytest.raises(ValueError, match="rotation_index"):
        T.pose(1.5, 0)
    with pytest.raises(ValueError, match="pose"):
        T.classify(np.eye(3))


def test_top1_poses_take_the_most_probable_rotation_and_translation():
    from planegeom import PairProblem, PlaneSet
    from planegeom.templates import top1_poses

    rot, trans = np.full(32, 0.5 / 31), np.full(32, 0.5 / 31)
    rot[7], trans[3] = 0.5, 0.5
    planes = PlaneSet(np.zeros((0, 3)), np.zeros(0))
    problem = PairProblem(planes, planes, np.zeros((0, 2), int), Pose.identity(), template_probs=(rot, trans))
    pose = top1_poses([problem, problem])
    expected = load_templates("mp3d").pose(7, 3)
    assert pose.shape == (2,) and np.allclose(pose.R[1], expected.R) and np.allclose(pose.t[0], expected.t)
    bare = PairProblem(planes, planes, np.zeros((0, 2), int), Pose.identity())
    with pytest.raises(ValueError, match="item 1 has no template_probs"):
        top1_poses([problem, bare])
