"""PoseHead's ablation switches (paper tab:cam_AIM_warpPlane_ab): aim=False and warp_planes=False.

Shapes and gradients with each switch, G's input without the warp (the local planes, whatever the
start pose; the warped rows are the local rows of planes warped by hand), the start pose and
features without the AIM, and the switches' round trip through configs and weight files.
"""

import numpy as np
import pytest
import torch

import learned
from learned import losses
from learned.configs import CONFIGS, TrainConfig, get_config
from learned.geometry import geometry_rows, local_geometry_rows, quat_wxyz_to_matrix
from learned.pose_head import AimOutput
from planegeom import warp_planes

from .conftest import randomise
from .test_pose_head import random_inputs

SWITCHES = [(True, True), (True, False), (False, True), (False, False)]
TINY = dict(pose_dim=8, geo_dim=16, decoder_dim=8, score_hidden=8, score_dim=4)
F = np.diag([1.0, -1.0, -1.0])


def tiny_head(aim: bool, warp: bool, seed: int = 3) -> learned.PoseHead:
    return randomise(learned.PoseHead(**TINY, aim=aim, warp_planes=warp), seed).double()


@pytest.mark.parametrize("aim,warp", SWITCHES)
def test_shapes_and_gradients_with_each_switch(aim, warp):
    head = tiny_head(aim, warp).train()
    q, t, p1, p2, m = random_inputs(11, [5, 2, 1])
    out = head(q, t, p1, p2, m)
    B, M = 3, 5
    assert out.hyp_q.shape == (B, M + 1, 4) and out.hyp_feat_rot.shape == (B, M + 1, 8)
    assert out.geo_rows.shape == (B, M, 8) and out.cost_trans.shape == (B, M + 1, M)
    assert all(qq.shape == (B, 4) and tt.shape == (B, 3) for qq, tt in out.poses.values())
    q_gt = torch.nn.functional.normalize(torch.randn(B, 4, dtype=torch.float64), dim=-1).abs()
    loss = losses.total(losses.refinement_loss(out, q_gt, torch.zeros(B, 3, dtype=torch.float64), 1.0, "r_"))
    if aim:
        loss = loss + losses.total(losses.reconstruction_loss(head, q, t, "rec"))
    loss.backward()
    assert hasattr(head, "rot_enc") == aim and hasattr(head, "rot_embed") == (not aim)
    for name, p in head.named_parameters():
        assert p.grad is not None and bool(torch.isfinite(p.grad).all()), name
        if not name.endswith("score_out.bias"):  # a softmax is blind to a shift of all its logits
            assert float(p.grad.abs().max()) > 0, name


def test_default_head_keeps_the_official_layout():
    head = learned.PoseHead()
    assert head.uses_aim and head.warp_planes
    assert {k.split(".")[0] for k in head.state_dict()} == set(learned.checkpoint.POSE_HEAD_KEYS)
    assert TrainConfig("x").aim and TrainConfig("x").warp_planes
    assert CONFIGS["small"].build_model().pose_head.uses_aim
    with pytest.raises(ValueError, match="aim: expected True or False"):
        learned.PoseHead(aim=1)
    with pytest.raises(ValueError, match="warp_planes: expected True or False"):
        TrainConfig("x", warp_planes="no")


@pytest.mark.parametrize("aim", [True, False])
def test_without_warping_G_reads_the_local_planes_whatever_the_start_pose(aim):
    head = tiny_head(aim, False).eval()
    q, t, p1, p2, m = random_inputs(12, [4, 3])
    a = head(q, t, p1, p2, m)
    rows, sig = local_geometry_rows(p1[:, :4].reshape(-1, 3), p2[:, :4].reshape(-1, 3))
    valid = torch.arange(4)[None] < m[:, None]
    torch.testing.assert_close(a.geo_rows[valid], rows.reshape(2, 4, 8)[valid], rtol=0, atol=0)
    assert bool((a.sig[valid] == 1).all())
    # the same start features with another start pose: G ... D see nothing of it, the hypotheses are the same
    start = head.aim(q, t)
    q2 = torch.nn.functional.normalize(q + 0.7, dim=-1)
    moved = AimOutput(start.q_used, q2, t + 1.5, start.feat_rot, start.feat_trans)
    b = head.refine(moved, p1, p2, m)
    c = head.refine(start, p1, p2, m)
    assert torch.equal(b.hyp_q[:, 1:], c.hyp_q[:, 1:]) and torch.equal(b.hyp_t[:, 1:], c.hyp_t[:, 1:])
    # ... while the warping head's hypotheses move with the start pose
    warping = tiny_head(aim, True).eval()
    b, c = warping.refine(moved, p1, p2, m), warping.refine(start, p1, p2, m)
    assert not torch.allclose(b.hyp_q[0, 1:5], c.hyp_q[0, 1:5])


def test_the_warped_rows_are_the_local_rows_of_planes_warped_by_hand():
    """geometry_rows (the warp by the start pose, Habitat) = local_geometry_rows of view-1 planes warped
    with the core's exact ``planegeom.warp_planes`` (OpenCV), flipped to Habitat axes."""
    q, t, p1, p2, _ = random_inputs(13, [6])
    R_h = quat_wxyz_to_matrix(q)[0]
    warped, _ = geometry_rows(p1[0], p2[0], R_h.expand(6, 3, 3), t[0].expand(6, 3))
    R_cv, t_cv = F @ R_h.numpy() @ F, F @ t[0].numpy()
    d1 = np.linalg.norm(p1[0].numpy(), axis=-1)
    n_w, d_w = warp_planes(p1[0].numpy() / d1[:, None], d1, R_cv, t_cv)
    by_hand, _ = local_geometry_rows(torch.tensor(n_w * d_w[:, None]), p2[0])
    flip = torch.tensor([1.0, -1.0, -1.0, 1.0, 1.0, -1.0, -1.0, 1.0], dtype=torch.float64)
    sign = torch.tensor(np.sign(d_w))  # the foot-point form loses the sign; G's row puts it back on n and d
    expected = by_hand * flip
    expected[:, :4] *= sign[:, None]
    torch.testing.assert_close(warped, expected, rtol=1e-4, atol=1e-4)  # the official 1e-5 warp epsilon
    assert bool((warped[:, 3] * torch.tensor(d_w) > 0).all())


def test_without_the_aim_the_start_is_the_given_pose_with_linear_features():
    head = tiny_head(False, True).eval()
    q, t, p1, p2, m = random_inputs(14, [0, 3, 2])
    start = head.aim(-q, t)  # the sign is canonicalised to w >= 0, nothing else changes
    flip = torch.where(q[:, :1] >= 0, 1.0, -1.0).double()
    torch.testing.assert_close(start.q, q * flip, rtol=0, atol=0)
    torch.testing.assert_close(start.t, t, rtol=0, atol=0)
    torch.testing.assert_close(start.feat_rot, head.rot_embed(q * flip), rtol=0, atol=0)
    torch.testing.assert_close(start.feat_trans, head.trans_embed(t), rtol=0, atol=0)
    out = head(q, t, p1, p2, m)
    torch.testing.assert_close(out.hyp_q[:, 0], q * flip, rtol=0, atol=0)  # hypothesis 0 is the initial pose
    q0, t0 = out.poses["soft"]
    torch.testing.assert_close(q0[0], (q * flip)[0], rtol=0, atol=0)  # no correspondence: the initial pose
    torch.testing.assert_close(t0[0], t[0], rtol=0, atol=0)
    # the features carry the pose (as the RIM's do), affinely: the difference of two is W times theirs
    q2, t2 = torch.nn.functional.normalize(q.abs() + 1.0, dim=-1), t - 2.0
    other = head.aim(q2, t2)
    torch.testing.assert_close(other.feat_rot - start.feat_rot, (q2 - q * flip) @ head.rot_embed.weight.T)
    torch.testing.assert_close(other.feat_trans - start.feat_trans, (t2 - t) @ head.trans_embed.weight.T)
    assert not torch.equal(other.feat_rot, start.feat_rot)
    with pytest.raises(ValueError, match="aim=False"):
        losses.reconstruction_loss(head, q, t, "rec")


@pytest.mark.parametrize("name,switches", [("small-noaim", (False, True)), ("small-nowarp", (True, False))])
def test_weight_files_keep_the_switches(name, switches, tmp_path):
    config = get_config(name)
    assert (config.aim, config.warp_planes) == switches and TrainConfig.from_dict(config.to_dict()) == config
    model = randomise(config.build_model(), 5)
    path = tmp_path / f"{name}.pt"
    learned.save_weights(model, path, config.to_dict())
    loaded = learned.load_weights(path)
    assert (loaded.pose_head.uses_aim, loaded.pose_head.warp_planes) == switches
    a, b = model.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_files_written_before_the_switches_load_as_both_on(tmp_path):
    config = get_config("small")
    old = {k: v for k, v in config.to_dict().items() if k not in ("aim", "warp_planes")}
    model = randomise(config.build_model(), 6)
    path = tmp_path / "old.pt"
    learned.save_weights(model, path, old)
    loaded = learned.load_weights(path)
    assert loaded.pose_head.uses_aim and loaded.pose_head.warp_planes
    shipped = learned.load_weights(learned.SHIPPED_WEIGHTS["mp3d"]).pose_head
    assert shipped.uses_aim and shipped.warp_planes


def test_a_head_without_the_aim_has_no_official_layout():
    model = get_config("small-noaim").build_model()
    with pytest.raises(ValueError, match="no official layout"):
        learned.official_state_dict(model)
    assert learned.official_state_dict(get_config("small-nowarp").build_model())  # same keys as the standard head
