"""Pose accuracy per noise level and family: a chosen refiner beside the paper's NOPE-SAC rows and the
current best rows, on the synthetic test presets (``planegeom accuracy``).

The sets are the paper's plane-noise ablation (tab:plane_noise_ab: exact planes, (0.1 m, 5°), (0.2 m,
10°), (0.3 m, 15°), GT correspondences) on ``mp3d-like`` / ``mp3d-noise-*`` (its Matterport3D rows) and
``scannet-like`` / ``scannet-noise-*`` (its ScanNet rows), and two sets where half of the matches are
wrong, beside the paper's main Matterport3D row (tab:cam_pose, NOPE-SAC-Reg: 0.52 m, 2.77°):
``mp3d-realistic`` (detection noise at (0.1 m, 5°), misses, spurious planes, the Sinkhorn matcher at
about 50 % precision and recall) and ``mp3d-noise-0.1m-5deg`` with a ``CorruptedMatcher`` at 50 %
precision and 50 % recall (``mp3d-corrupted``). Each set is ``pairs`` pairs of seed ``seed`` (0, the
project's test seed; no option of any refiner was chosen on it), generated once and cached as an npz
file under ``cache_dir`` (reused only when its stored seed, size, data version and preset knobs match).

For each set every method runs as one ``refine_batch`` (time per pair is the batch time over the
pairs); a method that cannot serve the set (learned weights missing for a family, an upright refiner
on ScanNet pairs, which are not upright) is reported as skipped with the reason. The report gives, per set, each row's translation and rotation medians,
means and threshold shares beside the paper's row, and the goal check: the chosen refiner's margins
over the paper's medians (positive: better). ``planegeom accuracy --json`` writes it as a results record.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import planegeom as pg
from planegeom.files import atomic_write_path

from .paper import SECTIONS, paper_tables

__all__ = ["AccuracySet", "ACCURACY_SETS", "AccuracyConfig", "run_accuracy", "format_accuracy", "accuracy_headline",
           "paper_plane_noise_rows"]

LEVELS = ("exact", "0.1m-5deg", "0.2m-10deg", "0.3m-15deg")
#: the row labels of tab:plane_noise_ab for each level
_PAPER_LEVEL_ROWS = {"exact": "w/ GT", "0.1m-5deg": "(0.1m, 5°)", "0.2m-10deg": "(0.2m, 10°)", "0.3m-15deg": "(0.3m, 15°)"}


@dataclass(frozen=True)
class AccuracySet:
    """A benchmark set: its name, family ("mp3d" or "scannet"), condition, the preset it is drawn from
    (a name of ``planegeom.synth.PRESETS``, with a ``CorruptedMatcher`` when ``corrupted``) and the paper
    row it is compared with: (table label, row label)."""

    name: str
    family: str
    condition: str
    preset: str
    paper: tuple[str, str]
    corrupted: bool = False

    def make_preset(self):
        from planegeom.synth import get_preset
        from planegeom.synth.observe import CorruptedMatcher

        preset = get_preset(self.preset)
        if self.corrupted:
            preset = preset.replace(name=self.name, matcher=CorruptedMatcher(precision=0.5, recall=0.5))
        return preset


def _sets() -> dict[str, AccuracySet]:
    out = {}
    for family in ("mp3d", "scannet"):
        for level in LEVELS:
            preset = f"{family}-like" if level == "exact" else f"{family}-noise-{level}"
            out[preset] = AccuracySet(preset, family, level, preset, ("plane_noise_ab", _PAPER_LEVEL_ROWS[level]))
    main = ("cam_pose", "NOPE-SAC-Reg (ours)")
    out["mp3d-realistic"] = AccuracySet("mp3d-realistic", "mp3d", "50 % wrong matches, realistic detections",
                                        "mp3d-realistic", main)
    out["mp3d-corrupted"] = AccuracySet("mp3d-corrupted", "mp3d", "50 % wrong matches at (0.1 m, 5°)",
                                        "mp3d-noise-0.1m-5deg", main, corrupted=True)
    return out


#: The sets by name, in report order.
ACCURACY_SETS = _sets()

#: The rows run by default: the chosen refiner, its upright variant and the best existing rows.
DEFAULT_METHODS = ("nopesac-map", "nopesac-map-upright", "plane-map", "plane-map-upright", "closed-form", "ransac-3pl",
                   "oneplane-soft", "nume-ref-2", "nopesac-pi")


@dataclass(frozen=True)
class AccuracyConfig:
    """sets: names of ``ACCURACY_SETS``; pairs per set (>= 1) of seed ``seed``; methods: refiner names;
    chosen: the refiner whose margins over the paper are checked; cache_dir: where generated sets are
    kept (None: not kept); workers: processes generating a set (the bytes do not depend on it)."""

    sets: tuple[str, ...] = tuple(ACCURACY_SETS)
    pairs: int = 1000
    seed: int = 0
    methods: tuple[str, ...] = DEFAULT_METHODS
    chosen: str = "nopesac-map"
    cache_dir: str | None = "results/cache"
    workers: int = 2

    def __post_init__(self):
        unknown = [s for s in self.sets if s not in ACCURACY_SETS]
        if unknown:
            raise ValueError(f"sets: unknown set(s) {unknown}; available: {', '.join(ACCURACY_SETS)}")
        for name in ("pairs", "workers"):
            pg.validate.integer(getattr(self, name), name, minimum=1)
        pg.validate.integer(self.seed, "seed", minimum=0)
        for name in self.methods:
            pg.refiners.refiner_class(name)  # raises ValueError naming unknown refiners
        if self.chosen not in self.methods:
            raise ValueError(f"chosen: {self.chosen!r} is not among the methods {list(self.methods)}")


def paper_plane_noise_rows() -> dict:
    """{(table, section, row): the paper's values} of ``plane_noise_ab`` and ``cam_pose`` (``bench.paper``)."""
    tables = paper_tables()
    out = {}
    for table in ("plane_noise_ab", "cam_pose"):
        for section, rows in tables[table]["sections"].items():
            for r in rows:
                out[(table, section, r["row"])] = {k: v for k, v in r.items() if k != "row"}
    return out


#: Fields of a set's stored description that label it without changing its pairs.
_LABELS = ("planegeom", "preset", "name", "family", "kind", "split")


def _meta_matches(stored: dict, expected: dict) -> bool:
    """Whether a stored set is the expected one: the same seed, size, data version and preset knobs (labels
    aside: a set made before a preset gained a label is the same set)."""
    strip = lambda m: {k: (strip(v) if isinstance(v, dict) else v) for k, v in m.items() if k not in _LABELS}
    return strip(stored) == strip(expected)


def _load_or_generate(s: AccuracySet, config: AccuracyConfig, progress: bool):
    """The set's items, from the cache when it holds this exact set, else generated (and cached)."""
    from planegeom.synth import generate, load_dataset, preset_meta, save_dataset

    preset = s.make_preset()
    meta = preset_meta(preset, config.seed, config.pairs)
    path = None
    if config.cache_dir:
        path = Path(config.cache_dir) / f"{s.name}-seed{config.seed}-n{config.pairs}.npz"
        if path.is_file():
            ds = load_dataset(path)
            if _meta_matches(ds.meta, meta):
                return list(ds), "cache"
    start = time.perf_counter()
    items = generate(preset, config.pairs, config.seed, workers=config.workers, progress=progress)
    how = f"generated in {time.perf_counter() - start:.0f} s"
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_path(path, lambda tmp: save_dataset(tmp, items, meta), name="cache_dir")
    return items, how


#: Families whose pairs are upright (DESIGN.md: MP3D cameras share pitch and have no roll).
UPRIGHT_FAMILIES = ("mp3d",)


def _is_upright(cls) -> bool:
    return getattr(cls.Options(), "upright_axis", None) is not None


def _run_method(name: str, items, family: str = "mp3d") -> dict:
    cls = pg.refiners.refiner_class(name)
    if _is_upright(cls) and family not in UPRIGHT_FAMILIES:
        return {"note": f"skipped: {family} pairs are not upright (the refiner assumes an up axis)"}
    missing = sorted({m for it in items for m in cls.missing(it.problem)})
    if missing:
        return {"note": f"skipped: the problems have no {', '.join(missing)}"}
    reason = cls.unavailable()
    if reason:
        return {"note": f"unavailable: {reason}"}
    refiner = pg.refiners.get(name)
    problems = [it.problem for it in items]
    start = time.perf_counter()
    try:
        results = refiner.refine_batch(problems)
    except ValueError as exc:   # e.g. no learned weights for this family: reported, never replaced
        return {"note": f"skipped: {exc}"}
    seconds = time.perf_counter() - start
    R = np.stack([r.pose.R for r in results])
    t = np.stack([r.pose.t for r in results])
    rot = pg.rotation_error_deg(R, np.stack([it.gt.pose.R for it in items]))
    trans = pg.translation_error_m(t, np.stack([it.gt.pose.t for it in items]))
    statuses: dict[str, int] = {}
    for r in results:
        statuses[r.status] = statuses.get(r.status, 0) + 1
    return {"summary": pg.pose_summary(rot, trans).as_dict(), "ms_per_pair": 1e3 * seconds / len(items),
            "statuses": statuses}


def run_accuracy(config: AccuracyConfig = AccuracyConfig(), *, progress: bool = False) -> dict:
    """Run every method on every set; returns the report as plain data."""
    paper = paper_plane_noise_rows()
    sets = {}
    for name in config.sets:
        s = ACCURACY_SETS[name]
        if progress:
            print(f"  {name}: preparing {config.pairs} pairs (seed {config.seed}) ...", flush=True)
        items, source = _load_or_generate(s, config, progress)
        methods = {}
        for m in config.methods:
            if progress:
                print(f"  {name}: running {m} ...", flush=True)
            methods[m] = _run_method(m, items, s.family)
        table, row = s.paper
        paper_row = paper.get((table, SECTIONS[s.family], row))
        initial = methods.get("initial") or _run_method("initial", items)
        sets[name] = {"family": s.family, "condition": s.condition, "preset": s.preset, "corrupted": s.corrupted,
                      "pairs": len(items), "source": source, "paper": {"table": table, "row": row, "values": paper_row},
                      "initial": initial.get("summary"), "methods": methods}
    return {"config": dataclasses.asdict(config), "planegeom": pg.__version__, "sets": sets,
            "goal": _goal(config, sets)}


def _goal(config: AccuracyConfig, sets: dict) -> dict:
    """Per set: the chosen refiner's margins over the paper's medians (paper minus ours; > 0 is better)."""
    out = {}
    for name, s in sets.items():
        ours = s["methods"][config.chosen].get("summary")
        paper = s["paper"]["values"]
        if ours is None or paper is None:
            out[name] = None
            continue
        dt = paper["trans_median_m"] - ours["trans_median_m"]
        dr = paper["rot_median_deg"] - ours["rot_median_deg"]
        out[name] = {"trans_margin_m": dt, "rot_margin_deg": dr, "met": bool(dt > 0 and dr > 0)}
    return out


_COLUMNS = (("t med", "trans_median_m", "{:.3f}"), ("t mean", "trans_mean_m", "{:.3f}"),
            ("t<=0.5m", "trans_le_0.5m_pct", "{:.1f}%"), ("R med", "rot_median_deg", "{:.2f}"),
            ("R mean", "rot_mean_deg", "{:.2f}"), ("R<=15°", "rot_le_15deg_pct", "{:.1f}%"))


def format_accuracy(report: dict) -> str:
    """The report as text: one block per set, the paper's row first, then the initial pose and each method."""
    cfg = report["config"]
    lines = [f"planegeom {report['planegeom']}: pose accuracy, {cfg['pairs']} pairs per set (seed {cfg['seed']}); "
             f"chosen refiner {cfg['chosen']!r}; errors against the ground-truth cam2_from_cam1"]
    width = max(len(m) for m in list(cfg["methods"]) + ["paper (real data)"]) + 2
    head = "".join(f"{c:>10}" for c, _, _ in _COLUMNS)
    cell = lambda row, key, fmt: f"{'-' if row.get(key) is None else fmt.format(row[key]):>10}"
    for name, s in report["sets"].items():
        lines.append("")
        lines.append(f"{name}: {s['condition']} ({s['family']}, {s['pairs']} pairs, {s['source']}); "
                     f"paper: {s['paper']['table']} / {s['paper']['row']}")
        lines.append(f"  {'row':<{width}}{head}{'ms/pair':>10}")
        if s["paper"]["values"]:
            lines.append(f"  {'paper (real data)':<{width}}" + "".join(cell(s["paper"]["values"], k, f) for _, k, f in _COLUMNS))
        if s["initial"]:
            lines.append(f"  {'initial':<{width}}" + "".join(cell(s["initial"], k, f) for _, k, f in _COLUMNS))
        for m, res in s["methods"].items():
            if m == "initial":
                continue
            if "summary" not in res:
                lines.append(f"  {m:<{width}}{res['note']}")
                continue
            lines.append(f"  {m:<{width}}" + "".join(cell(res["summary"], k, f) for _, k, f in _COLUMNS)
                         + f"{res['ms_per_pair']:>10.3f}")
        g = report["goal"].get(name)
        if g:
            verdict = "beats the paper's row" if g["met"] else "does not beat the paper's row in both"
            lines.append(f"  {cfg['chosen']} {verdict}: translation margin {g['trans_margin_m']:+.3f} m, "
                         f"rotation margin {g['rot_margin_deg']:+.2f}° (paper minus ours)")
    met = [n for n, g in report["goal"].items() if g and g["met"]]
    lines.append("")
    lines.append(f"goal met on {len(met)} of {sum(1 for g in report['goal'].values() if g)} sets"
                 + (f" ({', '.join(met)})" if met else ""))
    return "\n".join(lines)


def accuracy_headline(report: dict) -> dict:
    """The results record's headline: how many sets the chosen refiner beats the paper on, and its medians."""
    cfg = report["config"]
    goal = report["goal"]
    out = {"paper's rows beaten": f"{sum(1 for g in goal.values() if g and g['met'])} of {sum(1 for g in goal.values() if g)} sets"}
    for name, s in report["sets"].items():
        summary = s["methods"][cfg["chosen"]].get("summary")
        if summary:
            out[f"{cfg['chosen']} {name}"] = f"{summary['trans_median_m']:.3f} m / {summary['rot_median_deg']:.2f}°"
    return out


def markdown_accuracy(report: dict) -> str:
    """The README's accuracy block: per set, the chosen refiner, its upright variant, the paper's row, the
    best other row without the upright prior, and the margins (paper minus ours, medians)."""
    cfg = report["config"]
    chosen = cfg["chosen"]
    others = [m for m in cfg["methods"] if m != chosen and not m.endswith("-upright")]   # upright: an explicit prior
    fmt = lambda x: "-" if x is None else f"{x['trans_median_m']:.3f} / {x['rot_median_deg']:.2f}"
    lines = [f"{cfg['pairs']} pairs per set, seed {cfg['seed']}; translation / rotation medians (m / °):", "",
             f"| set | `{chosen}` | `{chosen}-upright` | paper | best other row, not upright (t; R) | margin (t / R) |",
             "|---|---|---|---|---|---|"]
    for name, s in report["sets"].items():
        summ = {m: r.get("summary") for m, r in s["methods"].items()}
        done = {m: x for m, x in summ.items() if m in others and x}
        bt = min(done, key=lambda m: done[m]["trans_median_m"]) if done else None
        br = min(done, key=lambda m: done[m]["rot_median_deg"]) if done else None
        best = (f"{bt} {done[bt]['trans_median_m']:.3f}; {br} {done[br]['rot_median_deg']:.2f}" if done else "-")
        g = report["goal"].get(name)
        margin = "-" if not g else f"{g['trans_margin_m']:+.3f} / {g['rot_margin_deg']:+.2f}" + ("" if g["met"] else " (missed)")
        lines.append(f"| `{name}` | {fmt(summ.get(chosen))} | {fmt(summ.get(f'{chosen}-upright'))} | "
                     f"{fmt(s['paper']['values'])} | {best} | {margin} |")
    return "\n".join(lines)
