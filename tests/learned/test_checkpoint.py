"""Weights: the official layout onto our modules (missing / unexpected keys listed), safe and checked files."""

import copy
import pickle
import re

import pytest
import torch

import learned
from learned import checkpoint

CAMERA, MATCHING = checkpoint.CAMERA_HEAD_PREFIX, checkpoint.MATCHING_HEAD_PREFIX


@pytest.fixture(scope="module")
def official(random_model_f64):
    """Our random weights exported in the official layout (float64 tensors)."""
    return learned.official_state_dict(random_model_f64)


def _params_equal(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k].double(), sb[k].double()) for k in sa)


def test_official_layout_round_trip(official, random_model_f64):
    assert len(official) == 104 + 185
    assert sum(k.startswith(CAMERA) for k in official) == 104 and sum(k.startswith(MATCHING) for k in official) == 185
    assert f"{CAMERA}geo_proj_s2.layers.0.weight" in official and f"{MATCHING}bin_score" in official
    assert f"{MATCHING}gnn.layers.17.mlp.2.weight" in official
    loaded = learned.load_official_state_dict(official)
    assert loaded.unused == ()
    assert not loaded.model.training
    assert _params_equal(loaded.model.double(), random_model_f64)


def test_detectron2_checkpoint_and_unused_parts(official):
    """A {"model": ...} checkpoint with RIM, backbone and plane-detector keys: those are reported, not loaded."""
    extra = {f"{CAMERA}pixel_decoder.layer_1.weight": torch.zeros(128, 128, 3, 3),
             f"{CAMERA}convs_rots.0.1.num_batches_tracked": torch.zeros((), dtype=torch.int64),
             "backbone.res2.0.conv1.weight": torch.zeros(2), "sem_seg_head.predictor.query_embed.weight": torch.zeros(2),
             "pixel_mean": torch.zeros(3)}
    ckpt = {"model": {**extra, **official}, "iteration": 14000}
    loaded = learned.load_official_state_dict(ckpt)
    assert loaded.unused == tuple(extra)


def test_missing_and_unexpected_keys_are_listed(official):
    sd = dict(official)
    del sd[f"{CAMERA}rots.bias"]
    del sd[f"{MATCHING}gnn.layers.3.norm1.weight"]
    sd[f"{CAMERA}geo_encoder.layers.6.weight"] = torch.zeros(3)
    sd["camera_head_list.1.rots.weight"] = torch.zeros(3)
    with pytest.raises(ValueError) as err:
        learned.load_official_state_dict(sd)
    msg = str(err.value)
    assert "2 missing keys: camera_head_list.0.rots.bias, matching_head.gnn.layers.3.norm1.weight" in msg
    assert "2 unexpected keys: camera_head_list.0.geo_encoder.layers.6.weight, camera_head_list.1.rots.weight" in msg


def test_wrong_shapes_and_values_are_refused(official):
    for key, value, message in (
        (f"{CAMERA}normal_score_proj.layers.0.weight", torch.zeros(128, 40), r"normal_score_proj.layers.0.weight has shape \(128, 40\), expected \(128, 50\)"),
        (f"{MATCHING}bin_score", torch.tensor(1), "bin_score is not a floating-point tensor"),
        (f"{CAMERA}trans.bias", torch.tensor([0.0, float("nan"), 0.0]), "trans.bias contains NaN"),
    ):
        with pytest.raises(ValueError, match=message):
            learned.load_official_state_dict({**official, key: value})
    with pytest.raises(ValueError, match="state_dict: expected a state_dict"):
        learned.load_official_state_dict([1, 2])
    with pytest.raises(ValueError, match="model: expected a NopeSAC"):
        learned.load_official_state_dict(official, model=learned.PoseHead())


def test_weight_files_round_trip_in_both_formats(tmp_path, random_model_f64):
    model32 = copy.deepcopy(random_model_f64).float()
    ours = tmp_path / "ours.pt"
    learned.save_weights(model32, ours)
    assert _params_equal(learned.load_weights(ours), model32)
    theirs = tmp_path / "official.pth"
    torch.save({"model": learned.official_state_dict(model32), "iteration": 3}, theirs)
    model = learned.load_weights(theirs)
    assert model.pose_head.linear_rot.weight.dtype == torch.float32 and not model.training
    assert _params_equal(model, model32)


class _Exploit:
    """Unpickling this would create a file: weights files must never run such code."""

    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (open, (str(self.path), "w"))


def test_bad_files_give_errors_naming_the_path(tmp_path, official):
    missing = tmp_path / "nope.pt"
    with pytest.raises(ValueError, match=f"weights: no such file {re.escape(str(missing))}"):
        learned.load_weights(missing)

    good = tmp_path / "good.pt"
    torch.save({"model": {k: torch.zeros(64) for k in list(official)[:20]}}, good)
    corrupted = tmp_path / "corrupted.pt"
    corrupted.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    text = tmp_path / "notes.txt"
    text.write_text("these are not weights\n")
    for path in (corrupted, text):
        with pytest.raises(ValueError, match=f"{re.escape(str(path))}: not a readable torch weights file"):
            learned.load_weights(path)

    marker = tmp_path / "pwned"
    for name, payload in (("exploit.pkl", lambda f: pickle.dump(_Exploit(marker), f, protocol=2)),
                          ("exploit.pt", lambda f: torch.save({"model": _Exploit(marker)}, f))):
        path = tmp_path / name
        with open(path, "wb") as f:
            payload(f)
        with pytest.raises(ValueError, match=f"{re.escape(str(path))}: not a readable torch weights file"):
            learned.load_weights(path)
        assert not marker.exists()

    foreign = tmp_path / "resnet.pt"
    torch.save({"conv1.weight": torch.zeros(2, 2), "fc.bias": torch.zeros(2)}, foreign)
    with pytest.raises(ValueError, match=f"{re.escape(str(foreign))}: not a NOPE-SAC weights file: none of its 2 keys"):
        learned.load_weights(foreign)
    listed = tmp_path / "list.pt"
    torch.save([torch.zeros(2)], listed)
    with pytest.raises(ValueError, match=f"{re.escape(str(listed))}: not a NOPE-SAC weights file \\(holds a list"):
        learned.load_weights(listed)

    partial = tmp_path / "partial.pth"
    torch.save({k: torch.zeros(0) for k in official if k.startswith(CAMERA)}, partial)
    with pytest.raises(ValueError, match=f"{re.escape(str(partial))}: state_dict: 185 missing keys: matching_head.bin_score, "):
        learned.load_weights(partial)

    version = tmp_path / "future.pt"
    torch.save({"planegeom_format": "planegeom-nopesac-9", "state_dict": {}}, version)
    with pytest.raises(ValueError, match="unsupported planegeom weights format 'planegeom-nopesac-9'"):
        learned.load_weights(version)
    incomplete = tmp_path / "incomplete.pt"
    torch.save({"planegeom_format": learned.FORMAT, "state_dict": {"pose_head.rots.weight": torch.zeros(4, 256)}}, incomplete)
    with pytest.raises(ValueError, match=r"289 missing keys: .*; 1 unexpected keys: pose_head.rots.weight"):
        learned.load_weights(incomplete)


def test_golden_state_dict_loads_with_exactly_the_rim_keys_unused(official_state_dict_golden):
    """The full 233 + 185 official keys: every pose-head and matcher key used, the 129 RIM keys reported."""
    loaded = learned.load_official_state_dict(official_state_dict_golden)
    rim = [k for k in official_state_dict_golden if k.startswith(CAMERA)
           and k[len(CAMERA):].split(".")[0] in checkpoint.RIM_ATTRIBUTES]
    assert len(rim) == 129 and loaded.unused == tuple(rim)
    assert torch.equal(loaded.model.matcher.dustbin.detach(), official_state_dict_golden[f"{MATCHING}bin_score"])


def test_weights_of_a_reduced_config_load_with_their_widths(tmp_path):
    from learned.checkpoint import load_weights, save_weights
    from learned.configs import get_config

    config = get_config("small")
    model = config.build_model()
    path = tmp_path / "small.pt"
    save_weights(model, path, config.to_dict())
    loaded = load_weights(path)
    a, b = model.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_set_scoring_heads_have_no_official_layout():
    from learned.checkpoint import load_official_state_dict, official_state_dict
    from learned.configs import get_config

    model = get_config("small-pi").build_model()
    with pytest.raises(ValueError, match="no official layout"):
        official_state_dict(model)
    with pytest.raises(ValueError, match="no official layout"):
        load_official_state_dict({}, model)
