"""Choose ``plane-map``'s options on training presets only (``planegeom tune --plane-map``).

1. The Student-t priors of the initial pose's rotation and translation errors (tangent vectors in R^3):
   maximum-likelihood (dof, scale) on the initial poses of ``mp3d-train`` and ``scannet-train``
   together (one prior for both families).
2. Coordinate descent over the other options from there: each option in turn is multiplied and divided
   by its step; a change is kept when it lowers the score, the sum over the training sets of the
   rotation and translation medians each divided by the initial pose's; when a round keeps nothing the
   steps shrink to their square roots.

Training sets: ``mp3d-train`` and ``scannet-train`` with the detections of each level of the paper's
plane-noise ablation (exact, 0.1 m / 5°, 0.2 m / 10°, 0.3 m / 15°; ``DetectionModel.preset``),
``mp3d-realistic-train``, and ``mp3d-train`` with (0.1 m, 5°) detections and a ``CorruptedMatcher`` at
50 % precision / recall: for each (seed, pairs) of ``draws``, that many pairs of each (never the test
seed 0; the defaults, 2000 pairs of seed 1 and 3000 of seed 3, are what the options were chosen on).
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import minimize
from scipy.special import gammaln
from scipy.spatial.transform import Rotation

import planegeom as pg
from planegeom.plane_map import PlaneMapOptions, plane_map

__all__ = ["training_sets", "fit_student_t", "fit_initial_priors", "run_plane_map_tune", "run_nopesac_map_tune", "STEPS",
           "PRIOR_STEPS", "DRAWS", "NOPESAC_MAP_DRAWS"]

#: option -> multiplicative step of the coordinate descent
STEPS = {"rotation_prior_scale_deg": 1.3, "rotation_prior_dof": 1.3, "translation_prior_scale_m": 1.3,
         "translation_prior_dof": 1.3, "outlier_prior": 1.8, "outlier_offset_range_m": 1.8, "level_shrink": 1.25,
         "level_median": 1.5, "level_log_sigma": 1.4, "level_start": 1.3}


def training_sets():
    """{name: training preset} of the tuning sets (module docstring)."""
    from planegeom.synth import get_preset
    from planegeom.synth.observe import CorruptedMatcher, DetectionModel

    out = {}
    for family in ("mp3d", "scannet"):
        base = get_preset(f"{family}-train")
        for level in ("gt", "0.1m-5deg", "0.2m-10deg", "0.3m-15deg"):
            out[f"{family}-train {level}"] = base.replace(detection=DetectionModel.preset(level))
    out["mp3d-realistic-train"] = get_preset("mp3d-realistic-train")
    out["mp3d-train corrupted"] = get_preset("mp3d-train").replace(detection=DetectionModel.preset("0.1m-5deg"),
                                                                  matcher=CorruptedMatcher(precision=0.5, recall=0.5))
    return out


def _arrays(items):
    """Padded correspondence arrays and ground truth of a list of ``PairItem``."""
    problems = [it.problem for it in items]
    R0, t0, n1, d1, n2, d2, valid = pg.pad_problems(problems)
    return {"R0": R0, "t0": t0, "n1": n1, "d1": d1, "n2": n2, "d2": d2, "valid": valid,
            "Rg": np.stack([it.gt.pose.R for it in items]), "tg": np.stack([it.gt.pose.t for it in items])}


def _load(draws, workers: int, progress: bool):
    from planegeom.synth import generate

    data = {}
    for name, preset in training_sets().items():
        items = []
        for seed, pairs in draws:
            items += generate(preset, pairs, seed, workers=workers)
        data[name] = _arrays(items)
        if progress:
            print(f"  {name}: {len(items)} pairs", flush=True)
    return data


def fit_student_t(x: np.ndarray) -> tuple[float, float]:
    """Maximum-likelihood (dof, scale) of an isotropic zero-mean Student-t in R^3 for vectors x (N, 3)."""
    q = np.sum(x * x, axis=1)

    def nll(p):
        nu, c = np.exp(p)
        return -np.mean(gammaln((nu + 3) / 2) - gammaln(nu / 2) - 1.5 * np.log(nu * np.pi) - 3 * np.log(c)
                        - (nu + 3) / 2 * np.log1p(q / (nu * c * c)))

    res = minimize(nll, [0.0, np.log(np.median(np.sqrt(q)))], method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-9})
    nu, c = np.exp(res.x)
    return float(nu), float(c)


def fit_initial_priors(data) -> dict:
    """The initial pose's Student-t priors, fitted on the exact-plane training sets of both families."""
    rot, trans = [], []
    for name in ("mp3d-train gt", "scannet-train gt"):
        d = data[name]
        rot.append(Rotation.from_matrix(d["R0"] @ np.swapaxes(d["Rg"], 1, 2)).as_rotvec())
        trans.append(d["t0"] - d["tg"])
    nu_r, c_r = fit_student_t(np.concatenate(rot))
    nu_t, c_t = fit_student_t(np.concatenate(trans))
    return {"rotation_prior_dof": nu_r, "rotation_prior_scale_deg": float(np.degrees(c_r)),
            "translation_prior_dof": nu_t, "translation_prior_scale_m": c_t}


def _medians(d, R, t):
    return (float(np.median(pg.translation_error_m(t, d["tg"]))), float(np.median(pg.rotation_error_deg(R, d["Rg"]))))


def _score(data, options: PlaneMapOptions, start=("R0", "t0")):
    """(sum over the sets of the rotation and translation medians each divided by the initial pose's, {set:
    (t median, R median)}) of ``plane_map`` from the poses ``start`` (keys of each set's arrays)."""
    total, rows = 0.0, {}
    for name, d in data.items():
        r = plane_map(d[start[0]], d[start[1]], d["n1"], d["d1"], d["n2"], d["d2"], d["valid"], options=options)
        t_med, r_med = _medians(d, r.R, r.t)
        t0_med, r0_med = _medians(d, d["R0"], d["t0"])
        total += t_med / t0_med + r_med / r0_med
        rows[name] = (t_med, r_med)
    return total, rows


def _descend(score, current: PlaneMapOptions, steps: dict, rounds: int, progress: bool):
    """Coordinate descent (module docstring) of ``score(options) -> (score, rows)`` from ``current``;
    returns (best options, best score, log lines)."""
    best, rows = score(current)
    log = [f"start {best:.4f} {rows}"]
    steps = dict(steps)
    for rnd in range(rounds):
        kept = False
        for name, step in steps.items():
            for factor in (step, 1.0 / step):
                try:
                    candidate = dataclasses.replace(current, **{name: getattr(current, name) * factor})
                except ValueError:   # outside the option's range
                    continue
                value, rows = score(candidate)
                if value < best - 1e-3:
                    best, current, kept = value, candidate, True
                    log.append(f"round {rnd}: {name} = {getattr(current, name):.4g} -> {best:.4f} {rows}")
                    if progress:
                        print(log[-1], flush=True)
                    break
        if not kept:
            steps = {k: v ** 0.5 for k, v in steps.items()}
    return current, best, log


DRAWS = ((1, 2000), (3, 3000))


def _check_draws(draws):
    draws = tuple((int(seed), int(pairs)) for seed, pairs in draws)
    if any(seed == 0 for seed, _ in draws):
        raise ValueError("draws: seed 0 is the test seed; tune on other seeds")
    return draws


def run_plane_map_tune(draws=DRAWS, rounds: int = 3, workers: int = 1, progress: bool = True):
    """Fit the priors, then coordinate descent; returns (best options as a dict, best score, log lines)."""
    data = _load(_check_draws(draws), workers, progress)
    start = dataclasses.replace(PlaneMapOptions(), **fit_initial_priors(data))
    current, best, log = _descend(lambda o: _score(data, o), start, STEPS, rounds, progress)
    return {name: getattr(current, name) for name in list(STEPS)}, best, log


#: The options ``planegeom tune --nopesac-map`` chooses, with their coordinate-descent steps: the priors only
PRIOR_STEPS = {name: STEPS[name] for name in ("rotation_prior_scale_deg", "rotation_prior_dof",
                                              "translation_prior_scale_m", "translation_prior_dof")}
#: (seed, pairs) per training set of ``planegeom tune --nopesac-map``
NOPESAC_MAP_DRAWS = ((1, 1500), (3, 1500))


def run_nopesac_map_tune(family: str, draws=NOPESAC_MAP_DRAWS, rounds: int = 2, workers: int = 1, weights=None,
                         progress: bool = True):
    """``nopesac-map``'s MAP priors for ``family`` ("mp3d" or "scannet") on its training sets (those of
    ``training_sets`` of the family): ``nopesac-pi`` with the head ``weights`` (default: nopesac-map's,
    ``learned.map_refiner.HEAD_WEIGHTS[family]``) refines every pair,
    the Student-t priors are fitted by maximum likelihood to its errors (rotation tangent vectors and
    translations), then the coordinate descent over them alone (``PRIOR_STEPS``), ``plane_map`` starting
    at the head's poses, the other options ``plane-map``'s. Returns (the four priors as a dict, best score,
    log lines)."""
    from planegeom import refiners
    from planegeom.synth import generate

    from learned.map_refiner import HEAD_WEIGHTS

    draws = _check_draws(draws)
    sets = {name: preset for name, preset in training_sets().items() if preset.family == family}
    if not sets:
        raise ValueError(f"family: no training sets of {family!r}; expected mp3d or scannet")
    head = refiners.get("nopesac-pi", weights=str(HEAD_WEIGHTS[family] if weights is None else weights))
    data = {}
    for name, preset in sets.items():
        items = [it for seed, pairs in draws for it in generate(preset, pairs, seed, workers=workers)]
        d = _arrays(items)
        results = head.refine_batch([it.problem for it in items])
        d["Rl"] = np.stack([r.pose.R for r in results])
        d["tl"] = np.stack([r.pose.t for r in results])
        data[name] = d
        if progress:
            print(f"  {name}: {len(items)} pairs, head {_medians(d, d['Rl'], d['tl'])}", flush=True)
    rot = np.concatenate([Rotation.from_matrix(d["Rl"] @ np.swapaxes(d["Rg"], 1, 2)).as_rotvec() for d in data.values()])
    trans = np.concatenate([d["tl"] - d["tg"] for d in data.values()])
    (nu_r, c_r), (nu_t, c_t) = fit_student_t(rot), fit_student_t(trans)
    start = dataclasses.replace(PlaneMapOptions(), rotation_prior_dof=nu_r, rotation_prior_scale_deg=float(np.degrees(c_r)),
                                translation_prior_dof=nu_t, translation_prior_scale_m=c_t)
    current, best, log = _descend(lambda o: _score(data, o, start=("Rl", "tl")), start, PRIOR_STEPS, rounds, progress)
    return {name: getattr(current, name) for name in PRIOR_STEPS}, best, log
