"""The sweep's grid: plane noise x outlier ratio x number of matches x method x refiner options.

A sweep is a ``SweepConfig``; ``expand`` turns it into cells (``CellSpec``), in a fixed order: grid
points (noise outermost, then outlier ratio, then matches), then methods in the order given, then each
method's option combinations (the product of its ``--option`` value lists, in the order given).
Everything is validated when the config is built, before any cell runs: method names, whether a method
can run on random plane pairs, option names, option values (parsed with the types of the option
dataclass's fields) and the options dataclass's own checks.

Command-line option syntax: ``METHOD.KEY=V1,V2,...``; ``KEY`` may be dotted for a nested options group
(``sparseplanes-exact.sift.ratio=0.7``); tuple values are written in parentheses
(``closed-form.upright_axis=(0,-1,0),none``); ``none`` is None for optional fields; booleans are
``true`` / ``false``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from dataclasses import dataclass, field

import planegeom as pg
from planegeom.synth import RandomPairsConfig

from ..options import build_options, option_type, parse_refiner_option, parse_value, split_values, type_name, value_text

__all__ = ["GridPoint", "CellSpec", "SweepConfig", "NOISE_MODES", "parse_option", "split_values", "build_options",
           "expand", "grid_points", "canonical_json"]

NOISE_MODES = ("paired", "crossed")

#: The knobs of the problems a sweep does not vary: ``random_pairs``'s defaults (60 deg maximum rotation,
#: 1.5 m translation std, initial pose off by |N(0, 10 deg)| and N(0, 0.5 m) per axis).
BASE_PROBLEMS = RandomPairsConfig()
#: The ``RandomPairsConfig`` fields a sweep varies (the fields of ``GridPoint``).
SWEPT = ("normal_noise_deg", "offset_noise_m", "outlier_ratio", "num_planes")


def canonical_json(obj) -> str:
    """The one JSON spelling of ``obj`` used for hashing: sorted keys, no spaces, no NaN."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


@dataclass(frozen=True)
class GridPoint:
    """One point of the problem grid: plane normal noise (degrees), offset noise (metres), share of wrong
    correspondences (0..1) and correspondences per pair."""

    normal_noise_deg: float
    offset_noise_m: float
    outlier_ratio: float
    num_planes: int

    def problems_config(self) -> RandomPairsConfig:
        """The ``random_pairs`` knobs of this point (``BASE_PROBLEMS`` with the swept values)."""
        return dataclasses.replace(BASE_PROBLEMS, normal_noise_deg=self.normal_noise_deg,
                                   offset_noise_m=self.offset_noise_m, outlier_ratio=self.outlier_ratio,
                                   num_planes=self.num_planes)

    def problem_seed(self, seed: int) -> int:
        """The seed of this point's problems, derived from the sweep seed and the point alone (never from
        the order in which cells run), so every method at a point sees the same pairs."""
        text = canonical_json({"seed": seed, "point": dataclasses.asdict(self)})
        return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big")


@dataclass(frozen=True)
class CellSpec:
    """One cell: ``pairs`` random problems of ``point`` (drawn from ``point.problem_seed(seed)``), refined
    by ``method`` with ``options`` (the overrides, as ((dotted key, value), ...) in the order given)."""

    point: GridPoint
    method: str
    options: tuple = ()
    pairs: int = 50
    seed: int = 0

    @property
    def problem_seed(self) -> int:
        return self.point.problem_seed(self.seed)

    def refiner(self):
        """The refiner of this cell, built with its options."""
        cls = pg.refiners.refiner_class(self.method)
        return cls(build_options(cls.Options, self.options))

    def inputs(self) -> dict:
        """Everything the cell's result depends on besides the code, as JSON values: the problem knobs, pairs,
        seeds, the method and its complete options (defaults included, so spelling a default out
        names the same cell)."""
        cls = pg.refiners.refiner_class(self.method)
        options = dataclasses.asdict(build_options(cls.Options, self.options))
        return json.loads(canonical_json({"problems": dataclasses.asdict(self.point.problems_config()),
                                          "pairs": self.pairs, "seed": self.seed, "problem_seed": self.problem_seed,
                                          "method": self.method, "options": options}))

    def options_text(self) -> str:
        """The overrides as ``key=value`` joined by ``;`` (empty for the defaults)."""
        return ";".join(f"{k}={value_text(v)}" for k, v in self.options)


def parse_option(text: str, methods) -> tuple[str, str, tuple]:
    """``METHOD.KEY=V1,V2,...`` as (method, key, parsed values) for one of the swept ``methods``."""
    left, eq, _ = text.partition("=")
    method, dot, key = left.strip().partition(".")
    if not (eq and dot and key and method):
        raise ValueError(f"option {text!r}: expected METHOD.KEY=V1,V2,... (e.g. oneplane-soft.temperature=0.5,1,2)")
    return parse_refiner_option(text, methods)


def _check_method(name: str) -> None:
    known = pg.refiners.names()
    if name not in known:
        raise ValueError(f"methods: no refiner called {name!r}; choices: {', '.join(known)}")
    cls = pg.refiners.refiner_class(name)
    reason = cls.unavailable()
    if reason:
        raise ValueError(f"methods: the refiner {name!r} is unavailable here: {reason}")
    if cls.requires:
        raise ValueError(f"methods: the refiner {name!r} needs {', '.join(sorted(cls.requires))}, which the sweep's "
                         "random plane pairs do not have; choose refiners that read planes, matches and the initial pose")


def _typed_values(method: str, key: str, values) -> tuple:
    """``values`` of the option ``method.key`` checked against the field's type (each must read back as
    itself from its command-line spelling) and normalised (an int given for a float field becomes a float)."""
    where = f"option {method}.{key}"
    tp = option_type(pg.refiners.refiner_class(method).Options, tuple(key.split(".")), method, where)
    out = []
    for value in values:
        typed = parse_value(value_text(value), tp, where)
        if typed != value:
            raise ValueError(f"{where}: expected {type_name(tp)}, got {value!r}")
        out.append(typed)
    return _distinct(tuple(out), where)


def _floats(values, name: str, *, upper: float | None = None) -> tuple[float, ...]:
    out = []
    for v in values:
        x = pg.validate.finite_scalar(v, name, nonneg=True)
        if upper is not None and x > upper:
            raise ValueError(f"{name}: expected values in [0, {upper:g}], got {x:g}")
        out.append(float(x) + 0.0)   # -0.0 is 0.0 (one spelling, one seed)
    return _distinct(tuple(out), name)


def _distinct(values: tuple, name: str) -> tuple:
    if not values:
        raise ValueError(f"{name}: expected at least one value")
    if len(set(values)) != len(values):
        raise ValueError(f"{name}: the same value is given twice in {list(values)}")
    return values


@dataclass(frozen=True)
class SweepConfig:
    """A sweep: plane noise (``noise`` "paired": the i-th normal noise with the i-th offset noise;
    "crossed": every combination), outlier ratios, correspondences per pair, methods, and per method its
    option value lists ``options`` = ((method, dotted key, values), ...); ``pairs`` problems per cell
    drawn from ``seed``. Defaults: three noise levels and outlier ratios around the paper's settings,
    8 correspondences, two refiners, 50 pairs."""

    normal_noise_deg: tuple[float, ...] = (0.0, 1.0, 3.0)
    offset_noise_m: tuple[float, ...] = (0.0, 0.02, 0.05)
    noise: str = "paired"
    outlier_ratio: tuple[float, ...] = (0.0, 0.25, 0.5)
    num_planes: tuple[int, ...] = (8,)
    methods: tuple[str, ...] = ("closed-form", "oneplane-soft")
    options: tuple = field(default=())
    pairs: int = 50
    seed: int = 0

    def __post_init__(self):
        set_ = lambda name, value: object.__setattr__(self, name, value)
        set_("normal_noise_deg", _floats(self.normal_noise_deg, "normal_noise_deg"))
        set_("offset_noise_m", _floats(self.offset_noise_m, "offset_noise_m"))
        pg.validate.option(self.noise, "noise", NOISE_MODES)
        if self.noise == "paired" and len(self.normal_noise_deg) != len(self.offset_noise_m):
            raise ValueError(f"noise: 'paired' pairs the i-th normal noise with the i-th offset noise, but there are "
                             f"{len(self.normal_noise_deg)} normal and {len(self.offset_noise_m)} offset values; "
                             "give as many of each, or use 'crossed'")
        set_("outlier_ratio", _floats(self.outlier_ratio, "outlier_ratio", upper=1.0))
        set_("num_planes", _distinct(tuple(pg.validate.integer(v, "num_planes", minimum=1) for v in self.num_planes),
                                     "num_planes"))
        set_("methods", _distinct(tuple(self.methods), "methods"))
        for name in self.methods:
            _check_method(name)
        seen = set()
        for method, key, values in self.options:
            if method not in self.methods:
                raise ValueError(f"option {method}.{key}: the method {method!r} is not swept")
            if (method, key) in seen:
                raise ValueError(f"option {method}.{key}: given twice; list all its values in one option")
            seen.add((method, key))
        set_("options", tuple((m, k, _typed_values(m, k, vs)) for m, k, vs in self.options))
        set_("pairs", pg.validate.integer(self.pairs, "pairs", minimum=1))
        set_("seed", pg.validate.integer(self.seed, "seed", minimum=0))
        for method in self.methods:   # every option combination must build (the options' own checks)
            cls = pg.refiners.refiner_class(method)
            for overrides in self.variants(method):
                try:
                    build_options(cls.Options, overrides)
                except (ValueError, TypeError) as exc:
                    spelled = ";".join(f"{k}={value_text(v)}" for k, v in overrides)
                    raise ValueError(f"option {method} {spelled}: {exc}") from None

    def variants(self, method: str) -> list[tuple]:
        """The option overrides of ``method``'s cells: ((key, value), ...) for each combination."""
        mine = [(k, v) for m, k, v in self.options if m == method]
        return [tuple(zip([k for k, _ in mine], combo)) for combo in itertools.product(*(v for _, v in mine))]

    def as_dict(self) -> dict:
        """The config as JSON values (for ``sweep.json``)."""
        return {"normal_noise_deg": list(self.normal_noise_deg), "offset_noise_m": list(self.offset_noise_m),
                "noise": self.noise, "outlier_ratio": list(self.outlier_ratio), "num_planes": list(self.num_planes),
                "methods": list(self.methods),
                "options": [{"method": m, "key": k, "values": [value_text(v) for v in vs]} for m, k, vs in self.options],
                "pairs": self.pairs, "seed": self.seed,
                "problems": {k: v for k, v in dataclasses.asdict(BASE_PROBLEMS).items() if k not in SWEPT}}


def grid_points(config: SweepConfig) -> list[GridPoint]:
    """The problem grid in order: noise levels, then outlier ratios, then numbers of matches."""
    if config.noise == "paired":
        noise = list(zip(config.normal_noise_deg, config.offset_noise_m))
    else:
        noise = list(itertools.product(config.normal_noise_deg, config.offset_noise_m))
    return [GridPoint(n, d, o, m) for (n, d), o, m in itertools.product(noise, config.outlier_ratio, config.num_planes)]


def expand(config: SweepConfig) -> list[CellSpec]:
    """Every cell of the sweep, in its fixed order (see the module docstring)."""
    return [CellSpec(point, method, overrides, config.pairs, config.seed)
            for point in grid_points(config) for method in config.methods for overrides in config.variants(method)]
