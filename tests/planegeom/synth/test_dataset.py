"""The pair-file reader checks the file on load and names the file, the field and the pair; the writer is atomic."""

import json
import os
import textwrap

import numpy as np
import pytest

from planegeom.synth import generate, get_preset, load_dataset, preset_meta, save_dataset
from tests.killed_writer import kill_while_writing, leftovers

#: the arrays every pair file holds (the format of planegeom.synth.dataset), beside format, meta and template_set
REQUIRED = [f"{k}_{x}" for k in ("pose", "initial", "world_from_cam1", "world_from_cam2") for x in "Rt"] + [
    "K", "mask_shape", "overlap", "rank", "match_scores", "source1", "source2",
    *[f"{k}_{x}" for k in ("det1", "det2", "gt1", "gt2") for x in ("count", "normals", "offsets", "masks")],
    "det1_embeddings", "det2_embeddings", *[f"{k}{x}" for k in ("matches", "gt_matches_det", "gt_matches") for x in ("", "_count")]]


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    path = tmp_path_factory.mktemp("set") / "good.npz"
    save_dataset(path, generate("mp3d-realistic", 8, 0), preset_meta(get_preset("mp3d-realistic"), 0, 8))
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return path, arrays


def _write(tmp_path, arrays, name="bad.npz"):
    path = tmp_path / name
    np.savez(path, **arrays)
    return path


def _json(obj):
    return np.frombuffer(json.dumps(obj).encode(), np.uint8)


def test_a_good_file_loads(good):
    ds = load_dataset(good[0])
    assert len(ds) == 8 and ds[7].problem.num_matches >= 0


@pytest.mark.parametrize("field", ["meta", "template_set", *REQUIRED])
def test_a_missing_array_is_named(good, tmp_path, field):
    arrays = {k: v for k, v in good[1].items() if k != field}
    path = _write(tmp_path, arrays)
    with pytest.raises(ValueError, match=rf"bad\.npz.*field '{field}' is missing"):
        load_dataset(path)


def _corrupt(arrays, change):
    out = dict(arrays)
    change(out)
    return out


CORRUPTIONS = {
    "truncated overlap": (lambda a: a.update(overlap=a["overlap"][:3]), r"field '\w+' has 8 entries, but 'overlap' has 3 pairs"),
    "wrong mask_shape": (lambda a: a.update(mask_shape=np.array([7, 7])), r"field 'det1_masks': expected packed masks"),
    "meta a JSON list": (lambda a: a.update(meta=_json([1, 2])), r"field 'meta': expected a JSON object, got a list"),
    "meta not JSON": (lambda a: a.update(meta=np.frombuffer(b"{oops", np.uint8)), r"field 'meta': not JSON text"),
    "float poses as integers": (lambda a: a.update(pose_t=a["pose_t"].astype(np.int64)), r"field 'pose_t': expected a float array"),
    "poses of the wrong shape": (lambda a: a.update(initial_R=a["initial_R"][:, :2]), r"field 'initial_R': expected shape \(n, 3, 3\)"),
    "counts that do not add up": (lambda a: a["det1_count"].__setitem__(2, a["det1_count"][2] + 1),
                                  r"field 'det1_normals' has \d+ rows, but 'det1_count' adds up to"),
    "a negative count": (lambda a: a["matches_count"].__setitem__(4, -1), r"pair 4: field 'matches_count' is negative"),
    "a match out of range": (lambda a: a["matches"].__setitem__((a["matches_count"][:5].sum(), 0), 99),
                             r"pair 5: field 'matches': column 0 indexes planes outside"),
    "a source out of range": (lambda a: a["source2"].__setitem__(a["det2_count"][:6].sum(), 99), r"pair 6: field 'source2'"),
    "a non-unit normal": (lambda a: a["gt1_normals"].__setitem__(a["gt1_count"][:3].sum(), [0.0, 0.0, 2.0]),
                          r"pair 3: fields 'gt1_normals' / 'gt1_offsets'"),
    "a reflection": (lambda a: a["pose_R"].__setitem__(1, -np.eye(3)), r"pair 1: field 'pose_R': not a rotation"),
    "NaN offsets": (lambda a: a["det2_offsets"].__setitem__(0, np.nan), r"field 'det2_offsets': contains NaN"),
    "unknown family": (lambda a: a.update(template_set=_json(["mp3d"] * 7 + ["kitchen"])), r"field 'template_set'"),
    "wrong template_probs": (lambda a: a.update(template_probs=a["template_probs"][:, :, :5]), r"field 'template_probs'"),
    "embeddings of two widths": (lambda a: a.update(det2_embeddings=a["det2_embeddings"][:, :3]), r"field 'det2_embeddings'"),
}


@pytest.mark.parametrize("case", CORRUPTIONS)
def test_a_corrupted_file_is_refused_naming_the_file_and_the_field(good, tmp_path, case):
    change, message = CORRUPTIONS[case]
    arrays = {k: v.copy() for k, v in good[1].items()}
    change(arrays)
    path = _write(tmp_path, arrays)
    with pytest.raises(ValueError, match=r"^path: '.*bad\.npz': .*" + message):
        load_dataset(path)


def test_a_pair_that_does_not_decode_names_the_pair(good, tmp_path):
    arrays = {k: v.copy() for k, v in good[1].items()}
    arrays["match_scores"][arrays["matches_count"][:2].sum()] = 7.0   # a score outside [0, 1] in pair 2
    ds = load_dataset(_write(tmp_path, arrays))
    ds[1]
    with pytest.raises(ValueError, match=r"bad\.npz': pair 2: match_scores"):
        ds[2]


def test_the_path_is_used_as_given(good, tmp_path):
    ds = load_dataset(good[0])
    save_dataset(tmp_path / "nosuffix", list(ds), ds.meta)
    assert sorted(os.listdir(tmp_path)) == ["nosuffix"]
    assert len(load_dataset(tmp_path / "nosuffix")) == 8


_SLOW_WRITER = textwrap.dedent("""
    import sys, time
    import numpy as np
    from planegeom.synth import load_dataset, save_dataset
    import planegeom.synth.dataset as dataset

    real = np.savez_compressed
    def slow(file, **arrays):          # write part of the file, then hang: the parent kills us mid-write
        file.write(b"PK\\x03\\x04 partial")
        file.flush()
        print("writing", flush=True)
        time.sleep(60)
    dataset.np.savez_compressed = slow
    ds = load_dataset(sys.argv[1])
    save_dataset(sys.argv[1], list(ds), {"preset": "overwritten"})
""")


def test_a_kill_during_the_write_leaves_the_old_file(good, tmp_path):
    target = tmp_path / "set.npz"
    target.write_bytes(good[0].read_bytes())
    kill_while_writing(_SLOW_WRITER, str(target))
    assert target.read_bytes() == good[0].read_bytes()
    assert load_dataset(target).meta["preset"] == "mp3d-realistic"
    assert leftovers(tmp_path, "set.npz") == []   # only the killed writer's hidden temporary, if any
