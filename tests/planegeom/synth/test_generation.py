"""The synthetic benchmark: exact ground truth, determinism (serial and parallel), presets, the file format."""

import dataclasses
import os

import numpy as np
import pytest

from planegeom import warp_planes
from planegeom.synth import load_dataset
from planegeom.synth import save_dataset
from planegeom.synth.observe import AppearanceModel
from planegeom.camera import MP3D_K
from planegeom.synth import PRESETS, generate, generate_pair, get_preset, preset_meta, stream
from planegeom.synth import camera_search, render
from planegeom.synth import generation as synthetic
from planegeom.camera import scale_intrinsics
from planegeom.camera import pixel_rays

pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def realistic_items():
    return generate("mp3d-realistic", 4, seed=3)


@pytest.fixture(scope="module")
def like_items():
    return generate("mp3d-like", 4, seed=1)


def test_depth_of_every_pixel_lies_on_its_plane():
    # Pixels that see nothing (through a door onto nothing) have no depth; across the first four pairs
    # at least 80 % of all pixels are hits, and every hit satisfies n . X = d of its plane.
    preset = get_preset("mp3d-like")
    from planegeom import Pose
    from planegeom.synth.camera_search import room_camera_pairs

    size = preset.resolution
    rays = pixel_rays(scale_intrinsics(MP3D_K, size), size)
    hits = pixels = 0
    for index in range(4):
        scene, renderer, (gt,) = room_camera_pairs(preset, 0, index)  # one pair per room
        for w in (gt.world_from_cam1, gt.world_from_cam2):
            ids, depth = renderer.render(w, MP3D_K, size=size)
            n, d = scene.planes_in_camera(w)
            hit = ids >= 0
            assert np.all(np.isinf(depth[~hit]))
            X = rays[hit] * depth[hit][:, None]
            residual = np.einsum("ij,ij->i", X, n[ids[hit]]) - d[ids[hit]]
            assert np.abs(residual).max() < 1e-6
            hits, pixels = hits + hit.sum(), pixels + hit.size
    assert hits > 0.8 * pixels
    assert isinstance(generate_pair(preset, 0, 2).gt.pose, Pose)


@pytest.mark.parametrize("fixture", ["like_items", "realistic_items"])
def test_ground_truth_correspondences_transfer_with_the_pose(fixture, request):
    for item in request.getfixturevalue(fixture):
        gt = item.gt
        i, j = gt.gt_matches.T
        n, d = warp_planes(gt.planes1.normals[i], gt.planes1.offsets[i], gt.pose.R, gt.pose.t)
        np.testing.assert_allclose(n, gt.planes2.normals[j], atol=1e-9)
        np.testing.assert_allclose(d, gt.planes2.offsets[j], atol=1e-9)
        assert 0.005 <= gt.overlap <= 0.70 and len(i) >= 1


def test_oracle_presets_match_exactly(like_items):
    for item in like_items:
        p, gt = item.problem, item.gt
        assert np.array_equal(np.sort(p.matches, axis=0), np.sort(gt.matches, axis=0))
        n1, d1, n2, d2 = p.correspondences()
        n, d = warp_planes(n1, d1, gt.pose.R, gt.pose.t)
        np.testing.assert_allclose(n, n2, atol=1e-9)
        np.testing.assert_allclose(d, d2, atol=1e-9)
        assert p.planes1.embeddings.shape[1] == 256 and p.template_probs is not None


def test_mp3d_pairs_are_upright(like_items):
    from planegeom.camera import MP3D_UP_AXIS

    for item in like_items:
        np.testing.assert_allclose(item.gt.pose.R @ np.array(MP3D_UP_AXIS), MP3D_UP_AXIS, atol=1e-9)
        assert abs(item.gt.pose.t @ np.array(MP3D_UP_AXIS)) < 1e-9


def test_same_seed_same_bytes_serial_or_parallel(tmp_path):
    serial = generate("scannet-realistic", 3, seed=5)
    parallel = generate("scannet-realistic", 3, seed=5, workers=2)
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    meta = preset_meta(get_preset("scannet-realistic"), 5, 3)
    save_dataset(a, serial, meta)
    save_dataset(b, parallel, meta)
    za, zb = np.load(a), np.load(b)
    assert za.files == zb.files
    for k in za.files:
        assert za[k].tobytes() == zb[k].tobytes(), k
    # a later start index gives the same pair as the full run
    assert generate("scannet-realistic", 1, seed=5, start=2)[0].gt.pose.R.tobytes() == serial[2].gt.pose.R.tobytes()
    other = generate("scannet-realistic", 1, seed=6)[0]
    assert other.gt.pose.R.tobytes() != serial[0].gt.pose.R.tobytes()


def test_rooms_observed_together_give_the_same_bytes_serial_parallel_or_from_any_start(tmp_path):
    # Training streams observe a room's pairs together (one initial-pose draw, one batched Sinkhorn):
    # a pair must still be the same bytes whichever chunk or start index produced it.
    name = "scannet-realistic-train"
    assert get_preset(name).pairs_per_room == 16
    serial = generate(name, 18, seed=4)          # a whole room and two pairs of the next
    parallel = generate(name, 18, seed=4, workers=2)
    late = generate(name, 2, seed=4, start=15)   # the last pair of room 0, the second of room 1
    meta = preset_meta(get_preset(name), 4, 18)
    files = []
    for k, items in enumerate((serial, parallel, serial[15:17], late)):
        files.append(tmp_path / f"{k}.npz")
        save_dataset(files[-1], items, meta)
    z = [np.load(f) for f in files]
    for a, b in ((z[0], z[1]), (z[2], z[3])):
        assert a.files == b.files
        for key in a.files:
            assert a[key].tobytes() == b[key].tobytes(), key
    assert len({it.problem.initial.t.tobytes() for it in serial}) == 18   # one draw per pair, not per room


def test_pairs_of_a_room_share_appearance_codes():
    # Without view noise a plane's embedding is its code, the same in every pair of its room.
    preset = get_preset("mp3d-train").replace(appearance=AppearanceModel(view_noise=0.0), pairs_per_room=4)
    seen, shared = {}, 0
    _, _, gts = camera_search.room_camera_pairs(preset, 2, 0)      # the scene's plane ids of each view
    for item, gt in zip(generate(preset, 4, seed=2), gts):
        for planes, ids, source in ((item.problem.planes1, gt.ids1, item.gt.source1),
                                    (item.problem.planes2, gt.ids2, item.gt.source2)):
            for k in np.flatnonzero(source >= 0):
                code = seen.setdefault(int(ids[source[k]]), planes.embeddings[k].tobytes())
                shared += code == planes.embeddings[k].tobytes()
                assert code == planes.embeddings[k].tobytes()
    assert shared > 2 * len(seen)     # planes seen in several views of the room


def test_file_round_trip(tmp_path, realistic_items):
    path = tmp_path / "set.npz"
    save_dataset(path, realistic_items, preset_meta(get_preset("mp3d-realistic"), 3, 4))
    ds = load_dataset(path)
    assert len(ds) == 4 and ds.meta["preset"] == "mp3d-realistic" and ds.meta["seed"] == 3
    for a, b in zip(realistic_items, ds):
        for x, y in ((a.problem.planes1, b.problem.planes1), (a.gt.planes2, b.gt.planes2)):
            assert np.array_equal(x.normals, y.normals) and np.array_equal(x.offsets, y.offsets)
            assert np.array_equal(x.masks, y.masks)
        assert np.array_equal(a.problem.planes2.embeddings, b.problem.planes2.embeddings)
        assert np.array_equal(a.problem.matches, b.problem.matches)
        assert np.array_equal(a.problem.match_scores, b.problem.match_scores)
        assert np.array_equal(a.problem.initial.R, b.problem.initial.R)
        assert np.array_equal(a.gt.matches, b.gt.matches) and np.array_equal(a.gt.source1, b.gt.source1)
        assert a.gt.rank == b.gt.rank and a.gt.overlap == b.gt.overlap
        for p, q in zip(a.problem.template_probs, b.problem.template_probs):
            assert np.array_equal(p, q)
    assert np.array_equal(ds.ground_truth_poses().t, np.stack([it.gt.pose.t for it in realistic_items]))


def test_rgb_preset_renders_images_and_full_resolution_masks():
    preset = get_preset("mp3d-like").replace(rgb=True)
    item = generate(preset, 1, seed=0)[0]
    assert item.problem.image1.shape == (480, 640, 3) and item.problem.image1.dtype == np.uint8
    assert item.problem.planes1.masks.shape[1:] == (480, 640) and item.gt.planes2.masks.shape[1:] == (480, 640)


def test_stream_continues_the_set_serial_or_parallel():
    s = stream("mp3d-train", seed=2)
    first = [next(s) for _ in range(2)]
    again = generate("mp3d-train", 2, seed=2)
    assert first[1].gt.pose.t.tobytes() == again[1].gt.pose.t.tobytes()
    par = stream("mp3d-train", seed=2, workers=2)
    items = [next(par) for _ in range(2)]
    par.close()
    assert [it.gt.pose.t.tobytes() for it in items] == [it.gt.pose.t.tobytes() for it in first]
    assert first[0].problem.planes1.masks.shape[1:] == (24, 32)  # training streams: coarse masks


def test_closing_a_parallel_stream_stops_its_workers():
    import multiprocessing as mp

    before = set(mp.active_children())        # e.g. a reusable joblib executor of another test
    s = stream("scannet-train", seed=3, workers=2)
    first = next(s)
    ours = set(mp.active_children()) - before
    assert len(ours) == 2
    s.close()
    assert not [p for p in ours if p.is_alive()]
    assert generate("scannet-train", 1, seed=3, workers=2)[0].gt.pose.t.tobytes() == first.gt.pose.t.tobytes()


_OPEN_STREAM_AT_EXIT = """
import itertools
from planegeom.synth import stream
if __name__ == "__main__":
    s = stream("scannet-train", seed=3, workers=2)
    print(len(list(itertools.islice(s, 20))), flush=True)
"""


def _run_script(tmp_path, text: str, **popen):
    """A Python child running ``text`` with this checkout on its path, as ``subprocess.Popen``."""
    import subprocess
    import sys
    from pathlib import Path

    import planegeom

    script = tmp_path / "script.py"
    script.write_text(text)
    root = str(Path(planegeom.__file__).resolve().parents[1])   # this checkout, installed or not
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([root, os.environ.get("PYTHONPATH", "")]))
    return subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, **popen)


def test_a_parallel_stream_left_open_does_not_hang_the_interpreter_at_exit(tmp_path):
    import subprocess

    with _run_script(tmp_path, _OPEN_STREAM_AT_EXIT) as child:
        try:
            out, err = child.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            child.kill()
            raise
    assert child.returncode == 0, err
    assert out.strip() == "20"
    assert "leaked" not in err


_STREAM_UNTIL_KILLED = """
import itertools, time
from planegeom.synth import stream
if __name__ == "__main__":
    s = stream("scannet-train", seed=3, workers=2)
    print(len(list(itertools.islice(s, 40))), flush=True)
    time.sleep(600)
"""


def _process_tree(root: int) -> set[int]:
    """``root`` and its descendants (Linux /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(entry))
    tree, todo = set(), [root]
    while todo:
        pid = todo.pop()
        tree.add(pid)
        todo.extend(children.get(pid, ()))
    return tree


def _shm_files_in_use(pids) -> set[str]:
    """The /dev/shm files the processes map (named semaphores and shared memory are mapped files)."""
    found = set()
    for pid in pids:
        try:
            with open(f"/proc/{pid}/maps") as f:
                found |= {line.split(maxsplit=5)[-1].strip() for line in f if "/dev/shm/" in line}
        except OSError:
            continue
    return found


@pytest.mark.skipif(not os.path.exists(f"/proc/{os.getpid()}/maps") or not os.path.isdir("/dev/shm"),
                    reason="needs Linux /proc and /dev/shm")
def test_a_killed_parallel_run_leaves_nothing_in_dev_shm(tmp_path):
    # A parallel stream (parent, workers, resource tracker) uses no named resource in /dev/shm, so a
    # SIGKILL of the whole group can leave none behind (a ProcessPoolExecutor maps 5 named semaphores).
    import signal

    with _run_script(tmp_path, _STREAM_UNTIL_KILLED, start_new_session=True) as child:
        try:
            assert child.stdout.readline().strip() == "40", child.stderr.read()
            tree = _process_tree(child.pid)
            in_use = _shm_files_in_use(tree)
        finally:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    assert len(tree) >= 3          # the parent and its two workers (and the resource tracker)
    assert in_use == set()
    assert not [f for f in in_use if os.path.exists(f)]


def test_no_pairs_start_no_pool(monkeypatch):
    def no_pool(*args):
        raise AssertionError("a pool was started for no pairs")

    monkeypatch.setattr(synthetic, "_parallel_chunks", no_pool)
    assert generate("scannet-train", 0, seed=3, workers=2) == []


def test_chunks_split_at_room_boundaries():
    from planegeom.synth.generation import _chunk_step, _chunks

    # A chunk holds whole rooms (at least 8 pairs), so room boundaries are multiples of its step.
    assert [_chunk_step(get_preset("mp3d-like").replace(pairs_per_room=k)) for k in (1, 3, 8, 32)] == [8, 9, 8, 32]
    assert [list(c) for c in _chunks(5, 20, 8)] == [[5, 6, 7], list(range(8, 16)), [16, 17, 18, 19]]
    assert [list(c) for c in _chunks(0, 8, 8)] == [list(range(8))]
    assert list(_chunks(3, 3, 8)) == []
    endless = _chunks(30, None, 16)
    assert [next(endless) for _ in range(2)] == [range(30, 32), range(32, 48)]


def _screen_everything(preset, scene, renderer, w1, w2, keep_draw, attempt, A, want):
    """Reference for ``_screen_block``: every candidate screened in one render, then each relative pose's
    screen-passing candidates fine-checked in order."""
    from planegeom.synth.camera_search import _render_pairs
    from planegeom.synth.views import image_overlap, pair_ground_truth, shared_planes

    lo, hi = preset.overlap_range
    ids1, depth1, ids2, depth2 = _render_pairs(renderer, w1, w2, preset.screen_resolution)
    ok = shared_planes(ids1, ids2, preset.min_area_fraction) >= preset.min_matches
    overlap = image_overlap(depth1, depth2, w2.inverse().compose(w1), scale_intrinsics(MP3D_K, preset.screen_resolution))
    ok &= (lo <= overlap) & (overlap <= hi) & (keep_draw < np.exp(-overlap / preset.overlap_decay))
    found, taken = [], set()
    for k in np.flatnonzero(ok):
        if attempt[k] in taken or len(found) == want:
            continue
        views = tuple(x[0] for x in _render_pairs(renderer, w1[k:k + 1], w2[k:k + 1], preset.resolution))
        gt = pair_ground_truth(scene, w1[k], w2[k], *views, scale_intrinsics(MP3D_K, preset.resolution),
                               min_area_fraction=preset.min_area_fraction)
        if lo <= gt.overlap <= hi and gt.matches.shape[0] >= preset.min_matches:
            taken.add(attempt[k])
            found.append(gt)
    return found


@pytest.mark.parametrize("name, changes", [("mp3d-train", {}), ("scannet-train", {"resolution": (64, 48)}),
                                           ("mp3d-like", {"pairs_per_room": 3})])
def test_lazy_screening_keeps_the_pairs_of_screening_every_candidate(monkeypatch, name, changes):
    # _screen_block renders a candidate only when its outcome can matter, and not at all when its views
    # cannot overlap; the pairs must be those that screening every candidate of the block gives, in the
    # same order.
    preset = get_preset(name).replace(**changes)
    blocks, blind = [], []

    def recording(*args):
        out = original(*args)
        blocks.append((args, out))
        return out

    def recording_blind(*args):
        out = original_blind(*args)
        blind.append(out)
        return out

    original, original_blind = camera_search._screen_block, camera_search._views_cannot_overlap
    monkeypatch.setattr(camera_search, "_screen_block", recording)
    monkeypatch.setattr(camera_search, "_views_cannot_overlap", recording_blind)
    generate(preset, 2 * preset.pairs_per_room, seed=4)
    assert sum(len(out) for _, out in blocks) == 2 * preset.pairs_per_room
    assert np.concatenate(blind).any()   # some candidates went unrendered
    for args, out in blocks:
        expected = _screen_everything(*args)
        assert len(out) == len(expected)
        for a, b in zip(out, expected):
            assert a.world_from_cam1.t.tobytes() == b.world_from_cam1.t.tobytes()
            assert a.world_from_cam2.R.tobytes() == b.world_from_cam2.R.tobytes()
            assert a.overlap == b.overlap and np.array_equal(a.matches, b.matches)


def test_presets_are_named_and_listed():
    for name in ("mp3d-like", "scannet-like", "mp3d-realistic", "scannet-realistic", "mp3d-noise-0.1m-5deg",
                 "mp3d-noise-0.3m-15deg", "mp3d-train"):
        assert PRESETS[name].name == name
    with pytest.raises(ValueError, match="preset"):
        get_preset("nyu-like")


@pytest.mark.parametrize("change, match", [
    ({"resolution": (100, 100)}, "resolution"), ({"min_area_fraction": 0.0}, "min_area_fraction"),
    ({"overlap_range": (0.5, 0.2)}, "overlap_range"), ({"matcher": "magic"}, "matcher"),
    ({"placements": 0}, "placements"), ({"overlap_decay": -1.0}, "overlap_decay"),
    ({"screen_resolution": (30, 30)}, "screen_resolution"), ({"screen_resolution": (320, 240)}, "screen_resolution"),
])
def test_bad_preset_knobs(change, match):
    with pytest.raises(ValueError, match=match):
        dataclasses.replace(get_preset("mp3d-like"), **change)


def test_bad_generate_arguments_and_files(tmp_path):
    with pytest.raises(ValueError, match="n"):
        generate("mp3d-like", -1)
    with pytest.raises(ValueError, match="workers"):
        generate("mp3d-like", 1, workers=0)
    with pytest.raises(ValueError, match="no such file"):
        load_dataset(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="not a readable"):
        load_dataset(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="format"):
        load_dataset(other)


def test_file_round_trip_with_a_view_without_detections(tmp_path, realistic_items):
    from planegeom import PairProblem, PlaneSet

    item = realistic_items[0]
    H, W = item.problem.planes1.masks.shape[1:]
    empty = PlaneSet(np.zeros((0, 3)), np.zeros(0), masks=np.zeros((0, H, W), bool), embeddings=np.zeros((0, 256)))
    p = item.problem
    problem = PairProblem(empty, p.planes2, np.zeros((0, 2), np.int64), p.initial, p.K, match_scores=np.zeros(0),
                          template_probs=p.template_probs, template_set=p.template_set)
    gt = dataclasses.replace(item.gt, matches=np.zeros((0, 2), np.int64), source1=np.zeros(0, np.int64))
    path = tmp_path / "empty.npz"
    save_dataset(path, [dataclasses.replace(item, problem=problem, gt=gt)], preset_meta(get_preset("mp3d-realistic"), 3, 1))
    back = load_dataset(path)[0]
    assert len(back.problem.planes1) == 0 and back.problem.planes1.masks.shape == (0, H, W)
    assert np.array_equal(back.problem.planes2.masks, p.planes2.masks)


def test_worker_processes_cast_rays_with_one_thread(monkeypatch):
    # A parallel run has one process per CPU: its renderers must not start more ray-casting threads.
    preset = get_preset("scannet-train").replace(pairs_per_room=1)
    monkeypatch.setattr(render, "ray_threads", None)
    _, renderer, _ = camera_search.room_camera_pairs(preset, 0, 0)
    assert renderer._threads == (len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 0)
    import threadpoolctl

    limits = []   # this test process keeps its BLAS threads
    monkeypatch.setattr(threadpoolctl, "threadpool_limits", limits.append)
    synthetic._init_worker()
    _, renderer, _ = camera_search.room_camera_pairs(preset, 0, 0)
    assert renderer._threads == 1 and limits == [1]


def test_worker_processes_run_blas_with_one_thread():
    # OpenBLAS would start a thread per CPU in every worker (RGB shading's products are large enough).
    import multiprocessing as mp

    from threadpoolctl import threadpool_info

    with mp.get_context("spawn").Pool(1, synthetic._init_worker) as pool:
        pools = pool.apply(threadpool_info)
    assert any(p["internal_api"] == "openblas" for p in pools), pools
    assert all(p["num_threads"] == 1 for p in pools), pools
