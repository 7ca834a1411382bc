"""Camera pairs from the k-means templates: upright geometry, jitter scale, validation."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from planegeom.synth.camera_pairs import (
    CAMERA_PRESETS,
    CameraPairConfig,
    first_camera_candidates,
    inertia_jitter,
    sample_first_cameras,
    sample_relative_pose,
    sample_relative_poses,
    upright_camera,
)
from planegeom.templates import load_templates


def test_upright_camera_axes():
    w = upright_camera([1.0, 2.0, 1.5], 90.0, -11.0)
    forward, right, down = w.R[:, 2], w.R[:, 0], w.R[:, 1]
    assert forward[2] == pytest.approx(-np.sin(np.radians(11.0)))   # looks down by 11°
    assert forward[1] == pytest.approx(np.cos(np.radians(11.0)))    # yaw 90° looks along +y
    assert right[2] == pytest.approx(0.0, abs=1e-15)                # no roll
    assert down[2] < 0
    np.testing.assert_allclose(w.R.T @ w.R, np.eye(3), atol=1e-15)
    batch = upright_camera(np.zeros((4, 3)), np.arange(4) * 10.0, -11.0)
    assert batch.shape == (4,)


def test_mp3d_pairs_keep_pitch_roll_and_height():
    rng = np.random.default_rng(0)
    w1 = upright_camera([0.0, 0.0, 1.5], 25.0, -11.0)
    for _ in range(200):
        rel, _, _ = sample_relative_pose(rng, CAMERA_PRESETS["mp3d"])
        w2 = w1.compose(rel.inverse())
        assert abs(w2.R[2, 0]) < 1e-12                                  # camera x horizontal: no roll
        assert np.degrees(np.arcsin(w2.R[2, 2])) == pytest.approx(-11.0, abs=1e-9)
        assert w2.t[2] == pytest.approx(1.5, abs=1e-9)


def test_jitter_matches_the_inertia():
    cfg = CAMERA_PRESETS["scannet"]
    rng = np.random.default_rng(1)
    T = load_templates("scannet")
    rot, trans = [], []
    for _ in range(3000):
        rel, ri, ti = sample_relative_pose(rng, cfg)
        base = T.pose(ri, ti)
        rot.append(Rotation.from_matrix(rel.R @ base.R.T).magnitude())
        trans.append(rel.t - base.t)
    rot_rms, trans_rms = inertia_jitter("scannet")
    assert np.degrees(np.sqrt(np.mean(np.square(rot)))) == pytest.approx(rot_rms, rel=0.05)
    assert np.std(np.array(trans)) == pytest.approx(trans_rms, rel=0.05)


def test_template_frequencies_follow_cluster_sizes():
    rng = np.random.default_rng(2)
    T = load_templates("mp3d")
    counts = np.bincount([sample_relative_pose(rng, CAMERA_PRESETS["mp3d"])[1] for _ in range(4000)], minlength=32)
    assert np.abs(counts / 4000 - T.rotation_probs).max() < 0.02


def test_same_seed_same_pose():
    a = sample_relative_pose(np.random.default_rng(5), CAMERA_PRESETS["scannet"])[0]
    b = sample_relative_pose(np.random.default_rng(5), CAMERA_PRESETS["scannet"])[0]
    assert a.R.tobytes() == b.R.tobytes() and a.t.tobytes() == b.t.tobytes()


def test_batched_relative_poses_are_upright_and_follow_the_templates():
    rel, ri, ti = sample_relative_poses(np.random.default_rng(3), CAMERA_PRESETS["mp3d"], 500)
    assert rel.shape == (500,) and ri.shape == ti.shape == (500,)
    w1 = upright_camera([0.0, 0.0, 1.5], 25.0, -11.0)
    w2 = w1.compose(rel.inverse())
    assert np.abs(w2.R[:, 2, 0]).max() < 1e-12 and np.abs(w2.t[:, 2] - 1.5).max() < 1e-9
    np.testing.assert_allclose(np.einsum("nji,njk->nik", rel.R, rel.R), np.broadcast_to(np.eye(3), (500, 3, 3)),
                               atol=1e-12)
    again, _, _ = sample_relative_poses(np.random.default_rng(3), CAMERA_PRESETS["mp3d"], 500)
    assert again.R.tobytes() == rel.R.tobytes() and again.t.tobytes() == rel.t.tobytes()


def test_first_camera_candidates_flag_the_free_space():
    from planegeom.synth import RoomConfig, generate_scene

    scene = generate_scene(np.random.default_rng(0), RoomConfig())
    w, free = first_camera_candidates(np.random.default_rng(1), scene, CAMERA_PRESETS["mp3d"], 64, margin=0.5)
    assert w.shape == free.shape == (64,) and 0 < free.sum() < 64
    assert np.array_equal(free, scene.free_space(w.t, margin=0.5))
    kept = sample_first_cameras(np.random.default_rng(1), scene, CAMERA_PRESETS["mp3d"], 64, margin=0.5)
    assert kept.t.tobytes() == w.t[free].tobytes()


@pytest.mark.parametrize("kwargs, name", [
    ({"templates": "nyu"}, "templates"), ({"height_m": 0.0}, "height_m"), ({"jitter_scale": -1.0}, "jitter_scale"),
    ({"pitch_deg": 95.0}, "pitch_deg"), ({"pitch_std_deg": 2.0}, "upright"), ({"pitch_deg": float("nan")}, "pitch_deg"),
])
def test_bad_config(kwargs, name):
    with pytest.raises(ValueError, match=name):
        CameraPairConfig(**kwargs)
