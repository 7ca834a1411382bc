"""Parity with the official NOPE-SAC heads (shared/golden/nopesac): every recorded output, per case.

The golden weights are rebuilt from the fill recipe and loaded through ``load_official_state_dict``;
our modules then reproduce AIM, G-input rows, hypotheses, costs, scores, the final pose of every
fusion and the post-filter (30 refinement-head cases x 4 modes), the matcher's scores, Sinkhorn
output and assignment (12 cases), and the end-to-end wiring (4 cases), at the README's "float64"
tolerances in float64 and its "float32" tolerances in float32, with identical discrete outputs.
Everything is read from the shared folder at run time; the tests skip when it is absent.
"""

import numpy as np
import pytest
import torch

from learned.geometry import post_filter

from .golden import MODES, OUR_FUSION, load_cases

#: (atol, rtol) per level, and per-output exceptions (golden/nopesac/README.md, "Tolerances")
TOL = {
    "float64": ((1e-9, 1e-9), {"log_assignment": (5e-6, 0.0), "normal_angle_deg": (2e-6, 0.0)}),
    "float32": ((2e-4, 1e-4), {"cost_trans": (5e-4, 1e-4), "offset_diff": (5e-4, 1e-4), "scores": (2e-3, 1e-4),
                               "log_assignment": (2e-3, 1e-4), "score_app": (1e-3, 1e-4), "normal_angle_deg": (0.05, 0.0)}),
}
DTYPES = {"float64": torch.float64, "float32": torch.float32}
#: largest |ours - golden| seen per (level, output), for reports
MEASURED: dict = {}


def close(name: str, ours, golden, level: str, context: str) -> None:
    ours = ours.detach().to(torch.float64).numpy() if isinstance(ours, torch.Tensor) else np.asarray(ours, np.float64)
    golden = np.asarray(golden, np.float64)
    assert ours.shape == golden.shape, f"{context} {name}: shape {ours.shape} vs golden {golden.shape}"
    (atol, rtol), special = TOL[level]
    atol, rtol = special.get(name, (atol, rtol))
    if golden.size:
        err = float(np.max(np.abs(ours - golden)))
        key = (level, name)
        MEASURED[key] = max(MEASURED.get(key, 0.0), err)
    np.testing.assert_allclose(ours, golden, atol=atol, rtol=rtol, err_msg=f"{context} {name} ({level})")


def same(name: str, ours, golden, context: str) -> None:
    ours = ours.detach().cpu().numpy() if isinstance(ours, torch.Tensor) else np.asarray(ours)
    np.testing.assert_array_equal(ours.astype(np.float64), np.asarray(golden, np.float64), err_msg=f"{context} {name}")


def T(x, dtype):
    return torch.as_tensor(np.asarray(x), dtype=dtype)[None]


@pytest.fixture(scope="module")
def camera(shared_dir):
    return load_cases(shared_dir, "camera_head")


@pytest.fixture(scope="module")
def matching(shared_dir):
    return load_cases(shared_dir, "matching_head")


@pytest.fixture(scope="module")
def pipeline(shared_dir):
    return load_cases(shared_dir, "pipeline")


def test_golden_files_and_weights(camera, matching, pipeline, official_state_dict_golden, golden_models):
    """30 / 12 / 4 cases with the documented modes; the weights rebuilt (checksums verified) and loaded."""
    index, cases = camera
    assert len(cases) == 30 and tuple(index["modes"]) == MODES
    assert sorted({c["m"] for c, _ in cases}) == [0, 1, 2, 3, 5, 8, 12, 20]
    assert len(matching[1]) == 12 and matching[0]["threshold"] == 0.2 and matching[0]["sinkhorn_iters"] == 200
    assert len(pipeline[1]) == 4 and tuple(pipeline[0]["modes"]) == MODES
    assert len(official_state_dict_golden) == 233 + 185
    assert set(golden_models) == {"float32", "float64"}


# ----------------------------------------------------------------------------------------- camera head


@pytest.fixture(scope="module")
def camera_runs(camera, golden_models):
    """Cache of (case, arrays, head output) per (dtype, case id): one forward serves all modes."""
    cache = {}

    def run(level, case_id):
        if (level, case_id) not in cache:
            case, a = camera[1][case_id]
            dt = DTYPES[level]
            with torch.no_grad():
                out = golden_models[level].pose_head(T(a["q_init"], dt), T(a["t_init"], dt), T(a["p1"], dt),
                                                     T(a["p2"], dt), torch.tensor([case["m"]]))
            cache[level, case_id] = (case, a, out)
        return cache[level, case_id]

    return run


@pytest.mark.parametrize("level", DTYPES)
@pytest.mark.parametrize("case_id", range(30), ids=lambda i: f"c{i:02d}")
def test_camera_head_case(case_id, level, camera_runs):
    """AIM, G input and sign test, hypotheses, costs, scores and Avg of one case."""
    case, a, out = camera_runs(level, case_id)
    m, ctx = case["m"], f"{case['prefix']}{case['name']}"
    assert int(out.num_matches[0]) == m
    for name, ours in (("q_init_used", out.aim.q_used[0]), ("aim_q", out.aim.q[0]), ("aim_t", out.aim.t[0]),
                       ("aim_feat_rot", out.aim.feat_rot[0]), ("aim_feat_trans", out.aim.feat_trans[0]),
                       ("geo_input", out.geo_rows[0]), ("hyp_q", out.hyp_q[0]), ("hyp_t", out.hyp_t[0]),
                       ("avg_q", out.poses["avg"][0][0]), ("avg_t", out.poses["avg"][1][0])):
        close(name, ours, a[name], level, ctx)
    same("sig", out.sig[0], a["sig"], ctx)
    np.testing.assert_array_equal(a["t_init_used"], a["t_init"])
    if m == 0:
        assert "cost_rot" not in a
        return
    block = (slice(0, m + 1), slice(0, m))
    for name, ours in (("cost_rot", out.cost_rot[0][block]), ("cost_trans", out.cost_trans[0][block]),
                       ("score_logit_rot", out.score_logit_rot[0]), ("score_logit_trans", out.score_logit_trans[0]),
                       ("score_rot", out.score_rot[0]), ("score_trans", out.score_trans[0]),
                       ("normal_angle_deg", out.normal_angle_deg[0][block]), ("offset_diff", out.offset_diff[0][block])):
        close(name, ours, a[name], level, ctx)


@pytest.mark.parametrize("level", DTYPES)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("case_id", range(30), ids=lambda i: f"c{i:02d}")
def test_camera_head_fusion(case_id, mode, level, camera_runs):
    """The final pose of one fusion mode (with the official sign) and the post-filter's kept pairs."""
    case, a, out = camera_runs(level, case_id)
    k, ctx = MODES.index(mode), f"{case['prefix']}{case['name']} {mode}"
    q, t = out.poses[OUR_FUSION[mode]]
    close("final_q", q[0], a["final_q"][k], level, ctx)
    close("final_t", t[0], a["final_t"][k], level, ctx)
    dt = DTYPES[level]
    keep = post_filter(T(a["p1"], dt), T(a["p2"], dt), q[:, None], t[:, None])[0]
    same("keep", keep, a["keep"][k], ctx)


def test_camera_head_all_cases_in_one_batch(camera, golden_models):
    """All 30 cases (m = 0 ... 20) in one padded batch give every case's golden outputs."""
    cases = camera[1]
    B, N = len(cases), max(c["m"] for c, _ in cases)
    p1, p2 = np.zeros((B, N, 3)), np.zeros((B, N, 3))
    for b, (c, a) in enumerate(cases):
        p1[b, :c["m"]], p2[b, :c["m"]] = a["p1"], a["p2"]
    q0 = np.stack([a["q_init"] for _, a in cases])
    t0 = np.stack([a["t_init"] for _, a in cases])
    with torch.no_grad():
        out = golden_models["float64"].pose_head(torch.tensor(q0), torch.tensor(t0), torch.tensor(p1), torch.tensor(p2),
                                                 torch.tensor([c["m"] for c, _ in cases]))
    for b, (c, a) in enumerate(cases):
        m, ctx = c["m"], f"batched {c['name']}"
        close("hyp_q", out.hyp_q[b, :m + 1], a["hyp_q"], "float64", ctx)
        close("hyp_t", out.hyp_t[b, :m + 1], a["hyp_t"], "float64", ctx)
        if m:
            close("score_rot", out.score_rot[b, :m + 1], a["score_rot"], "float64", ctx)
            close("cost_trans", out.cost_trans[b, :m + 1, :m], a["cost_trans"], "float64", ctx)
        for k, mode in enumerate(MODES):
            q, t = out.poses[OUR_FUSION[mode]]
            close("final_q", q[b], a["final_q"][k], "float64", f"{ctx} {mode}")
            close("final_t", t[b], a["final_t"][k], "float64", f"{ctx} {mode}")


# ----------------------------------------------------------------------------------------- matching head


@pytest.mark.parametrize("level", DTYPES)
@pytest.mark.parametrize("case_id", range(12), ids=lambda i: f"k{i:02d}")
def test_matching_head_case(case_id, level, matching, golden_models):
    case, a = matching[1][case_id]
    dt, ctx = DTYPES[level], f"{case['prefix']}{case['name']}"
    with torch.no_grad():
        out = golden_models[level].matcher(T(a["app1"], dt), T(a["app2"], dt), T(a["p1"], dt), T(a["p2"], dt),
                                           T(a["q"], dt), T(a["t"], dt))
    for name in ("score_app", "normal_angle_deg", "offset_diff", "scores", "log_assignment"):
        close(name, getattr(out, name)[0], a[name], level, ctx)
    same("assignment", out.assignment[0], a["assignment"], ctx)
    assert int(out.assignment.sum()) == case["n_assigned"]


def _padded_planes(cases):
    """(app1, app2, p1, p2, valid1, valid2) of several matcher / pipeline cases, zero-padded to one batch."""
    B = len(cases)
    K1 = max(c["K1"] for c, _ in cases)
    K2 = max(c["K2"] for c, _ in cases)
    app1, app2 = np.zeros((B, K1, 256)), np.zeros((B, K2, 256))
    p1, p2 = np.zeros((B, K1, 3)), np.zeros((B, K2, 3))
    v1, v2 = np.zeros((B, K1), bool), np.zeros((B, K2), bool)
    for b, (c, a) in enumerate(cases):
        app1[b, :c["K1"]], app2[b, :c["K2"]], p1[b, :c["K1"]], p2[b, :c["K2"]] = a["app1"], a["app2"], a["p1"], a["p2"]
        v1[b, :c["K1"]], v2[b, :c["K2"]] = True, True
    return app1, app2, p1, p2, v1, v2


def test_matching_head_all_cases_in_one_batch(matching, golden_models):
    """The 12 cases (1 x 1 ... 20 x 20 planes) padded into one batch with validity masks."""
    cases = matching[1]
    app1, app2, p1, p2, v1, v2 = _padded_planes(cases)
    q = np.stack([a["q"] for _, a in cases])
    t = np.stack([a["t"] for _, a in cases])
    with torch.no_grad():
        out = golden_models["float64"].matcher(*(torch.tensor(x) for x in (app1, app2, p1, p2, q, t, v1, v2)))
    for b, (c, a) in enumerate(cases):
        k1, k2, ctx = c["K1"], c["K2"], f"batched {c['name']}"
        close("scores", out.scores[b, :k1, :k2], a["scores"], "float64", ctx)
        logp = out.log_assignment[b]
        close("log_assignment", torch.cat([torch.cat([logp[:k1, :k2], logp[:k1, -1:]], 1),
                                           torch.cat([logp[-1:, :k2], logp[-1:, -1:]], 1)]), a["log_assignment"], "float64", ctx)
        same("assignment", out.assignment[b, :k1, :k2], a["assignment"], ctx)
        assert not bool(out.assignment[b, k1:].any() or out.assignment[b, :, k2:].any())
        assert bool(torch.isneginf(logp[k1:-1]).all() and torch.isneginf(logp[:, k2:-1]).all())


# ----------------------------------------------------------------------------------------- end to end


@pytest.mark.parametrize("level", DTYPES)
@pytest.mark.parametrize("case_id", range(4), ids=lambda i: f"p{i:02d}")
def test_pipeline_case(case_id, level, pipeline, golden_models):
    """AIM -> matcher (with the AIM pose) -> nonzero-ordered pairs -> refinement -> post-filter."""
    case, a = pipeline[1][case_id]
    dt, ctx = DTYPES[level], f"{case['prefix']}{case['name']}"
    with torch.no_grad():
        out = golden_models[level](T(a["q_init"], dt), T(a["t_init"], dt), T(a["p1"], dt), T(a["p2"], dt),
                                   T(a["app1"], dt), T(a["app2"], dt))
    m = case["m"]
    assert int(out.head.num_matches[0]) == m
    same("pairs", out.pairs[0], a["pairs"], ctx)
    same("assignment", out.matching.assignment[0], a["assignment"], ctx)
    for name, ours in (("aim_q", out.head.aim.q[0]), ("aim_t", out.head.aim.t[0]),
                       ("log_assignment", out.matching.log_assignment[0]), ("hyp_q", out.head.hyp_q[0]),
                       ("hyp_t", out.head.hyp_t[0]), ("score_rot", out.head.score_rot[0]),
                       ("score_trans", out.head.score_trans[0])):
        close(name, ours, a[name], level, ctx)
    for k, mode in enumerate(MODES):
        q, t = out.head.poses[OUR_FUSION[mode]]
        close("final_q", q[0], a["final_q"][k], level, f"{ctx} {mode}")
        close("final_t", t[0], a["final_t"][k], level, f"{ctx} {mode}")
        same("assignment_post", out.assignment_post[OUR_FUSION[mode]][0], a["assignment_post"][k], f"{ctx} {mode}")


def test_pipeline_all_cases_in_one_batch(pipeline, golden_models):
    """The 4 end-to-end cases padded into one batch: same pairs, poses and filtered assignments."""
    cases = pipeline[1]
    app1, app2, p1, p2, v1, v2 = _padded_planes(cases)
    q = np.stack([a["q_init"] for _, a in cases])
    t = np.stack([a["t_init"] for _, a in cases])
    with torch.no_grad():
        out = golden_models["float64"](*(torch.tensor(x) for x in (q, t, p1, p2, app1, app2, v1, v2)))
    for b, (c, a) in enumerate(cases):
        m, ctx = c["m"], f"batched {c['name']}"
        same("pairs", out.pairs[b, :m], a["pairs"], ctx)
        for k, mode in enumerate(MODES):
            fq, ft = out.head.poses[OUR_FUSION[mode]]
            close("final_q", fq[b], a["final_q"][k], "float64", f"{ctx} {mode}")
            close("final_t", ft[b], a["final_t"][k], "float64", f"{ctx} {mode}")
            same("assignment_post", out.assignment_post[OUR_FUSION[mode]][b, :c["K1"], :c["K2"]], a["assignment_post"][k], ctx)
