"""Every registered refiner side by side on random plane sets, printed as the paper's table.

Problems come from ``planegeom.synth.random_pairs`` (random planes, Gaussian plane noise, a share of wrong
correspondences, a perturbed initial pose). Each refiner runs ``refine_batch`` over all pairs; the
time column is the batch wall time divided by the number of pairs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import planegeom as pg
import planegeom.synth

__all__ = ["DemoConfig", "DEMO_PROBLEMS", "run_demo", "format_demo"]


#: The demo's problems: 8 correspondences per pair, 40 % of them wrong, 3 deg / 5 cm plane noise and an
#: initial pose off by |N(0, 15 deg)| and N(0, 0.6 m) per axis.
DEMO_PROBLEMS = pg.synth.RandomPairsConfig(num_planes=8, outlier_ratio=0.4, normal_noise_deg=3.0, offset_noise_m=0.05,
                                     init_rot_noise_deg=15.0, init_trans_noise_m=0.6)


@dataclass(frozen=True)
class DemoConfig:
    """What ``planegeom demo`` runs: ``pairs`` problems drawn with ``problems`` from ``seed``."""

    pairs: int = 2000
    seed: int = 0
    problems: pg.synth.RandomPairsConfig = DEMO_PROBLEMS


def run_demo(config: DemoConfig = DemoConfig(), methods=None):
    """Run every registered refiner (or ``methods``) on the same problems.

    Returns (summaries, ms per pair, notes) keyed by refiner name; the time is each refiner's batch time
    divided by the number of pairs; notes say why a refiner was left out (unavailable here).
    """
    P = pg.synth.random_pairs(config.pairs, config.problems, seed=config.seed)
    problems = P.problems()
    summaries, ms_per_pair, notes = {}, {}, {}
    # Every refiner that runs on plane-only problems in milliseconds, the baseline first.
    def quick(name):
        cls = pg.refiners.refiner_class(name)
        return not (cls.requires or cls.slow)

    names = methods or sorted(filter(quick, pg.refiners.names()), key=lambda n: (n != "initial", n))
    for name in names:
        reason = pg.refiners.refiner_class(name).unavailable()
        if reason:
            notes[name] = f"unavailable: {reason}"
            continue
        results = pg.refiners.get(name).refine_batch(problems)
        R = np.stack([r.pose.R for r in results])
        t = np.stack([r.pose.t for r in results])
        summaries[name] = pg.pose_summary(pg.rotation_error_deg(R, P.R_gt), pg.translation_error_m(t, P.t_gt))
        ms_per_pair[name] = 1e3 * float(np.mean([r.wall_time_s for r in results]))
    return summaries, ms_per_pair, notes


def format_demo(config: DemoConfig, summaries, ms_per_pair, notes=None) -> str:
    p = config.problems
    title = (f"planegeom {pg.__version__} core demo: {config.pairs} random pairs, {p.num_planes} correspondences each, "
             f"{100 * p.outlier_ratio:.0f}% wrong, plane noise {p.normal_noise_deg:g} deg / {p.offset_noise_m:g} m, "
             f"initial pose noise {p.init_rot_noise_deg:g} deg / {p.init_trans_noise_m:g} m, seed {config.seed}")
    times = {name: f"{ms:.4f}" for name, ms in ms_per_pair.items()}
    lines = [pg.format_pose_table(summaries, title=title, extra_columns={"ms/pair": times})]
    lines += [f"  {name}: {note}" for name, note in (notes or {}).items()]
    return "\n".join(lines)
