"""The refiner registry: every pose method behind one interface, found by name.

``get(name, **options)`` returns a refiner with ``refine(problem)`` and ``refine_batch(problems)``;
``names()`` lists what is available. The core's own refiners register here on import; refiners that
live outside the core (``learned``, ``baselines``) register through the ``planegeom.refiners``
entry-point group of their distribution and are imported only when asked for by name.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, fields
from importlib import metadata

from ..problem import PairProblem, RefineResult

__all__ = ["Refiner", "NoOptions", "register", "get", "names", "ENTRY_POINT_GROUP", "REQUIREMENTS", "EXTRAS",
           "UnavailableRefiner", "refiner_class"]

ENTRY_POINT_GROUP = "planegeom.refiners"

_REGISTRY: dict[str, type] = {}

#: What a refiner may need from a problem beyond planes, matches and the initial pose.
REQUIREMENTS = {
    "images": lambda p: p.image1 is not None and p.image2 is not None,
    "masks": lambda p: p.planes1.masks is not None and p.planes2.masks is not None,
    "embeddings": lambda p: p.planes1.embeddings is not None and p.planes2.embeddings is not None,
    "template_probs": lambda p: p.template_probs is not None,
}


@dataclass(frozen=True)
class NoOptions:
    """For refiners without options."""


class Refiner:
    """Base class of every refiner.

    Subclasses set ``name`` and ``Options`` (a frozen dataclass with defaults) and implement
    ``_solve(problems) -> list[RefineResult]``; ``refine_batch`` validates the problems, times the
    batch and fills ``wall_time_s`` with each problem's share.
    """

    name: str = ""
    Options: type = NoOptions
    #: the problem fields it reads beyond planes, matches and the initial pose (keys of REQUIREMENTS)
    requires: frozenset = frozenset()
    #: a deliberately slow replica (seconds per pair): benchmarks may run it on fewer pairs and say so
    slow: bool = False

    def __init__(self, options=None):
        if options is None:
            options = self.Options()
        if not isinstance(options, self.Options):
            raise ValueError(f"options: expected {self.Options.__name__} for refiner {self.name!r}, got {type(options).__name__}")
        self.options = options

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.options!r})"

    @classmethod
    def unavailable(cls) -> str | None:
        """Why the refiner cannot be built with its default options (e.g. no trained weights shipped), or None."""
        return None

    @classmethod
    def missing(cls, problem: PairProblem) -> list[str]:
        """The requirements ``problem`` does not meet (empty when the refiner can run on it)."""
        return [r for r in sorted(cls.requires) if not REQUIREMENTS[r](problem)]

    def refine(self, problem: PairProblem) -> RefineResult:
        """Refine one problem (a thin wrapper of ``refine_batch``)."""
        return self.refine_batch([problem])[0]

    def refine_batch(self, problems) -> list[RefineResult]:
        """Refine many problems at once, the fast path; returns one result per problem, in order."""
        problems = list(problems)
        for i, p in enumerate(problems):
            if not isinstance(p, PairProblem):
                raise ValueError(f"problems: item {i} is a {type(p).__name__}, not a PairProblem")
        if not problems:
            return []
        start = time.perf_counter()
        results = self._solve(problems)
        share = (time.perf_counter() - start) / len(problems)
        if len(results) != len(problems):
            raise RuntimeError(f"refiner {self.name!r} returned {len(results)} results for {len(problems)} problems")
        return [dataclasses.replace(r, wall_time_s=share) for r in results]

    def _solve(self, problems: list[PairProblem]) -> list[RefineResult]:  # pragma: no cover - abstract
        raise NotImplementedError


def register(cls: type) -> type:
    """Class decorator: make a ``Refiner`` subclass available by its ``name``."""
    if not (isinstance(cls, type) and issubclass(cls, Refiner)) or not cls.name:
        raise ValueError(f"register: expected a Refiner subclass with a name, got {cls!r}")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ValueError(f"register: a refiner named {cls.name!r} is already registered")
    _REGISTRY[cls.name] = cls
    return cls


def _entry_points():
    return {ep.name: ep for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def names() -> list[str]:
    """Names of the registered refiners and of those offered through entry points, sorted."""
    return sorted(set(_REGISTRY) | set(_entry_points()))


_OWN_PACKAGES = ("planegeom", "learned", "baselines", "bench")
#: The optional dependencies of refiners outside the core, and the extra that installs each.
EXTRAS = {"torch": "learned", "open3d": "render", "numba": "render", "matplotlib": "plot"}


class UnavailableRefiner(Refiner):
    """The stand-in of an entry-point refiner whose module needs a package that is not installed: it is
    listed, reports ``unavailable()`` with the command that installs the package, and cannot be built."""

    reason: str = ""

    @classmethod
    def unavailable(cls) -> str:
        return cls.reason

    def __init__(self, options=None):
        raise ValueError(f"name: the refiner {self.name!r} {self.reason}")


def _unavailable_refiner(name: str, missing: ModuleNotFoundError) -> type:
    package = (missing.name or "").split(".")[0]
    fix = f"pip install 'planegeom[{EXTRAS[package]}]'" if package in EXTRAS else f"pip install {package}"
    reason = f"needs the package {package!r}, which is not installed ({fix})"
    return type(f"Unavailable_{name.replace('-', '_')}", (UnavailableRefiner,), {"name": name, "reason": reason,
                                                                              "__doc__": f"{name}: {reason}."})


def refiner_class(name: str) -> type:
    """The ``Refiner`` subclass registered (or offered by an entry point) as ``name``; for an entry point
    whose package is missing, a stand-in whose ``unavailable()`` says which package and how to install it."""
    if name not in _REGISTRY:
        ep = _entry_points().get(name)
        if ep is None:
            raise ValueError(f"name: no refiner called {name!r}; available: {', '.join(names())}")
        try:
            cls = ep.load()
        except ModuleNotFoundError as exc:
            if (exc.name or "").split(".")[0] in _OWN_PACKAGES:
                raise   # a module of this project is missing: a broken install, not a missing extra
            cls = _unavailable_refiner(name, exc)
            _REGISTRY.setdefault(name, cls)
            return _REGISTRY[name]
        if not (isinstance(cls, type) and issubclass(cls, Refiner)):
            raise ValueError(f"name: the entry point {name!r} ({ep.value}) is not a Refiner subclass")
        if cls.name != name:
            raise ValueError(f"name: the entry point {name!r} loads the refiner {cls.name!r}")
        _REGISTRY.setdefault(name, cls)
    return _REGISTRY[name]


def get(name: str, **options) -> Refiner:
    """The refiner ``name`` built with ``options`` (its Options fields; unknown names are an error; an
    unavailable refiner is an error that says why)."""
    cls = refiner_class(name)
    if issubclass(cls, UnavailableRefiner):
        raise ValueError(f"name: the refiner {name!r} {cls.unavailable()}")
    known = {f.name for f in fields(cls.Options)}
    unknown = sorted(set(options) - known)
    if unknown:
        raise ValueError(f"options: refiner {name!r} has no option {', '.join(map(repr, unknown))}; "
                         f"its options are {sorted(known) or 'none'}")
    return cls(cls.Options(**options))


from . import analytic, numerical  # noqa: E402,F401  (register the core's refiners)
from . import image  # noqa: E402,F401  (register the core's pixel-based refiners)
from . import templates  # noqa: E402,F401  (register the classifier's top-1 template)
from . import posterior  # noqa: E402,F401  (register the core's posterior refiners)
