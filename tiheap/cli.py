"""Command line: `python -m tiheap [run] [options]`. A thin layer, no physics.

A user's mistake (bad parameter, unreadable config, unavailable arch, an
output directory that exists) is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import errno
import sys
from pathlib import Path

from .backend import ARCHES
from .errors import UserError
from .job import GuardTripped, RunOptions, resume_job, run_job
from .output import vplot
from .params import (
    DOCS,
    HOP_ROUNDINGS,
    OPTION_DEFAULTS,
    Params,
    default_dt,
    load_config,
    read_toml,
    xi_from_grain_diameter,
)
from .sweep.command import add_sweep_parser, sweep_command
from .sweep.verify import add_verify_parser, verify_command

SUBCOMMANDS = ("run", "resume", "bench", "reproduce", "sweep", "verify", "analyze", "movie",
               "map", "calibrate")

# CLI flag -> parameter name (flags use dashes, TOML keys underscores).
_PARAM_FLAGS = ["L", "gamma", "nbar", "delta", "shakes", "seed", "xi", "nu", "eta", "cutoff",
                "theta_c", "n0sq", "n1sq", "dt", "avalanche_dt", "max_sweeps",
                "max_flight_time"]


#: OSErrors that only a write gives (a full disk, a quota, a read-only file system).
_WRITE_ERRNOS = frozenset(getattr(errno, n) for n in ("ENOSPC", "EDQUOT", "EROFS", "EFBIG")
                          if hasattr(errno, n))


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit code 2
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _number(kind):
    def parse(text: str):
        try:
            return kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
    parse.__name__ = kind.__name__
    return parse


def build_parser() -> argparse.ArgumentParser:
    defaults = Params()
    ap = _Parser(prog="tiheap", description="Simulate a vertically shaken granular layer "
                 "(continuum sheet + grain hopping) on Taichi.",
                 epilog="Without a command, run is assumed: `python -m tiheap --arch cpu` runs "
                 "the default simulation. `python -m tiheap COMMAND --help` lists a command's "
                 "options with units and defaults.",
                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    sub = ap.add_subparsers(dest="command", parser_class=_Parser)
    run = sub.add_parser("run", help="run one simulation (the default command)",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                         description="Run one simulation and write series.csv, frames, a "
                         "movie, final.npz and params.toml into a fresh output directory.")
    g = run.add_argument_group("machine")
    g.add_argument("--arch", default=None, choices=ARCHES,
                   help="Taichi backend (default: cpu); gpu tries cuda, then vulkan on a "
                   "real GPU (a CPU emulation such as llvmpipe is passed over: ask for vulkan "
                   "to use one), then falls back to cpu; on a GPU a lattice whose fields "
                   "need more than 90%% of the device's memory is refused "
                   "(TIHEAP_GPU_MEMORY_GB sets the cap, in GiB)")
    g.add_argument("--threads", type=_number(int), default=None,
                   help="CPU threads (default: all cores)")
    g = run.add_argument_group("model parameters (units: a, U0, U0/g; see docs/model.md)")
    g.add_argument("--config", type=Path, default=None,
                   help="TOML file with any of these names; flags override it")
    for name in _PARAM_FLAGS:
        unit, meaning = DOCS[name]
        kind = int if isinstance(getattr(defaults, name), int) else float
        flag = "--" + name.replace("_", "-")
        g.add_argument(flag, dest=name, type=_number(kind), default=None,
                       help=f"{meaning} [{unit}] (default: {getattr(defaults, name):g})")
    g.add_argument("--grain-diameter", type=_number(float), default=None, metavar="MM",
                   help="derive xi from the grain diameter in mm (xi = 5.959 at 1 mm)")
    g = run.add_argument_group("model options (readings the model text leaves open; "
                               "docs/model.md)")
    g.add_argument("--hop-rounding", dest="hop_rounding", choices=HOP_ROUNDINGS, default=None,
                   help=f"{DOCS['hop_rounding'][1]} (default: "
                   f"{OPTION_DEFAULTS['hop_rounding']})")
    g.add_argument("--launch-hops", dest="launch_hops", default=None,
                   action=argparse.BooleanOptionalAction,
                   help="the launch (first rebound, at alpha(n) gamma) redistributes grains "
                   "(default: yes); --no-launch-hops: it only sets u = alpha(n) gamma, h = 0, "
                   "and grains first hop at the next bounce")
    g = run.add_argument_group("output")
    g.add_argument("--out", type=Path, default=None,
                   help="output directory (default: a fresh directory under runs/)")
    g.add_argument("--frame-every", type=_number(int), default=None, metavar="F",
                   help="a PNG frame every F shakes (default: about 50 frames)")
    g.add_argument("--movie", choices=["gif", "mp4", "none"], default=None,
                   help="movie format (default: gif)")
    g.add_argument("--checkpoint-every", type=_number(int), default=None, metavar="N",
                   help="write a crash-safe checkpoint every N shakes (default: none)")
    g.add_argument("--quiet", action="store_true", default=None,
                   help="no progress bar and no summary")
    g.add_argument("--resume", type=Path, default=None, metavar="DIR",
                   help="continue the run in DIR from its checkpoint (same as `resume DIR`); "
                   "--shakes, --arch, --threads, --checkpoint-every and --quiet are applied, "
                   "any other flag (or --config value) that differs from the run's is refused")

    res = sub.add_parser("resume", help="continue a checkpointed run",
                         formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                         description="Continue the run in DIR from its current checkpoint; "
                         "outputs written after the checkpoint are cut back first, so the "
                         "result is bit-identical to an uninterrupted run.")
    res.add_argument("dir", type=Path, help="the run's output directory")
    res.add_argument("--shakes", type=_number(int), default=None,
                     help="run to this many shakes in all (default: the run's own)")
    res.add_argument("--checkpoint", type=Path, default=None,
                     help="resume from this checkpoint file instead of the current one")
    res.add_argument("--arch", default=None, choices=ARCHES,
                     help="Taichi backend (default: the one the run used)")
    res.add_argument("--threads", type=_number(int), default=None, help="CPU threads")
    res.add_argument("--quiet", action="store_true", help="no progress bar and no summary")

    b = sub.add_parser("bench", help="benchmark the kernels on a fixed workload",
                       formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                       description="Time the first K shakes of the default parameters with "
                       "gamma = 10, seed 0, per lattice size; print shakes/s, site-steps/s, "
                       "sweeps/s, the time split and effective GB/s against a NumPy copy. "
                       "The bit-for-bit check against the NumPy reference is the tests' "
                       "(tests/test_bench_reference.py).")
    b.add_argument("--L", type=_number(int), nargs="+", default=[128, 256, 512],
                   help="lattice sides")
    b.add_argument("--shakes", type=_number(int), default=5, help="shakes K per repeat")
    b.add_argument("--repeats", type=_number(int), default=3, help="repeats (median)")
    b.add_argument("--arch", default="cpu", choices=ARCHES)
    b.add_argument("--threads", type=_number(int), nargs="+", default=None,
                   help="CPU threads; several (e.g. 1 2): the bench once per count, each in "
                   "its own process, and the thread scaling")
    b.add_argument("--reference-L", type=_number(int), default=None, metavar="L",
                   help="deprecated, does nothing: accepted so that old command lines "
                   "still run; the bit-for-bit check against the NumPy reference is "
                   "tests/test_bench_reference.py's")
    b.add_argument("--replicas", type=_number(int), default=0,
                   help="also time R replicas in one batch against R runs one after another "
                   "(0: skip)")
    b.add_argument("--replica-L", type=_number(int), default=128,
                   help="L of the batched-replica comparison")
    b.add_argument("--baselines", type=_number(int), nargs="*", default=None, metavar="L",
                   help="also time the NumPy and Numba scripts of the same model at these L "
                   "(none given: 128 512), all at tiheap's dt, and check that they agree "
                   "statistically")
    b.add_argument("--agreement-seeds", type=_number(int), default=8, metavar="N",
                   help="seeds per implementation of the --baselines agreement check (0: skip)")
    b.add_argument("--json", type=Path, default=None, help="also write the numbers here")

    rp = sub.add_parser("reproduce", help="answer the six standard questions (figures, report)",
                        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                        description="Run the ensembles behind the model's six questions on "
                        "Dask, fit them, and write fig1..fig6 and report.md/json. Resumable: "
                        "rerunning skips completed runs.")
    rp.add_argument("--quick", action="store_true",
                    help="a reduced version (small L, few seeds and shakes) for CI; the "
                    "same as --preset quick")
    rp.add_argument("--preset", choices=("quick", "study"), default=None,
                    help="sizes: 'study' (the default: the finite-size study's L = 64..512, "
                    "about 3 h on 2 cores) or 'quick'")
    rp.add_argument("--out", type=Path, default=Path("reproduce"), help="output directory")
    rp.add_argument("--workers", type=_number(int), default=None,
                    help="workers of the embedded local cluster (default: one per core)")
    rp.add_argument("--scheduler", default=None,
                    help="a Dask scheduler address or scheduler JSON file instead")
    rp.add_argument("--nbar", type=_number(float), default=None,
                    help="the initial thickness for every run (grains; default "
                    f"{defaults.nbar:g}); not applied to the depinning scan, which scans nbar")
    rp.add_argument("--xi", type=_number(float), default=None,
                    help=f"the hop-range scale for every run (lattice units; default "
                    f"{defaults.xi:g}, grains of 1 mm)")
    rp.add_argument("--parts", nargs="+", default=None, metavar="PART",
                    help="run and report only these parts (morphology, coarsening, "
                    "structure, onset, depinning; structure needs the first two): the "
                    "report then says which parts it holds (default: all)")

    add_sweep_parser(sub)
    add_verify_parser(sub)

    an = sub.add_parser("analyze", help="stage fits of a sweep store or a run directory",
                        description="Fit k0, z and ks (bootstrap errors over seeds) for every "
                        "combination of the non-seed axes, the spread of log10 k0, and across "
                        "gamma z(gamma), log10 k0 vs log10 gamma and gamma_c; print a table "
                        "and write analysis.json into STORE. Needs no Taichi.")
    an.add_argument("store", type=Path, help="a sweep store (zarr directory) or a run directory")
    an.add_argument("--json", type=Path, default=None, metavar="FILE",
                    help="write the results here (default: STORE/analysis.json)")
    an.add_argument("--boot", type=_number(int), default=200, metavar="N",
                    help="bootstrap resamples over seeds (default: 200)")
    an.add_argument("--plot", action="store_true",
                    help="a run directory only: also draw V.png, V(k) with its stage fit "
                    "(needs matplotlib)")

    mp = sub.add_parser("map", help="the answers over the readings nbar and xi (from sweeps)",
                        description="From sweep stores over (xi, nbar, gamma, seed) and the "
                        "depinning scans of `python -m tiheap.experiments.depinning_map`, "
                        "the answers at every (nbar, xi): z slope and intercept over gamma "
                        "= 6-14, k0 at gamma = 10, gamma_c, the depinning slope; writes "
                        "map.json, map.md and map.png. Needs no Taichi.")
    mp.add_argument("stores", type=Path, nargs="+", help="sweep stores (zarr directories)")
    mp.add_argument("--depinning", type=Path, default=None, metavar="FILE",
                    help="depinning_map.json of the depinning scans")
    mp.add_argument("--out", type=Path, required=True, help="output directory")
    mp.add_argument("--K", type=_number(int), default=60,
                    help="shakes every fit is cut at (default: 60)")
    mp.add_argument("--boot", type=_number(int), default=100, metavar="N",
                    help="bootstrap resamples over seeds (default: 100)")

    cal = sub.add_parser("calibrate", help="the readings (nbar, xi) that reproduce observed "
                         "answers", description="Given observed answers with errors in "
                         "TARGETS.toml (any of z_slope, z_intercept, k0_10, gamma_c, "
                         "depin_slope, [k0] at a gamma, [gamma0] at an nbar), find the best "
                         "nbar and xi on the map, the 1 and 2 sigma regions, and the other "
                         "answers there; writes calibration.json and misfit.png (and "
                         "refine.toml when the map does not cover the region). --verify "
                         "runs the model at the best reading and says whether the given "
                         "answers agree with it there; --rounds N calibrates again with "
                         "each verified reading added to the map until they do.")
    cal.add_argument("targets", type=Path, help="TARGETS.toml")
    cal.add_argument("--map", type=Path, default=None, metavar="MAP.json",
                     help="the map (default: [map] path in TARGETS.toml, else the one "
                     "shipped in docs/results/map/)")
    cal.add_argument("--out", type=Path, default=None,
                     help="output directory (default: TARGETS without its suffix)")
    cal.add_argument("--verify", action="store_true",
                     help="run the model at the best reading (the map's L, seeds, K and "
                     "gammas) and judge every given answer there: pulls, chi2, p and a "
                     "verdict, in calibration.json under verification")
    cal.add_argument("--rounds", type=_number(int), default=None, metavar="N",
                     help="with --verify (implied): while the verdict is inconsistent, add "
                     "the verified reading to the map and calibrate again; at most N "
                     "readings run")
    cal.add_argument("--verify-L", type=_number(int), default=None, metavar="L",
                     help="lattice side of the verification runs (default: the map's)")
    cal.add_argument("--verify-seeds", type=_number(int), default=None, metavar="N",
                     help="seeds 0..N-1 (default: the map's seeds)")
    cal.add_argument("--verify-shakes", type=_number(int), default=None, metavar="K",
                     help="shakes of the runs, and the cut of every fit (default: the "
                     "map's K)")
    cal.add_argument("--verify-gammas", type=_number(float), nargs="+", default=None,
                     metavar="G", help="gammas to run (default: those every map point has)")
    cal.add_argument("--workers", type=_number(int), default=None,
                     help="local Dask workers of the verification sweep (default: one per "
                     "core)")
    cal.add_argument("--boot", type=_number(int), default=100, metavar="N",
                     help="bootstrap resamples over seeds of the verified answers "
                     "(default: 100, as the map)")

    mv = sub.add_parser("movie", help="movies of a sweep's (or a run's) density snapshots",
                        description="One movie per run under STORE/movies/, or with --montage "
                        "one movie of a grid of runs (rows gamma, columns seed, one colour "
                        "scale). A run directory gives the movie of its snapshots/.")
    mv.add_argument("store", type=Path, help="a sweep store (zarr directory) or a run directory")
    mv.add_argument("--montage", action="store_true", help="one movie of all runs side by side")
    mv.add_argument("--out", type=Path, default=None, metavar="FILE",
                    help="the movie file (a folder for per-run movies; default: under "
                    "STORE/movies/)")
    mv.add_argument("--format", dest="movie_format", choices=["gif", "mp4"], default=None,
                    help="movie format (default: the suffix of --out, else mp4)")
    mv.add_argument("--fps", type=_number(float), default=None, metavar="F",
                    help="frames per second (default: 4 for a sweep, 8 for a run)")
    return ap


def _params_and_options(args: argparse.Namespace):
    model, run = ({}, {})
    if args.config is not None:
        model, run = load_config(args.config)
    for name in [*_PARAM_FLAGS, *OPTION_DEFAULTS]:
        v = getattr(args, name)
        if v is not None:
            model[name] = v
    if args.grain_diameter is not None:
        if args.xi is not None:
            raise UserError("give either --xi or --grain-diameter, not both")
        model["xi"] = xi_from_grain_diameter(args.grain_diameter)
    xi = model.get("xi")
    if "dt" not in model and isinstance(xi, int | float) and not isinstance(xi, bool) and xi > 0:
        dt = default_dt(xi)
        if dt != Params.dt:  # small grains: the default step would not resolve their flights
            model["dt"] = dt
            print(f"tiheap: dt = {dt:g} (the default {Params.dt:g} would not resolve the "
                  f"shortest flights at xi = {xi:.4g})", file=sys.stderr)
    for key in ("arch", "threads", "out", "frame_every", "movie", "quiet", "checkpoint_every"):
        v = getattr(args, key)
        if v is not None:
            run[key] = v
    params = Params.from_dict(model)
    for key, kind, what in (("out", str, "a directory path"), ("quiet", bool, "true or false"),
                            ("movie", str, "gif, mp4 or none"), ("arch", str, "an arch name")):
        v = run.get(key)
        if v is not None and not isinstance(v, kind | Path) or (key == "out" and v == ""):
            raise UserError(f"{key} must be {what}, got {v!r}"[:200])
    opts = RunOptions(
        arch=str(run.get("arch", "cpu")),
        threads=run.get("threads"),
        out=Path(run["out"]) if run.get("out") is not None else None,
        frame_every=run.get("frame_every"),
        movie=str(run.get("movie", "gif")),
        quiet=bool(run.get("quiet", False)),
        checkpoint_every=run.get("checkpoint_every"),
    )
    for name in ("frame_every", "checkpoint_every"):
        v = getattr(opts, name)
        if v is not None and (isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise UserError(f"{name} must be a positive integer, got {v!r}")
    return params, opts


def _resume_request(args: argparse.Namespace) -> tuple[dict, dict]:
    """What `run --resume DIR` was given: (the options a resume applies:
    shakes, arch, threads, quiet, checkpoint_every; everything else, which a
    resume keeps and `resume_job` refuses where it differs from the run)."""
    model, run = ({}, {})
    if args.config is not None:
        model, run = load_config(args.config)
    for name in [*_PARAM_FLAGS, *OPTION_DEFAULTS]:
        if getattr(args, name) is not None:
            model[name] = getattr(args, name)
    if args.grain_diameter is not None:
        if args.xi is not None:
            raise UserError("give either --xi or --grain-diameter, not both")
        model["xi"] = xi_from_grain_diameter(args.grain_diameter)
    for key in ("arch", "threads", "out", "frame_every", "movie", "quiet", "checkpoint_every"):
        if getattr(args, key) is not None:
            run[key] = getattr(args, key)
    applied = {k: run.pop(k) for k in ("arch", "threads", "quiet", "checkpoint_every")
               if k in run}
    if "shakes" in model:
        applied["shakes"] = model.pop("shakes")
    for key, v in applied.items():  # as a fresh run checks them (config values unvalidated)
        if key == "arch" and not isinstance(v, str):
            raise UserError(f"arch must be an arch name, got {v!r}"[:200])
        if key == "quiet" and not isinstance(v, bool):
            raise UserError(f"quiet must be true or false, got {v!r}"[:200])
        if key in ("threads", "checkpoint_every", "shakes") and (
                isinstance(v, bool) or not isinstance(v, int) or v < 1):
            raise UserError(f"{key} must be a positive integer, got {v!r}"[:200])
    return applied, {**model, **run}


def _previous_run_options(directory: Path) -> dict:
    """The run options of the run in `directory`, with the arch it ran on
    (`arch_used`, provenance that load_config drops): a resume's default arch."""
    try:
        path = Path(directory) / "params.toml"
        opts = load_config(path)[1]
        used = read_toml(path).get("run", {}).get("arch_used")
    except UserError:
        return {}  # resume_job reports the missing or broken run directory
    return {**opts, "arch_used": used} if isinstance(used, str) else opts


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or (argv[0] not in SUBCOMMANDS and argv[0] not in ("-h", "--help")):
        argv = ["run", *argv]
    args = build_parser().parse_args(argv)
    try:
        if args.command == "analyze":
            # Lazy here and below: analysis (SciPy, xarray), movies (imageio, xarray) and
            # reproduce (Dask) take seconds to import; a run needs none of them.
            from .experiments.analyze import analyze_command

            if args.boot < 0:
                raise UserError("--boot must be >= 0")
            if args.plot:
                vplot.run_dir_series(args.store)  # a run directory, or exit 2 before fitting
            code = analyze_command(args.store, json_path=args.json, n_boot=args.boot)
            if args.plot and (png := vplot.plot_run_dir(args.store)) is not None:
                print(f"plot in {png}")
            return code
        if args.command == "movie":
            from .movies import movie_command

            return movie_command(args.store, montage=args.montage, out=args.out,
                                 fmt=args.movie_format, fps=args.fps)
        if args.command == "sweep":
            return sweep_command(args)
        if args.command == "verify":
            return verify_command(args)
        if args.command == "map":
            from .experiments.readings_map import build_map, write_map

            m = build_map(args.stores, args.depinning, K=args.K, n_boot=args.boot)
            for path in write_map(m, args.out):
                print(path)
            return 0
        if args.command == "calibrate":
            from .experiments.calibrate_verify import calibrate_command

            return calibrate_command(args.targets, out=args.out, map_path=args.map,
                                     verify=args.verify, rounds=args.rounds,
                                     verify_L=args.verify_L, verify_seeds=args.verify_seeds,
                                     verify_shakes=args.verify_shakes,
                                     verify_gammas=args.verify_gammas, workers=args.workers,
                                     n_boot=args.boot, progress=None)
        if args.command == "reproduce":
            from .experiments.reproduce import reproduce

            rep = reproduce(args.out, quick=args.quick, preset=args.preset, workers=args.workers,
                            readings={"nbar": args.nbar, "xi": args.xi},
                            scheduler=args.scheduler, progress=None, parts=args.parts)
            print(f"tiheap reproduce ({rep.results['mode']}): figures and report in "
                  f"{args.out}/ ({sum(rep.wall_s.values()):.0f} s)")
            return 0
        if args.command == "bench":
            if (min(args.L) < 4 or args.shakes < 1 or args.repeats < 1 or args.replicas < 0
                    or args.replica_L < 4):
                raise UserError("bench needs L >= 4, --shakes >= 1, --repeats >= 1, "
                                "--replicas >= 0 and --replica-L >= 4")
            baselines = args.baselines
            if baselines is not None and not baselines:
                baselines = [128, 512]
            if baselines and min(baselines) < 8:
                raise UserError("bench --baselines needs L >= 8")
            if args.threads is not None and min(args.threads) < 1 or args.agreement_seeds < 0:
                raise UserError("bench needs --threads >= 1 and --agreement-seeds >= 0")
            if args.reference_L:  # 0 asked to skip the comparison: what now always happens
                import warnings

                with warnings.catch_warnings():  # shown: Python hides these outside __main__
                    warnings.simplefilter("always", DeprecationWarning)
                    warnings.warn("tiheap bench: --reference-L is deprecated and does nothing "
                                  "(the reference check is tests/test_bench_reference.py)",
                                  DeprecationWarning, stacklevel=1)
            from .bench import run_bench  # its baselines are not a run's business

            run_bench(args.L, args.shakes, args.repeats, args.arch, args.threads,
                      None, args.json, replicas=args.replicas,
                      replica_L=args.replica_L, baselines=baselines,
                      agreement_seeds=args.agreement_seeds)
            return 0
        if args.command == "run" and args.resume is None:
            params, opts = _params_and_options(args)
            result = run_job(params, opts)
        else:
            directory = args.dir if args.command == "resume" else args.resume
            if args.command == "resume":  # its every flag is one a resume applies
                applied, fixed = ({k: getattr(args, k) for k in ("arch", "threads", "shakes")
                                   if getattr(args, k) is not None}, {})
                applied["quiet"] = bool(args.quiet)
            else:
                applied, fixed = _resume_request(args)
            prev = _previous_run_options(directory)
            opts = RunOptions(arch=applied.get("arch") or prev.get("arch_used", "cpu"),
                              threads=applied.get("threads"),
                              quiet=bool(applied.get("quiet", False)),
                              checkpoint_every=applied.get("checkpoint_every"))
            result = resume_job(directory, opts, shakes=applied.get("shakes"),
                                checkpoint=getattr(args, "checkpoint", None), fixed=fixed)
        if not opts.quiet:
            print(result.summary())
        return 0
    except UserError as e:
        print(f"tiheap: error: {e}", file=sys.stderr)
        return 2
    except GuardTripped as e:
        print(f"tiheap: stopped: {e}", file=sys.stderr)
        return 3
    except OSError as e:  # a full disk, a vanished directory: the machine's, not a bug
        # Reads of a run's files say "cannot read" themselves (DataError); what is
        # left is a write, unless its errno says otherwise.
        where = f" ({e.filename})" if e.filename else ""
        what = ("cannot write outputs" if e.errno in _WRITE_ERRNOS or e.errno is None
                else "file system error")
        print(f"tiheap: error: {what}{where}: {e.strerror or e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tiheap: interrupted; outputs written so far are kept", file=sys.stderr)
        return 130
    return 0
