"""A few synthetic pairs as ``ObservedPair``s with their cameras, shared by the io tests."""

from functools import lru_cache

import planegeom.io as pio


@lru_cache(maxsize=None)
def synthetic_observed(n: int = 3, rgb: bool = False):
    """(pairs, cameras): ``n`` pairs of mp3d-like (seed 0) as ``ObservedPair``s built from their ground
    truth (true planes with masks, true correspondences as candidates) and their (world_from_cam1,
    world_from_cam2)."""
    from planegeom.synth import generate, get_preset

    preset = get_preset("mp3d-like").replace(rgb=rgb)
    items = generate(preset, n, 0)
    pairs, cameras = [], []
    for i, it in enumerate(items):
        gt = it.gt
        pairs.append(pio.ObservedPair(gt.planes1, gt.planes2, it.problem.K, matches=gt.gt_matches,
                                      image1=it.problem.image1, image2=it.problem.image2,
                                      truth=pio.PairTruth(gt.pose, gt.gt_matches), name=f"pair {i}"))
        cameras.append((gt.world_from_cam1, gt.world_from_cam2))
    return tuple(pairs), tuple(cameras)
