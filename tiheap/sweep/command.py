"""`tiheap sweep SWEEP.toml [--workers N] [--scheduler ADDRESS] [--store PATH] [--verify]`.

A thin layer over `run_sweep`, shaped to be plugged into tiheap's CLI
(`add_sweep_parser(subparsers)` + `sweep_command(args)`), and runnable on
its own as ``python -m tiheap.sweep.command`` until it is.

Exit codes: 0 every run complete; 1 some run failed (the others are kept;
run again to retry); 2 bad input, or the store is in use by another driver
(one line on stderr); 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..errors import UserError

DESCRIPTION = (
    "Run every combination of a sweep's axes (one simulation each) on Dask "
    "distributed and write them into one zarr store. Resumable: runs already "
    "complete in the store are skipped, so the same command continues an "
    "interrupted sweep; damaged runs are set aside and redone.")


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def configure_parser(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the sweep arguments to a parser (used by the CLI and by `main`)."""
    p.add_argument("spec", type=Path, metavar="SWEEP.toml",
                   help="sweep file: [base], [axes], optional [snapshots] and [run]")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                   help="worker processes of the embedded local cluster (default: one per "
                   "core)")
    g.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="use a running Dask cluster: tcp://host:8786 or a scheduler JSON file "
                   "(e.g. from dask-jobqueue or `dask scheduler --scheduler-file`)")
    p.add_argument("--store", type=Path, default=None, metavar="PATH",
                   help="zarr store (default: <spec stem>.zarr next to the spec)")
    p.add_argument("--retries", type=int, default=1, metavar="R",
                   help="resubmit a failed run R times before reporting it failed")
    p.add_argument("--verify", action="store_true",
                   help="before skipping a run already in the store, check the checksums of "
                   "all its arrays (default: a cheap check of its arrays and sizes)")
    p.add_argument("--status-every", type=_positive_float, default=30.0, metavar="S",
                   help="seconds between two status lines when not on a terminal")
    p.add_argument("--cost-log", type=Path, default=None, metavar="FILE",
                   help="write what the cost model learns from each finished task, and "
                   "its ETA every 2 s, to FILE (JSON lines)")
    p.add_argument("--no-progress", dest="progress", action="store_false",
                   help="no progress output (default: a bar on a terminal, otherwise one "
                   "line per completed run and a status line every 30 s)")
    p.set_defaults(progress=None, func=sweep_command)
    return p


def add_sweep_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``sweep`` on the CLI's subparsers (``sub.add_parser`` object)."""
    p = subparsers.add_parser("sweep", help="run a parameter sweep into a zarr store",
                              description=DESCRIPTION)
    return configure_parser(p)


def sweep_command(args: argparse.Namespace) -> int:
    """Run the sweep of parsed `args`; report; return the exit code."""
    from .runner import run_sweep  # Dask distributed (~1.5 s): not for --help or a bad spec

    # None: a bar on a terminal, lines (one per run, a status line) otherwise.
    progress = args.progress is not False
    try:
        result = run_sweep(args.spec, store=args.store, workers=args.workers,
                           scheduler=args.scheduler, progress=progress,
                           retries=args.retries, verify=args.verify,
                           report_every=args.status_every, cost_log=args.cost_log)
    except UserError as e:
        print(f"tiheap: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("tiheap: interrupted; complete runs are kept in the store and the same "
              "command resumes", file=sys.stderr)
        return 130
    print(result.report())
    return 0 if result.ok else 1


def main(argv: list[str] | None = None) -> int:
    """Stand-alone entry: ``python -m tiheap.sweep.command SWEEP.toml ...``."""
    p = configure_parser(argparse.ArgumentParser(prog="tiheap sweep", description=DESCRIPTION))
    args = p.parse_args(argv)
    return sweep_command(args)


if __name__ == "__main__":
    raise SystemExit(main())
