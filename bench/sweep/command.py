"""The ``planegeom sweep`` sub-command: its arguments and what it runs.

Everything the command line names is checked before any cell runs (methods, options and their values,
the output folder, the plot path and matplotlib, the scheduler's package); a bad one is a one-line
error with exit status 2. Only the table goes to stdout; progress and the files written go to stderr.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import sys

from .grid import NOISE_MODES, SweepConfig

__all__ = ["add_parser", "run_command"]

def _list_of(kind, what: str):
    def parse(text: str):
        try:
            return tuple(kind(item) for item in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {what}, got {text!r}") from None
    parse.__name__ = what   # argparse names the type in its messages
    return parse


def _joined(values) -> str:
    return ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values)


def add_parser(sub, positive_int) -> argparse.ArgumentParser:
    """Add ``sweep`` to the sub-parsers ``sub`` (``positive_int``: the command's argparse type for counts)."""
    d = SweepConfig()
    p = sub.add_parser("sweep", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       help="refiners over a grid of plane noise, outliers, matches and options on random plane "
                            "pairs; cells cached on disk, run locally (joblib) or on a Dask cluster",
                       description="Refiners over a grid (plane noise x outlier ratio x matches x method x options) "
                                   "on random plane pairs (planegeom.synth.random_pairs). Each cell is cached in "
                                   "OUT/cells by the hash of its inputs and code version, so a killed sweep resumes "
                                   "and a changed refiner module recomputes only its cells. Writes OUT/sweep.json, "
                                   "OUT/sweep.csv (the same bytes however the cells ran) and OUT/timing.json.")
    floats = _list_of(float, "numbers")
    p.add_argument("--normal-noise", type=floats, metavar="LIST", default=_joined(d.normal_noise_deg),
                   help="plane normal noise levels, degrees (comma-separated)")
    p.add_argument("--offset-noise", type=floats, metavar="LIST", default=_joined(d.offset_noise_m),
                   help="plane offset noise levels, metres (comma-separated)")
    p.add_argument("--noise", choices=NOISE_MODES, default=d.noise,
                   help="paired: the i-th normal noise with the i-th offset noise; crossed: every combination")
    p.add_argument("--outliers", type=floats, metavar="LIST", default=_joined(d.outlier_ratio),
                   help="shares of wrong correspondences, 0..1 (comma-separated)")
    p.add_argument("--matches", type=_list_of(int, "integers"), metavar="LIST", default=_joined(d.num_planes),
                   help="correspondences per pair (comma-separated)")
    p.add_argument("--methods", nargs="+", default=list(d.methods), metavar="NAME",
                   help="refiners that read planes, matches and the initial pose (planegeom.refiners.names())")
    p.add_argument("--option", action="append", default=None, metavar="METHOD.KEY=V1,V2",
                   help="refiner option values to sweep (repeatable), typed as the option's field; "
                        "tuples in parentheses, 'none' for None, e.g. oneplane-soft.temperature=0.5,1,2")
    p.add_argument("--pairs", type=positive_int, default=d.pairs, help="random pairs per cell")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the problems (each cell derives its own from it)")
    p.add_argument("--out", required=True, default=argparse.SUPPRESS, metavar="DIR", help="folder of the cell cache and the results")
    p.add_argument("--jobs", type=positive_int, default=1, help="local processes (joblib, loky backend)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="run the cells on this Dask scheduler (e.g. tcp://host:8786) instead")
    p.add_argument("--recompute", action="store_true", help="ignore cached cells and compute every cell again")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="also write a PNG of the rotation / translation medians against each swept variable")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_command)
    return p


def config_from_args(args) -> SweepConfig:
    """The sweep the arguments describe, every name and value checked (ValueError otherwise)."""
    from .grid import parse_option

    methods = tuple(args.methods)
    base = SweepConfig(normal_noise_deg=args.normal_noise, offset_noise_m=args.offset_noise, noise=args.noise,
                       outlier_ratio=args.outliers, num_planes=args.matches, methods=methods,
                       pairs=args.pairs, seed=args.seed)
    return dataclasses.replace(base, options=tuple(parse_option(text, base.methods) for text in args.option or ()))


def run_command(args) -> int:
    from planegeom.files import check_output_path

    from .output import format_sweep_table, plot_sweep
    from .run import prepare_out, run_sweep

    config = config_from_args(args)
    if args.plot is not None:
        check_output_path(args.plot, "plot", suffix=".png")
        if importlib.util.find_spec("matplotlib") is None:
            raise ValueError("plot: needs matplotlib, which is not installed (pip install 'planegeom[plot]')")
    if args.scheduler is not None and args.jobs != 1:
        raise ValueError("jobs: give --jobs or --scheduler, not both (the Dask cluster decides its own workers)")
    if args.scheduler is not None and importlib.util.find_spec("distributed") is None:
        raise ValueError("scheduler: running on a Dask cluster needs dask.distributed: pip install 'planegeom[distributed]'")
    out = prepare_out(args.out)
    try:
        run = run_sweep(config, out, jobs=args.jobs, scheduler=args.scheduler, recompute=args.recompute,
                        progress=not args.quiet)
    except KeyboardInterrupt:
        print(f"planegeom sweep: interrupted; the finished cells are kept in {str(out)!r}, run the same command "
              "to resume", file=sys.stderr)
        return 130
    print(format_sweep_table(run.document, run.timing))
    written = [str(p) for p in run.paths.values()]
    if args.plot is not None:
        written.append(str(plot_sweep(args.plot, run.document)))
    print(f"planegeom sweep: {len(run.computed)} cells computed, {len(run.cached)} read from the cache; wrote "
          + ", ".join(written), file=sys.stderr)
    return 0
