"""The nopesac-* refiners: weights required, frames converted once at the edge, batch == single, official rules."""

import copy
import dataclasses

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

import learned
import learned.refiners as lr
import planegeom as pg
import planegeom.synth
from learned.geometry import post_filter
from planegeom import Pose, refiners

NAMES = {"nopesac-soft": "soft", "nopesac-avg": "avg", "nopesac-mincost": "min-cost", "nopesac-maxscore": "max-score"}
F = np.diag([1.0, -1.0, -1.0])


@pytest.fixture(scope="module")
def weights_file(tmp_path_factory, random_model_f64):
    path = tmp_path_factory.mktemp("weights") / "random.pt"
    learned.save_weights(copy.deepcopy(random_model_f64).float(), path)
    return str(path)


@pytest.fixture(scope="module")
def problems():
    """Six problems with 0, 1, 2, 5, 8 and 3 candidate matches (40 % wrong)."""
    P = pg.synth.random_pairs(6, pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0.4, normal_noise_deg=2), seed=3)
    return [dataclasses.replace(p, matches=p.matches[:k]) for p, k in zip(P.problems(), (0, 1, 2, 5, 8, 3))]


def expected(head: learned.PoseHead, problems, fusion: str):
    """The head run by hand in Habitat axes (F R F, F t, scipy quaternions), converted back to OpenCV."""
    B, M = len(problems), max(p.num_matches for p in problems)
    p1, p2 = np.zeros((B, M, 3)), np.zeros((B, M, 3))
    for b, p in enumerate(problems):
        n1, d1, n2, d2 = p.correspondences()
        p1[b, :len(d1)], p2[b, :len(d2)] = n1 * d1[:, None], n2 * d2[:, None]
    R_h = np.stack([F @ p.initial.R @ F for p in problems])
    t_h = np.stack([F @ p.initial.t for p in problems])
    q_h = Rotation.from_matrix(R_h).as_quat(scalar_first=True)
    with torch.no_grad():
        out = head(torch.tensor(q_h), torch.tensor(t_h), torch.tensor(p1), torch.tensor(p2),
                   torch.tensor([p.num_matches for p in problems]))
    q, t = out.poses[fusion]
    keep = post_filter(torch.tensor(p1), torch.tensor(p2), q[:, None], t[:, None]).numpy()
    R = Rotation.from_quat(q.numpy(), scalar_first=True).as_matrix()
    return [F @ R[b] @ F for b in range(B)], [F @ t[b].numpy() for b in range(B)], out, keep


def test_refusing_to_run_without_weights(monkeypatch, tmp_path):
    monkeypatch.setattr(lr, "SHIPPED_WEIGHTS", {f: tmp_path / f"missing-{f}.pt" for f in ("mp3d", "scannet")})
    for name in NAMES:
        assert refiners.refiner_class(name).unavailable()
        with pytest.raises(ValueError, match="weights: no trained weights shipped yet"):
            refiners.get(name)


def test_a_family_without_shipped_weights_is_reported_per_problem(monkeypatch, tmp_path, problems):
    shipped = dict(lr.SHIPPED_WEIGHTS)
    assert shipped["mp3d"].is_file()
    monkeypatch.setattr(lr, "SHIPPED_WEIGHTS", {"mp3d": shipped["mp3d"], "scannet": tmp_path / "missing.pt"})
    problem = dataclasses.replace(problems[3], template_set="mp3d")
    scannet = dataclasses.replace(problem, template_set="scannet")
    r = refiners.get("nopesac-soft")
    alone = r.refine(problem)
    mixed = r.refine_batch([scannet, problem, scannet])
    for res in (mixed[0], mixed[2], r.refine(scannet)):
        assert res.status == "no-weights" and res.hypotheses is None
        assert res.pose.R.tobytes() == scannet.initial.R.tobytes() and res.pose.t.tobytes() == scannet.initial.t.tobytes()
    assert mixed[1].status != "no-weights" and mixed[1].pose.R.tobytes() == alone.pose.R.tobytes()


def test_nopesac_pi_reports_a_family_without_weights_per_problem(monkeypatch, tmp_path):
    assert lr.PI_WEIGHTS["mp3d"].is_file()
    monkeypatch.setattr(lr, "PI_WEIGHTS", {"mp3d": lr.PI_WEIGHTS["mp3d"], "scannet": tmp_path / "missing.pt"})
    P = pg.synth.random_pairs(3, pg.synth.RandomPairsConfig(num_planes=6, outlier_ratio=0.3), seed=2).problems()
    batch = [P[0], dataclasses.replace(P[1], template_set="scannet"), P[2]]
    res = refiners.get("nopesac-pi").refine_batch(batch)
    assert [r.status == "no-weights" for r in res] == [False, True, False]


def test_a_pose_worse_than_the_initial_one_says_so():
    # Off the training distribution (noise-free random planes, no outliers) the shipped head often moves away
    # from a good initial pose; the status says so where both plane-cost totals grow, and the pose is kept.
    P = pg.synth.random_pairs(40, pg.synth.RandomPairsConfig(num_planes=6), seed=1)
    problems = P.problems()
    res = refiners.get("nopesac-soft").refine_batch(problems)
    worse = np.array([r.status == "worse-than-initial" for r in res])
    for p, r, w in zip(problems, res, worse):
        n1, d1, n2, d2 = p.correspondences()
        cost_r, cost_t = pg.plane_costs(np.stack([p.initial.R, r.pose.R]), np.stack([p.initial.t, r.pose.t]), n1, d1, n2, d2)
        assert w == (cost_r[1].sum() > cost_r[0].sum() and cost_t[1].sum() > cost_t[0].sum())
        assert r.hypotheses is not None   # the pose is the head's, not replaced
    assert worse.sum() >= 10
    rot0 = pg.rotation_error_deg(np.stack([p.initial.R for p in problems]), P.R_gt)
    rot1 = pg.rotation_error_deg(np.stack([r.pose.R for r in res]), P.R_gt)
    trans0 = pg.translation_error_m(np.stack([p.initial.t for p in problems]), P.t_gt)
    trans1 = pg.translation_error_m(np.stack([r.pose.t for r in res]), P.t_gt)
    assert np.all(((rot1 > rot0) | (trans1 > trans0))[worse])   # every flagged pose is further from the truth here


def test_shipped_mp3d_weights_improve_the_initial_rotation():
    from planegeom.synth import generate

    items = generate("mp3d-realistic-train", 60, seed=7)
    R_gt = np.stack([it.gt.pose.R for it in items])
    R0 = np.stack([it.problem.initial.R for it in items])
    R = np.stack([r.pose.R for r in refiners.get("nopesac-soft").refine_batch([it.problem for it in items])])
    assert np.median(pg.rotation_error_deg(R, R_gt)) < 0.8 * np.median(pg.rotation_error_deg(R0, R_gt))


def test_registered_names_and_options(weights_file):
    assert set(NAMES) <= set(refiners.names())
    for cls in (lr.NopeSACSoftRefiner, lr.NopeSACAvgRefiner, lr.NopeSACMinCostRefiner, lr.NopeSACMaxScoreRefiner):
        assert issubclass(cls, refiners.Refiner) and refiners.refiner_class(cls.name) is cls
    bad_options = [({"dtype": "float16"}, "dtype: expected one of"), ({"batch_size": 0}, "batch_size: expected a positive"),
                   ({"device": "no-such-device"}, "device:"), ({"weights": 3}, "weights: expected a path")]
    if not torch.cuda.is_available():
        bad_options.append(({"device": "cuda"}, "device: 'cuda' requested but CUDA is not available"))
    for bad, message in bad_options:
        with pytest.raises(ValueError, match=message):
            refiners.get("nopesac-soft", **bad)
    with pytest.raises(ValueError, match="options: refiner 'nopesac-soft' has no option 'fusion'"):
        refiners.get("nopesac-soft", weights=weights_file, fusion="avg")
    with pytest.raises(ValueError, match="weights: no such file"):
        refiners.get("nopesac-avg", weights=weights_file + ".missing")


@pytest.mark.parametrize("name", NAMES)
def test_results_are_the_head_in_habitat_axes(name, weights_file, problems, random_model_f64):
    refiner = refiners.get(name, weights=weights_file, dtype="float64")
    results = refiner.refine_batch(problems)
    head = copy.deepcopy(random_model_f64.pose_head).float().double()  # the file's float32 weights, in float64
    R, t, out, keep = expected(head, problems, NAMES[name])
    for b, (p, res) in enumerate(zip(problems, results)):
        m = p.num_matches
        np.testing.assert_allclose(res.pose.R, R[b], atol=1e-9)
        np.testing.assert_allclose(res.pose.t, t[b], atol=1e-9)
        assert res.hypotheses.shape == (m + 1,) and res.scores[0].shape == (m + 1,) and res.inliers.shape == (m,)
        np.testing.assert_allclose(res.scores[1], out.score_trans[b, :m + 1].numpy(), atol=1e-12)
        np.testing.assert_array_equal(res.inliers, keep[b, :m])
        worse = lr.worse_than_initial([p], [res])[0]
        assert res.status == ("no-matches" if m == 0 else "worse-than-initial" if worse else "ok")
    # the official rules: no match -> the AIM reconstruction (hypothesis 0); one match -> its hypothesis
    for b, k in ((0, 0), (1, 1)):
        np.testing.assert_allclose(results[b].pose.R, results[b].hypotheses.R[k], atol=1e-12)
        np.testing.assert_allclose(results[b].pose.t, results[b].hypotheses.t[k], atol=1e-12)


def test_single_problem_chunks_and_float32_agree(weights_file, problems):
    batched = refiners.get("nopesac-soft", weights=weights_file).refine_batch(problems)
    chunked = refiners.get("nopesac-soft", weights=weights_file, batch_size=2).refine_batch(problems)
    exact = refiners.get("nopesac-soft", weights=weights_file, dtype="float64").refine_batch(problems)
    for b, p in enumerate(problems):
        one = refiners.get("nopesac-soft", weights=weights_file).refine(p) if b in (0, 3) else batched[b]
        for other, tol in ((one, 1e-5), (chunked[b], 1e-5), (exact[b], 1e-4)):
            np.testing.assert_allclose(other.pose.R, batched[b].pose.R, atol=tol)
            np.testing.assert_allclose(other.pose.t, batched[b].pose.t, atol=tol)


def test_official_checkpoint_file_and_match_limit(tmp_path, random_model_f64, problems):
    path = tmp_path / "model_final.pth"
    torch.save({"model": learned.official_state_dict(copy.deepcopy(random_model_f64).float())}, path)
    r = refiners.get("nopesac-maxscore", weights=str(path))
    res = r.refine(problems[3])
    assert res.status in ("ok", "worse-than-initial") and res.hypotheses.shape == (6,)
    P = pg.synth.random_pairs(1, pg.synth.RandomPairsConfig(num_planes=51), seed=0).problems()
    with pytest.raises(ValueError, match="problems: item 0 has 51 matches; the NOPE-SAC head takes at most 50"):
        r.refine_batch(P)


def test_cls_variant_starts_from_the_top_template():
    from planegeom.synth import generate
    from planegeom.templates import load_templates

    items = generate("mp3d-realistic-train", 40, seed=8)
    problems = [it.problem for it in items]
    cls = refiners.get("nopesac-cls")
    T = load_templates("mp3d")
    starts = cls._initial_poses(problems)
    for b, p in enumerate(problems):
        top = T.pose(int(np.argmax(p.template_probs[0])), int(np.argmax(p.template_probs[1])))
        np.testing.assert_allclose(starts.R[b], top.R, atol=1e-12)
    # the same head as nopesac-soft, from the template pose instead of the initial pose
    moved = [dataclasses.replace(p, initial=Pose(starts.R[b], starts.t[b])) for b, p in enumerate(problems)]
    a = cls.refine_batch(problems)
    b = refiners.get("nopesac-soft").refine_batch(moved)
    np.testing.assert_allclose(np.stack([r.pose.R for r in a]), np.stack([r.pose.R for r in b]), atol=1e-6)
    with pytest.raises(ValueError, match="template_probs"):
        cls.refine(dataclasses.replace(problems[0], template_probs=None))
