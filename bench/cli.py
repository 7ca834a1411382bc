"""The ``planegeom`` command."""

from __future__ import annotations

import argparse
import os
import sys

import planegeom

from .compare import CompareConfig
from .demo import DemoConfig
from .sweep import command as sweep_command


def _demo(args) -> int:
    from dataclasses import replace

    from .demo import format_demo, run_demo

    problems = replace(DemoConfig().problems, num_planes=args.planes, outlier_ratio=args.outliers,
                       normal_noise_deg=args.normal_noise, offset_noise_m=args.offset_noise)
    config = DemoConfig(pairs=args.pairs, seed=args.seed, problems=problems)
    summaries, ms, notes = run_demo(config)
    print(format_demo(config, summaries, ms, notes))
    return 0


def _command(argv: list[str] | None) -> str:
    """The command line that reruns this run, for its results record."""
    return "planegeom " + " ".join(sys.argv[1:] if argv is None else argv)


def _save_record(args, benchmark: str, headline: dict, report) -> None:
    if args.json:
        from .results import record, write_record

        write_record(args.json, record(benchmark, _command(args.argv), headline, report))
        print(f"wrote {args.json}", file=sys.stderr)


def _check_json(args) -> None:
    if getattr(args, "json", None):
        from planegeom.files import check_output_path

        check_output_path(args.json, "json", suffix=".json")


def _microbench(args) -> int:
    from .core_throughput import format_report, headline, run_core_throughput

    report = run_core_throughput(pairs=args.pairs, planes=args.planes, repeats=args.repeats, seed=args.seed)
    print(format_report(report))
    _save_record(args, "microbench", headline(report), report)
    return 0


def _check_plane_only_methods(args) -> None:
    """``--methods`` of membench and fuzz: refiners that run on planes alone here, else ValueError naming them."""
    from .memory import plane_only_refiners

    known = plane_only_refiners()
    unknown = [m for m in args.methods or () if m not in known]
    if unknown:
        raise ValueError(f"methods: {', '.join(map(repr, unknown))} cannot run on planes alone here; choose from {', '.join(known)}")


def _membench(args) -> int:
    from .memory import MATCHES, format_memory, memory_headline, run_memory

    _check_plane_only_methods(args)
    report = run_memory(args.methods, args.matches or MATCHES, seed=args.seed, timeout_s=args.timeout,
                        progress=not args.quiet)
    print(format_memory(report))
    _save_record(args, "membench", memory_headline(report), report)
    return 0


def _fuzz(args) -> int:
    from .fuzz import format_fuzz, fuzz_headline, run_fuzz

    _check_plane_only_methods(args)
    try:
        import torch

        torch.set_num_threads(args.threads)
    except ModuleNotFoundError:
        pass
    if args.checkpoint:
        from planegeom.files import check_output_path

        check_output_path(args.checkpoint, "checkpoint", suffix=".json")
    report = run_fuzz(args.problems, args.slow_problems, args.methods, seed=args.seed, chunk_size=args.chunk,
                      recheck_every=args.recheck_every, progress=not args.quiet, checkpoint=args.checkpoint)
    print(format_fuzz(report))
    _save_record(args, "fuzz", fuzz_headline(report), report)
    if args.checkpoint:
        os.unlink(args.checkpoint)   # the run is complete: its record (if asked for) is written
    return 0


def _compare(args) -> int:
    from .compare import compare_headline, compare_report, format_compare, render_extra_missing, run_compare

    preset = args.preset
    if preset is None:   # the default: the scenes when they can be rendered here, else random plane pairs
        missing = None if args.data else render_extra_missing()
        preset = "random" if missing else CompareConfig.preset
        if missing:
            print(f"planegeom compare: the synthetic scenes need {missing!r}, which is not installed (pip install "
                  f"'planegeom[render]'); running on random plane pairs (--preset random)", file=sys.stderr)
    config = CompareConfig(preset=preset, pairs=100 if args.subset else args.pairs, seed=args.seed,
                           rgb=not args.no_images, slow_pairs=args.slow_pairs,
                           methods=tuple(args.methods) if args.methods else None, data=args.data, workers=args.workers)
    items, runs, seconds, family = run_compare(config, progress=not args.quiet)
    print(format_compare(config, items, runs, seconds, family))
    _save_record(args, "compare", compare_headline(config, items, runs), compare_report(config, runs))
    return 0


def _rgbd(args) -> int:
    from .rgbd import DEFAULT_REFINERS, RGBDBenchConfig, run_and_print

    config = RGBDBenchConfig(dataset=args.dataset, out=args.out, refiners=tuple(args.refiners or DEFAULT_REFINERS),
                             method=args.method, baseline=not args.no_baseline, pairs=args.pairs, export=args.export)
    report = run_and_print(config, progress=not args.quiet)
    from .rgbd import rgbd_headline

    _save_record(args, "rgbd", rgbd_headline(report), report)
    return 0


def _accuracy(args) -> int:
    from .accuracy import AccuracyConfig, accuracy_headline, format_accuracy, run_accuracy

    d = AccuracyConfig()
    config = AccuracyConfig(sets=tuple(args.sets) if args.sets else d.sets, pairs=args.pairs, seed=args.seed,
                            methods=tuple(args.methods) if args.methods else d.methods, chosen=args.chosen,
                            cache_dir=None if args.no_cache else args.cache_dir, workers=args.workers)
    report = run_accuracy(config, progress=not args.quiet)
    print(format_accuracy(report))
    _save_record(args, "accuracy", accuracy_headline(report), report)
    return 0


def _mapbench(args) -> int:
    from .plane_map_throughput import format_plane_map_report, run_plane_map_throughput

    report = run_plane_map_throughput(pairs=args.pairs, planes=args.planes, repeats=args.repeats, seed=args.seed,
                                      data=args.data, nlopt_pairs=args.nlopt_pairs)
    print(format_plane_map_report(report))
    headline = {f"{name} pairs/s (wall / CPU)": f"{r['pairs_per_s']:,.0f} / {r['cpu_pairs_per_s']:,.0f}"
                for name, r in report["refiners"].items()}
    if report.get("nlopt"):
        nl = report["nlopt"]
        headline["nlopt LD_LBFGS per pair"] = (f"{nl['nlopt_pairs_per_s']:,.0f} pairs/s, F worse by > 1 on "
                                               f"{100 * nl['nlopt_F_minus_plane_map_F']['share_worse_by_1']:.0f} %")
    _save_record(args, "mapbench", headline, report)
    return 0


def _generate_outputs(args) -> None:
    """generate's output paths, checked before anything else (even the render extra's import): --out ends in
    .npz, --plot (or the report's PNG beside --out) in .png, and both can be written; sets ``args.plot_path``."""
    from planegeom.files import check_output_path

    if not args.out and not args.report and not args.plot:
        raise ValueError("out: give --out FILE, --report or --plot (otherwise nothing is kept)")
    if args.out:
        check_output_path(args.out, "out", suffix=".npz")
    args.plot_path = args.plot
    if args.report and not args.plot:
        args.plot_path = (args.out[:-4] if args.out else f"{args.preset}-seed{args.seed}") + "-report.png"
    if args.plot_path:
        check_output_path(args.plot_path, "plot", suffix=".png")


def _generate(args) -> int:
    n = 100 if args.subset else args.n
    _generate_outputs(args)
    plot = args.plot_path
    from planegeom.synth import get_preset

    from .generate import check_generate_memory, check_plot_extra, run_generate

    get_preset(args.preset)
    if plot:
        check_plot_extra()
    check_generate_memory(args.preset, n, args.seed)
    print(run_generate(args.preset, n, args.seed, args.out, report=args.report, plot=plot,
                       workers=args.workers, progress=not args.quiet))
    return 0


def _siftrealism(args) -> int:
    from .sift_realism import SiftRealismConfig, format_sift_realism, run_sift_realism, sift_realism_headline

    config = SiftRealismConfig(preset=args.preset, pairs=args.pairs, seed=args.seed, data_root=args.data_root,
                               tolerance_px=args.tolerance, textured_share=args.textured_share, workers=args.workers)
    report = run_sift_realism(config, progress=not args.quiet)
    print(format_sift_realism(report))
    _save_record(args, "siftrealism", sift_realism_headline(report), report)
    return 0


def _synthbench(args) -> int:
    from .synthetic_throughput import (TRAINING_STREAMS, format_stage_times, format_synthetic_report, run_stage_times,
                                       run_synthetic_throughput, synthetic_headline)

    report = run_synthetic_throughput(test_pairs=args.test_pairs, train_pairs=args.train_pairs,
                                      train_presets=tuple(args.streams or TRAINING_STREAMS), workers=args.workers,
                                      seed=args.seed)
    print(format_synthetic_report(report))
    stages = {}
    for preset in (args.stages or ["mp3d-train"]) if args.stages is not None else ():
        stages[preset] = run_stage_times(preset, pairs=args.stage_pairs, seed=args.seed)
        print(format_stage_times(preset, stages[preset]))
    _save_record(args, "synthbench", synthetic_headline(report), {"throughput": report, "stages": stages})
    return 0


def _learnbench(args) -> int:
    import dataclasses

    from .learned_throughput import format_learned_report, learned_headline, run_learned_throughput

    report = run_learned_throughput(pairs=args.pairs, matches=args.matches, spread=args.spread,
                                    loop_pairs=args.loop_pairs, repeats=args.repeats, threads=args.threads, seed=args.seed)
    print(format_learned_report(report))
    _save_record(args, "learnbench", learned_headline(report), dataclasses.asdict(report))
    return 0


def _reproduce(args) -> int:
    import dataclasses
    import json
    from pathlib import Path

    from planegeom.files import write_text

    from .reproduce import (TABLES, ReproduceConfig, baseline_record, check_against, load_baseline, parse_options,
                            run_reproduce)
    from .reproduce.report import plot_tables, write_results

    if args.list:
        print("\n".join(TABLES))
        return 0
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"out: {str(out)!r} is a file; give a folder for the results")
    out.mkdir(parents=True, exist_ok=True)
    tables = args.tables
    config = ReproduceConfig(family=args.family, pairs=args.pairs, seed=args.seed, slow_pairs=args.slow_pairs,
                             workers=args.workers, cache=None if args.no_cache else str(out / "sets"),
                             options=parse_options(args.option))
    baseline = None
    if args.check:
        baseline = load_baseline(args.check)
        base = baseline["config"]
        tables = tables or base["tables"]
        config = dataclasses.replace(config, family=base["family"], pairs=base["pairs"], seed=base["seeds"][0],
                                     slow_pairs=base["slow_pairs"])
    if args.write_baseline:
        from planegeom.files import check_output_path

        check_output_path(args.write_baseline, "write_baseline", suffix=".json")
    seeds = args.seeds or [config.seed]
    config = dataclasses.replace(config, seed=seeds[0])
    results, payload = run_reproduce(tables, config, progress=not args.quiet, echo=lambda text: print(text + "\n"))
    written = write_results(out, payload)
    if args.plot:
        written += plot_tables(payload["tables"], out)
    print("wrote " + ", ".join(written), file=sys.stderr)
    from .reproduce.report import headline as reproduce_headline

    _save_record(args, "reproduce", reproduce_headline(payload), payload)
    if args.write_baseline:
        runs = [payload]
        for seed in seeds[1:]:
            runs.append(run_reproduce(tables, dataclasses.replace(config, seed=seed), progress=not args.quiet)[1])
        meta = {"tables": [r.table for r in results], "family": config.family, "pairs": config.pairs,
                "seeds": seeds, "slow_pairs": config.slow_pairs}
        write_text(args.write_baseline, json.dumps(baseline_record(runs, meta), indent=1) + "\n", name="write_baseline")
        print(f"wrote the baseline {args.write_baseline} (seeds {seeds})", file=sys.stderr)
    if baseline is not None:
        problems = check_against(baseline, payload)
        if problems:
            print(f"{len(problems)} regressions against {args.check}:\n  " + "\n  ".join(problems))
            return 1
        print(f"no regression against {args.check}")
    return 0


def _results(args) -> int:
    from .results import README, RESULTS_DIR, RESULTS_MD, update_results

    update_results(args.dir or RESULTS_DIR, args.out or RESULTS_MD, None if args.dir else README)
    print(f"wrote {args.out or RESULTS_MD}" + ("" if args.dir else f" and the results block of {README}"))
    return 0


def _draws(args, default) -> tuple:
    """``--draws SEED:PAIRS ...`` as ((seed, pairs), ...), or ``default`` when not given."""
    if args.draws is None:
        return default
    try:
        return tuple((int(seed), int(pairs)) for seed, pairs in (d.split(":") for d in args.draws))
    except ValueError:
        raise ValueError(f"draws: expected SEED:PAIRS items such as 1:2000, got {' '.join(args.draws)}") from None


def _tune(args) -> int:
    if args.plane_map and args.nopesac_map:
        raise ValueError("nopesac_map: give --plane-map or --nopesac-map, not both")
    if args.nopesac_map:
        from .plane_map_tune import NOPESAC_MAP_DRAWS, run_nopesac_map_tune

        draws = _draws(args, NOPESAC_MAP_DRAWS)
        chosen, score, _ = run_nopesac_map_tune(args.nopesac_map, draws, rounds=args.rounds or 2, workers=args.workers,
                                                weights=args.weights)
        print(f"nopesac-map priors for {args.nopesac_map} chosen on its training sets (score {score:.4f}):")
        for name, value in chosen.items():
            print(f"  {name} = {value:.4g}")
        return 0
    if args.plane_map:
        from .plane_map_tune import DRAWS, run_plane_map_tune

        draws = _draws(args, DRAWS)
        chosen, score, _ = run_plane_map_tune(draws, rounds=args.rounds or 3, workers=args.workers)
        print(f"plane-map options chosen on the training sets (score {score:.4f}):")
        for name, value in chosen.items():
            print(f"  {name} = {value:.4g}")
        return 0
    from .tune import GRIDS, format_tune, run_tune

    unknown = [m for m in args.methods or () if m not in GRIDS]
    if unknown:
        raise ValueError(f"methods: no tuning grid for {', '.join(map(repr, unknown))}; tunable: {', '.join(GRIDS)}")

    result, init = run_tune(args.preset, args.pairs, args.seed, args.methods)
    print(format_tune(result, init, args.preset, args.pairs, args.seed))
    return 0


def _train(args) -> int:
    from learned.configs import get_config
    from learned.train import train

    result = train(get_config(args.config), args.preset, args.out, resume=args.resume, max_iterations=args.max_iterations,
                   threads=args.threads, workers=args.workers, progress=not args.quiet)
    last = next((row["validation"] for row in reversed(result.metrics) if "validation" in row), None)
    print(f"train {args.config} on {args.preset}: {result.iteration} iterations, {result.seconds:.0f} s, checkpoints in {result.out_dir}")
    if last:
        print("last validation: " + ", ".join(f"{k} {v:.4g}" for k, v in last.items()))
    return 0


def _reconstruct(args) -> int:
    from .reconstruct import run_reconstruct

    print(run_reconstruct(args.data, args.method, args.out, pair=args.pair, pairs=args.pairs,
                          pose_check=not args.no_pose_check))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="planegeom", description=planegeom.__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"planegeom {planegeom.__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    demo = sub.add_parser("demo", help="run the core's methods side by side on random plane sets and print the table")
    d = DemoConfig()
    demo.add_argument("--pairs", type=_positive_int, default=d.pairs)
    demo.add_argument("--planes", type=_positive_int, default=d.problems.num_planes, help="correspondences per pair")
    demo.add_argument("--outliers", type=float, default=d.problems.outlier_ratio,
                      help="share of wrong correspondences, 0..1")
    demo.add_argument("--normal-noise", type=float, default=d.problems.normal_noise_deg, help="plane normal noise, degrees")
    demo.add_argument("--offset-noise", type=float, default=d.problems.offset_noise_m, help="plane offset noise, metres")
    demo.add_argument("--seed", type=int, default=d.seed)
    demo.set_defaults(func=_demo)

    cmp_ = sub.add_parser("compare", help="every registered refiner side by side on a synthetic set (the main job)")
    cmp_.add_argument("--preset", default=None, help="preset name (planegeom.synth.PRESETS), or 'random' for random "
                      "plane pairs (default: mp3d-like, or random when the render extra is not installed)")
    cmp_.add_argument("--pairs", type=_positive_int, default=100)
    cmp_.add_argument("--subset", action="store_true", help="the first 100 pairs (the default size)")
    cmp_.add_argument("--seed", type=int, default=0)
    cmp_.add_argument("--data", help="read the pairs from this file instead: a synthetic set (planegeom generate --out), "
                      "a plane-observation file (planegeom.io) or a SparsePlanes / PlaneFormers JSON")
    cmp_.add_argument("--no-images", action="store_true", help="no 640 x 480 images (pixel-based refiners are skipped)")
    cmp_.add_argument("--slow-pairs", type=_positive_int, default=CompareConfig.slow_pairs, help="pairs for the slow SparsePlanes replicas")
    cmp_.add_argument("--methods", nargs="+", help="refiner names (default: all registered)")
    cmp_.add_argument("--workers", type=_positive_int, default=1, help="processes generating the set")
    cmp_.add_argument("--quiet", action="store_true", help="no progress lines")
    cmp_.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    cmp_.set_defaults(func=_compare)

    rg = sub.add_parser("rgbd", help="the planar path on real RGB-D pairs beside Open3D's FPFH registration (pose errors, seconds)")
    rg.add_argument("--dataset", required=True, help="a folder with pairs.csv (Redwood / ICL-NUIM or TUM layout), or a folder of them")
    rg.add_argument("--out", help="write rgbd.json (and exported scenes) here")
    rg.add_argument("--refiners", nargs="+", help="refiner names (default: the core's refiners without an upright prior)")
    rg.add_argument("--method", choices=("patches", "ransac"), default="patches", help="plane segmenter")
    rg.add_argument("--pairs", type=_positive_int, help="at most this many pairs per dataset")
    rg.add_argument("--export", type=int, default=0, help="write the reconstructed scenes (PLY, PNG) of this many pairs per dataset")
    rg.add_argument("--no-baseline", action="store_true", help="skip Open3D's FPFH registration")
    rg.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    rg.add_argument("--quiet", action="store_true", help="no progress lines")
    rg.set_defaults(func=_rgbd)

    acc = sub.add_parser("accuracy", help="pose accuracy per noise level and family: the chosen refiner beside the "
                         "paper's NOPE-SAC rows and the best existing rows (JSON with --json)")
    from .accuracy import ACCURACY_SETS, AccuracyConfig

    a = AccuracyConfig()
    acc.add_argument("--sets", nargs="+", choices=list(ACCURACY_SETS), metavar="SET",
                     help=f"sets to run (default: all): {', '.join(ACCURACY_SETS)}")
    acc.add_argument("--pairs", type=_positive_int, default=a.pairs, help="pairs per set")
    acc.add_argument("--seed", type=int, default=a.seed, help="set seed (0: the test seed)")
    acc.add_argument("--methods", nargs="+", help=f"refiner names (default: {' '.join(a.methods)})")
    acc.add_argument("--chosen", default=a.chosen, help="the refiner checked against the paper's rows")
    acc.add_argument("--cache-dir", default=a.cache_dir, help="where generated sets are kept and reused")
    acc.add_argument("--no-cache", action="store_true", help="generate the sets afresh and keep nothing")
    acc.add_argument("--workers", type=_positive_int, default=a.workers, help="processes generating a set")
    acc.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    acc.add_argument("--quiet", action="store_true", help="no progress lines")
    acc.set_defaults(func=_accuracy)

    gen = sub.add_parser("generate", help="generate a synthetic pair set (npz) and report its statistics")
    gen.add_argument("--preset", default="mp3d-like", help="preset name (planegeom.synth.PRESETS)")
    gen.add_argument("--n", type=_positive_int, default=1000, help="number of pairs")
    gen.add_argument("--subset", action="store_true", help="the first 100 pairs only (overrides --n)")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--out", help="output file (.npz)")
    gen.add_argument("--report", action="store_true", help="print the statistics beside the realism targets and save a PNG of the distributions "
                          "(at --plot, or beside --out)")
    gen.add_argument("--plot", help="save a PNG of the distributions here")
    gen.add_argument("--workers", type=_positive_int, default=1, help="processes (the output is identical)")
    gen.add_argument("--quiet", action="store_true", help="no progress bar")
    gen.set_defaults(func=_generate)

    sr = sub.add_parser("siftrealism", help="correct SIFT matches per matched plane on the real frames of shared/data/external "
                        "beside a synthetic preset with images (the texture target)",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sr.add_argument("--preset", default="mp3d-train", help="synthetic preset (rendered with images)")
    sr.add_argument("--pairs", type=int, default=100, help="synthetic pairs (0: the real pairs only)")
    sr.add_argument("--seed", type=int, default=1, help="seed of the synthetic set")
    sr.add_argument("--data-root", help="folder of the real frames (None: $PLANEGEOM_SHARED/data/external or ../shared/data/external)")
    sr.add_argument("--tolerance", type=float, help="pixels from the ground-truth homography for a correct match "
                    "(None: planegeom.synth.realism.SIFT_TOLERANCE_PX, 8)")
    sr.add_argument("--textured-share", type=float, help="replace the rooms' share of textured surfaces, to calibrate "
                    "it (None: the preset's)")
    sr.add_argument("--workers", type=_positive_int, default=1, help="processes generating the synthetic set")
    sr.add_argument("--json", help="also write the results record (bench.results; per-pair counts and summaries) to this JSON file")
    sr.add_argument("--quiet", action="store_true", help="no progress on stderr")
    sr.set_defaults(func=_siftrealism)

    sb = sub.add_parser("synthbench", help="throughput of the synthetic benchmark (test set on one core, training streams)")
    sb.add_argument("--test-pairs", type=_positive_int, default=200)
    sb.add_argument("--train-pairs", type=_positive_int, default=2000)
    sb.add_argument("--workers", type=_positive_int, default=2, help="processes of the parallel training stream")
    sb.add_argument("--streams", nargs="+", metavar="PRESET",
                    help="training streams to time (default: the four that planegeom train reads)")
    sb.add_argument("--seed", type=int, default=0)
    sb.add_argument("--stages", nargs="*", metavar="PRESET",
                    help="also split these presets' time per pair into stages (default with no name: mp3d-train)")
    sb.add_argument("--stage-pairs", type=_positive_int, default=512,
                    help="pairs timed by stage (whole rooms of 16 and 32 pairs)")
    sb.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    sb.set_defaults(func=_synthbench)

    lb = sub.add_parser("learnbench", help="inference throughput of the paper-size NOPE-SAC pose head (pairs/s, GFLOP/s vs torch matmul)")
    lb.add_argument("--pairs", type=_positive_int, default=512, help="pairs in the batched call")
    lb.add_argument("--matches", type=_positive_int, default=8, help="mean correspondences per pair")
    lb.add_argument("--spread", type=int, default=2, help="correspondences per pair uniform in matches +- spread")
    lb.add_argument("--loop-pairs", type=_positive_int, default=16, help="pairs also run one at a time (padded and unpadded)")
    lb.add_argument("--repeats", type=_positive_int, default=3, help="timed rounds after a warm-up (median)")
    lb.add_argument("--threads", type=_positive_int, default=1, help="torch threads")
    lb.add_argument("--seed", type=int, default=0)
    lb.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    lb.set_defaults(func=_learnbench)

    tu = sub.add_parser("tune", help="grid-search the analytic refiners' noise-level options on a training preset")
    tu.add_argument("--preset", default="mp3d-realistic-train")
    tu.add_argument("--pairs", type=_positive_int, default=300)
    tu.add_argument("--seed", type=int, default=1)
    tu.add_argument("--methods", nargs="+", help="refiners to tune (default: all in bench.tune.GRIDS)")
    tu.add_argument("--plane-map", action="store_true",
                    help="choose plane-map's options instead (bench.plane_map_tune: ten training sets, coordinate descent)")
    tu.add_argument("--nopesac-map", choices=("mp3d", "scannet"), metavar="FAMILY",
                    help="choose nopesac-map's MAP priors for this family instead (bench.plane_map_tune: the family's "
                         "training sets, maximum likelihood then coordinate descent)")
    tu.add_argument("--weights", help="with --nopesac-map: the head's weights file (default: nopesac-map's own)")
    tu.add_argument("--draws", nargs="+", metavar="SEED:PAIRS", help="with --plane-map / --nopesac-map: pairs per "
                    "training set and seed (defaults 1:2000 3:3000 / 1:1500 3:1500)")
    tu.add_argument("--rounds", type=_positive_int, default=None,
                    help="with --plane-map / --nopesac-map: coordinate-descent rounds (defaults 3 / 2)")
    tu.add_argument("--workers", type=_positive_int, default=1, help="with --plane-map / --nopesac-map: processes generating the sets")
    tu.set_defaults(func=_tune)

    tr = sub.add_parser("train", help="train NOPE-SAC (pose head and matcher) on a family's synthetic training streams")
    tr.add_argument("--preset", default="mp3d-like", help="the family (mp3d-like or scannet-like); training reads its "
                    "*-train and *-realistic-train streams, never the test set")
    tr.add_argument("--config", choices=("small", "small-pi", "medium-pi", "small-noaim", "small-nowarp", "paper"), default="small",
                    help="learned.configs: reduced widths, the same with permutation-invariant scoring (and twice as wide, "
                         "trained on four times the pairs), without the AIM, "
                         "without the plane warping (the paper's AIM / warping ablation), or the official sizes")
    tr.add_argument("--out", required=True, help="output directory (checkpoints, metrics.jsonl, cached pair sets)")
    tr.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    tr.add_argument("--max-iterations", type=_positive_int, help="stop after this many iterations in total (resumable)")
    tr.add_argument("--threads", type=_positive_int, default=1, help="torch threads")
    tr.add_argument("--workers", type=_positive_int, default=1, help="processes generating the training pairs")
    tr.add_argument("--quiet", action="store_true", help="no progress bar")
    tr.set_defaults(func=_train)

    pb = sub.add_parser("mapbench", help="throughput of the posterior refiners (plane-map, plane-map-upright), one core")
    pb.add_argument("--pairs", type=_positive_int, default=2000)
    pb.add_argument("--planes", type=_positive_int, default=8, help="correspondences per random pair")
    pb.add_argument("--repeats", type=_positive_int, default=5)
    pb.add_argument("--seed", type=int, default=0)
    pb.add_argument("--data", help="time on the pairs of this set file instead of random pairs")
    pb.add_argument("--nlopt-pairs", type=int, default=200, help="also minimise plane-map's objective pair by pair with "
                    "nlopt on the first this many pairs (bench.plane_map_nlopt; 0: not)")
    pb.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    pb.set_defaults(func=_mapbench)

    mb = sub.add_parser("microbench", help="throughput of the core on batches of random pairs (pairs/s, one core)")
    mb.add_argument("--pairs", type=_positive_int, default=10000)
    mb.add_argument("--planes", type=_positive_int, default=8)
    mb.add_argument("--repeats", type=_positive_int, default=7)
    mb.add_argument("--seed", type=int, default=0)
    mb.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    mb.set_defaults(func=_microbench)

    rp = sub.add_parser("reproduce", formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        help="the paper's tables reproduced on the synthetic benchmark, ours beside the paper's rows")
    rp.add_argument("tables", nargs="*", metavar="TABLE", help="table labels (default: every pose-related table; --list)")
    rp.add_argument("--list", action="store_true", help="list the tables and exit")
    rp.add_argument("--family", choices=("mp3d", "scannet"), default="mp3d", help="the dataset family of the sets")
    rp.add_argument("--pairs", type=_positive_int, default=200, help="pairs of each synthetic set")
    rp.add_argument("--seed", type=int, default=0, help="seed of the sets")
    rp.add_argument("--slow-pairs", type=_positive_int, default=5, help="pairs for the slow SparsePlanes replicas")
    rp.add_argument("--workers", type=_positive_int, default=1, help="processes generating the sets")
    rp.add_argument("--option", action="append", metavar="REFINER.OPTION=VALUE",
                    help="a refiner option, wherever that refiner runs (repeatable)")
    rp.add_argument("--out", default="results/reproduce", help="folder for results.json, results.csv, PNGs, cached sets")
    rp.add_argument("--no-cache", action="store_true", help="do not keep the generated sets under OUT/sets")
    rp.add_argument("--plot", action="store_true", help="also write PNGs (error CDFs, ours against the paper)")
    rp.add_argument("--check", metavar="BASELINE", help="compare with a baseline (its tables, family, pairs and seed); "
                    "exit status 1 on a regression beyond its tolerances")
    rp.add_argument("--write-baseline", metavar="FILE", help="write a baseline of this run (tolerances from --seeds)")
    rp.add_argument("--seeds", type=int, nargs="+", help="with --write-baseline: the seeds whose spread sets the tolerances")
    rp.add_argument("--quiet", action="store_true", help="no progress bar")
    rp.add_argument("--json", help="also write the run as a results record (bench.results), e.g. bench/results/reproduce.json")
    rp.set_defaults(func=_reproduce)

    me = sub.add_parser("membench", help="peak memory of every plane-only refiner at 10^3, 10^4 and 10^5 matches "
                        "(one process each)")
    me.add_argument("--matches", type=_positive_int, nargs="+", help="numbers of matches (default: 1000 10000 100000)")
    me.add_argument("--methods", nargs="+", help="refiner names (default: every plane-only refiner)")
    me.add_argument("--seed", type=int, default=0)
    me.add_argument("--timeout", type=float, default=300.0, help="seconds allowed per refiner and M")
    me.add_argument("--quiet", action="store_true", help="no progress lines")
    me.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    me.set_defaults(func=_membench)

    fz = sub.add_parser("fuzz", help="every plane-only refiner on random, degenerate and hostile problems: counts of NaN, "
                        "non-rotations, exceptions, batch-dependent results and statuses")
    fz.add_argument("--problems", type=_positive_int, default=10_000, help="problems for the vectorised core refiners")
    fz.add_argument("--slow-problems", type=_positive_int, help="problems for the others (default: the smaller of "
                    "--problems and 10000)")
    fz.add_argument("--methods", nargs="+", help="refiner names (default: every plane-only refiner)")
    fz.add_argument("--seed", type=int, default=0)
    fz.add_argument("--chunk", type=_positive_int, default=512, help="problems per batch")
    fz.add_argument("--recheck-every", type=_positive_int, default=1, help="refine every k-th chunk again in other "
                    "batches (default: every chunk; a sample of each chunk is always refined alone too)")
    fz.add_argument("--threads", type=_positive_int, default=1, help="torch threads of the learned heads")
    fz.add_argument("--checkpoint", help="keep the progress in this JSON file after every chunk and continue from it "
                    "when it exists (same settings); removed when the run completes")
    fz.add_argument("--quiet", action="store_true", help="no progress line")
    fz.add_argument("--json", help="also write the results record (bench.results) to this JSON file")
    fz.set_defaults(func=_fuzz)

    rs = sub.add_parser("results", help="regenerate bench/RESULTS.md from the benchmark records in bench/results/")
    rs.add_argument("--dir", help="folder of records (default: bench/results)")
    rs.add_argument("--out", help="markdown file to write (default: bench/RESULTS.md)")
    rs.set_defaults(func=_results)

    rc = sub.add_parser("reconstruct", help="the planar 3D scene of a synthetic pair: export (PLY, GLB, PNG) and the "
                        "paper's plane AP and matching metrics")
    rc.add_argument("--data", required=True, help="a pair set written by planegeom generate --out")
    which = rc.add_mutually_exclusive_group(required=True)
    which.add_argument("--pair", type=int, help="index of the pair to reconstruct and export")
    which.add_argument("--pairs", type=_positive_int, help="score the first N pairs, metrics pooled (no export)")
    rc.add_argument("--method", default="gt", help="a refiner name (planegeom.refiners.names()) or 'gt' for the GT pose")
    rc.add_argument("--out", help="output directory (scene.ply, scene.glb, scene.png, metrics.json)")
    rc.add_argument("--no-pose-check", action="store_true",
                    help="merge every candidate match, not only those the pose agrees with (NOPE-SAC's filter)")
    rc.set_defaults(func=_reconstruct)

    sweep_command.add_parser(sub, _positive_int)
    return parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


#: Commands that make synthetic scenes (they need the render extra).
_RENDERS = ("generate", "synthbench", "reproduce", "tune", "train", "accuracy")


def _require_render(args) -> None:
    if args.command in _RENDERS and not getattr(args, "list", False):
        from .compare import render_extra_missing

        missing = render_extra_missing()
        if missing:
            raise ValueError(f"{args.command}: the synthetic scenes need {missing!r}, which is not installed: "
                             "pip install 'planegeom[render]'")


def main(argv=None) -> int:
    """Run the command; a user error (ValueError: a bad argument, file or path) is one line on stderr and
    exit status 2, Ctrl-C one line and status 130; anything else is a bug and keeps its traceback."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    args.argv = argv
    try:
        _check_json(args)
        if args.command == "generate":
            _generate_outputs(args)   # a bad output path is found before any import or work
        _require_render(args)
        return args.func(args)
    except ValueError as exc:
        print(f"planegeom: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        print(f"planegeom: {str(exc) or 'interrupted'}", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
