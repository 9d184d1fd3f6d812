"""A parameter sweep described in TOML: a base, axes, and which shakes to keep.

A sweep file looks like::

    [base]            # any Params names; defaults for the rest
    L = 64
    shakes = 200

    [axes]            # every combination of these lists is one run
    gamma = [6.0, 8.0, 10.0]
    nbar = [1.0, 2.0]
    seeds = 4         # a count n means seeds 0..n-1; or a list of ints

    [snapshots]       # density frames kept per run (a tiheap.schedules.Schedule): one of
    log = 10          #   M log-spaced shakes including 0 and K (the default; LogSpaced)
    # every = 20      #   every N shakes (and K; Every)
    # at = [0, 10, 100]   # (AtShakes)

    [run]             # optional: where the kernels run inside each task
    arch = "cpu"
    threads = 1
    batch = "auto"    # runs per task in one batch of replicas; 1: never batch

Everything is validated here, before any worker starts: each run's `Params`
is built (so an invalid value in any combination is a `ParameterError` naming
that combination), and each run gets a stable id from its parameters so that
a store can be resumed by a later invocation.
"""

from __future__ import annotations

import hashlib
import itertools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ..errors import ParameterError, UserError
from ..params import OPTION_DEFAULTS, Params, names, read_toml
from ..schedules import AtShakes, Every, LogSpaced, Schedule

#: Top-level tables a sweep file may have.
TABLES = ("base", "axes", "snapshots", "run")
#: Keys of the optional [run] table and their defaults.
RUN_DEFAULTS: dict[str, Any] = {"arch": "cpu", "threads": 1, "batch": "auto"}
#: Default number of log-spaced snapshots per run.
DEFAULT_LOG_SNAPSHOTS = 10
#: The snapshots of a run when [snapshots] says nothing.
DEFAULT_SNAPSHOTS = LogSpaced(DEFAULT_LOG_SNAPSHOTS)
#: Length of the parameter hash in a run id (hex digits, 40 bits).
HASH_DIGITS = 10
#: Longest readable part of a run id (it names a directory).
MAX_LABEL = 200


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its id, its full parameters and its axis values."""

    run_id: str
    params: Params
    coords: dict[str, Any]


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep (see the module docstring for the file format).

    `axes` maps axis names to their values in file order; the seed axis is
    always called ``seed`` (the file may say ``seeds``). `base` holds only
    what the file set; `base_params` fills in the defaults.
    """

    base: dict[str, Any]
    axes: dict[str, tuple[Any, ...]]
    #: Which shakes of each run keep a density snapshot; its `to_dict` is the
    #: [snapshots] table as the store records it ({"log": 10}, {"every": 20}, ...).
    snapshots: Schedule = DEFAULT_SNAPSHOTS
    arch: str = "cpu"
    threads: int = 1
    batch: int | str = "auto"
    source: Path | None = None

    @property
    def base_params(self) -> dict[str, Any]:
        """Every parameter that is not an axis, defaults included."""
        full = _first_params(self).to_dict()
        return {k: v for k, v in full.items() if k not in self.axes}

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values())

    def runs(self) -> list[RunSpec]:
        """Every combination of the axes, in row-major order of `axes`."""
        out = []
        for combo in itertools.product(*self.axes.values()):
            coords = dict(zip(self.axes, combo, strict=True))
            p = _params(self.base, coords, self.source)
            out.append(RunSpec(run_id=run_id(p, coords), params=p, coords=coords))
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-able description, stored in the sweep's zarr store."""
        return {
            "base": dict(self.base),
            "axes": {k: list(v) for k, v in self.axes.items()},
            "snapshots": self.snapshots.to_dict(),
            "run": {"arch": self.arch, "threads": self.threads, "batch": self.batch},
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str | Path | None = None) -> SweepSpec:
        """Parse and validate the tables of a sweep file (or of `to_dict`)."""
        return parse_spec(data, source)


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep TOML file; bad input is a one-line `UserError`."""
    path = Path(path)
    data = read_toml(path, "sweep file")
    return parse_spec(data, path)


def parse_spec(data: dict[str, Any], source: str | Path | None = None) -> SweepSpec:
    """Validate the tables of a sweep file; see `load_spec`."""
    where = str(source) if source is not None else "sweep"
    for key, value in data.items():
        if key not in TABLES:
            raise UserError(f"{where}: unknown key {key!r}; a sweep file has the tables "
                            f"{', '.join('[' + t + ']' for t in TABLES)}")
        if not isinstance(value, dict):
            raise UserError(f"{where}: {key} must be a table ([{key}]), got {value!r}")
    known = set(names())
    base = dict(data.get("base", {}))
    for key in base:
        if key not in known:
            raise ParameterError(f"{where}: unknown parameter base.{key}; known: "
                                 f"{', '.join(names())}")
    axes = _parse_axes(data.get("axes", {}), base, where)
    snapshots = _parse_snapshots(data.get("snapshots", {}), where)
    run = dict(RUN_DEFAULTS)
    for key, value in data.get("run", {}).items():
        if key not in RUN_DEFAULTS:
            raise UserError(f"{where}: unknown key run.{key}; known: "
                            f"{', '.join(RUN_DEFAULTS)}")
        run[key] = value
    if not isinstance(run["arch"], str):
        raise UserError(f"{where}: run.arch must be a string, got {run['arch']!r}")
    th = run["threads"]
    if isinstance(th, bool) or not isinstance(th, int) or th < 1:
        raise UserError(f"{where}: run.threads must be a positive integer, got {th!r}")
    b = run["batch"]
    if not (b == "auto" or (isinstance(b, int) and not isinstance(b, bool) and b >= 1)):
        raise UserError(f"{where}: run.batch must be \"auto\" or a positive integer (the most "
                        f"runs simulated together in one task; 1: never batch), got {b!r}")
    spec = SweepSpec(base=base, axes=axes, snapshots=snapshots, arch=run["arch"].lower(),
                     threads=th, batch=b, source=Path(source) if source is not None else None)
    if isinstance(snapshots, AtShakes):
        k_max = max(p.params.shakes for p in spec.runs())
        if max(snapshots.shakes, default=0) > k_max:
            raise UserError(f"{where}: snapshots.at has shake {max(snapshots.shakes)} beyond "
                            f"the last shake {k_max}")
    else:
        spec.runs()  # validates every combination, one line naming the bad one
    return spec


def _parse_axes(raw: dict[str, Any], base: dict[str, Any], where: str) -> dict[str, tuple]:
    known = set(names())
    axes: dict[str, tuple] = {}
    if "seeds" in raw and "seed" in raw:
        raise UserError(f"{where}: give axes.seeds or axes.seed, not both")
    for key, value in raw.items():
        name = "seed" if key == "seeds" else key
        if name not in known:
            raise ParameterError(f"{where}: unknown axis axes.{key}; an axis is a parameter "
                                 f"name (or seeds): {', '.join(names())}")
        if name in base:
            raise UserError(f"{where}: {name} is both in [base] and in [axes]; keep one")
        if name in OPTION_DEFAULTS:  # the analysis reads numeric axes only
            raise UserError(f"{where}: axes.{key}: a model option is set in [base] (one "
                            f"sweep store per reading), not swept as an axis")
        if key == "seeds" and isinstance(value, int) and not isinstance(value, bool):
            if value < 1:
                raise UserError(f"{where}: axes.seeds as a count must be >= 1, got {value}")
            value = list(range(value))
        if not isinstance(value, list):
            hint = " (or a count of seeds)" if key == "seeds" else ""
            raise UserError(f"{where}: axes.{key} must be a list of values{hint}, "
                            f"got {value!r}")
        if not value:
            raise UserError(f"{where}: axes.{key} is empty; an axis needs at least one value")
        for v in value:
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise ParameterError(f"{where}: axes.{key} holds {v!r}; axis values must be "
                                     f"numbers")
        # Floats are normalised like Params does (7 and 7.0 are one value).
        if not isinstance(getattr(Params(), name), int):
            value = [float(v) for v in value]
        if len(set(value)) != len(value):
            dup = sorted({v for v in value if value.count(v) > 1})
            raise UserError(f"{where}: axes.{key} repeats {dup}; each value once")
        axes[name] = tuple(value)
    return axes


def _parse_snapshots(raw: dict[str, Any], where: str) -> Schedule:
    modes = [k for k in raw if k in ("every", "log", "at")]
    unknown = [k for k in raw if k not in ("every", "log", "at")]
    if unknown:
        raise UserError(f"{where}: unknown key snapshots.{unknown[0]}; use one of every, log, "
                        f"at")
    if len(modes) > 1:
        raise UserError(f"{where}: give one of snapshots.every, .log, .at, not "
                        f"{' and '.join(modes)}")
    if not modes:
        return DEFAULT_SNAPSHOTS
    mode = modes[0]
    value = raw[mode]

    def is_int(v: Any) -> bool:
        return isinstance(v, int) and not isinstance(v, bool)

    if mode == "every":
        if not is_int(value) or value < 1:
            raise UserError(f"{where}: snapshots.every must be a positive integer, "
                            f"got {value!r}")
        return Every(value)
    if mode == "log":
        if not is_int(value) or value < 0:
            raise UserError(f"{where}: snapshots.log must be an integer >= 0 (0: none), "
                            f"got {value!r}")
        return LogSpaced(value)
    if not isinstance(value, list) or not all(is_int(v) and v >= 0 for v in value):
        raise UserError(f"{where}: snapshots.at must be a list of shakes (integers >= 0), "
                        f"got {value!r}")
    return AtShakes(tuple(value))


def _params(base: dict[str, Any], coords: dict[str, Any], source: Path | None) -> Params:
    try:
        return Params.from_dict({**base, **coords})
    except ParameterError as e:
        where = f"{source}: " if source is not None else ""
        label = f"run {format_coords(coords)}: " if coords else ""
        raise ParameterError(f"{where}{label}{e}") from None


def _first_params(spec: SweepSpec) -> Params:
    first = {k: v[0] for k, v in spec.axes.items()}
    return _params(spec.base, first, spec.source)


def _fmt(v: Any) -> str:
    if isinstance(v, float) and v.is_integer() and abs(v) < 1e15:
        return str(int(v))
    return repr(v) if isinstance(v, float) else str(v)


def format_coords(coords: dict[str, Any]) -> str:
    """``gamma=10_nbar=1_seed=2``: the readable part of a run id."""
    return "_".join(f"{k}={_fmt(v)}" for k, v in coords.items())


def params_hash(p: Params) -> str:
    """A short, stable hash of every parameter (floats by their exact repr)."""
    canon = json.dumps({k: (repr(v) if isinstance(v, float) else v)
                        for k, v in sorted(p.to_dict().items())}, separators=(",", ":"))
    return hashlib.sha256(canon.encode()).hexdigest()[:HASH_DIGITS]


def run_id(p: Params, coords: dict[str, Any]) -> str:
    """Stable, readable id of a run: its axis values plus a hash of all parameters.

    The hash makes two sweeps with different bases (or a float that prints the
    same but differs in the last bit) never share an id, so a store can only
    ever skip a run whose parameters are exactly the ones asked for.
    """
    label = format_coords(coords) if coords else "run"
    if len(label) > MAX_LABEL:  # file names stop at 255 bytes; the hash keeps ids unique
        label = label[:MAX_LABEL]
    return f"{label}-{params_hash(p)}"
