"""The single description of a run: model parameters, their units and defaults.

Units (see docs/model.md): lateral lengths in lattice spacings a (one grain
diameter); velocities in U0 (a typical take-off speed); times in U0/g, so
g = U0 = 1 in code units. Heights h are in U0^2/g.

`Params` is frozen and validated once, on construction; everything that
runs takes a `Params` and trusts it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import sys
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from .errors import ParameterError

#: Largest lattice side whose L x L field Taichi can index (32-bit indices).
L_MAX = 46340

#: Physical hop-range scale: xi = 75 sqrt(3) U0^2 / (2 g) with U0 = 3 cm/s,
#: g = 981 cm/s^2, in millimetres. Divided by the grain diameter (mm) it gives
#: xi in lattice units.
XI_PHYSICAL_MM = 75.0 * math.sqrt(3.0) * 3.0**2 / (2.0 * 981.0) * 10.0

#: One grain is held as this many integer mass quanta (fixed point), so that
#: hops and avalanche fluxes conserve mass exactly and add up in any order.
QUANTA_PER_GRAIN = 1 << 16

#: Largest density a site may reach before the i32 quanta would overflow.
N_SITE_MAX = (2**31 - 1) / QUANTA_PER_GRAIN


def dt_limit(xi: float) -> float:
    """Largest valid RK4 step: a tenth of the shortest flight that still moves
    mass, 2 u_min / g with xi u_min^2 = 1."""
    return 0.1 * 2.0 / math.sqrt(xi)


def default_dt(xi: float) -> float:
    """The default dt (0.04), or below it, rounded down to two significant
    digits, the largest step that resolves the shortest flights at this xi
    (grains smaller than 0.24 mm)."""
    dt = Params.dt
    if not (math.isfinite(xi) and 0 < xi < 1e300):
        return dt  # not an xi validation accepts: leave the refusal to it
    limit = dt_limit(xi)
    if dt <= limit or limit <= 0:
        return dt
    digits = 1 - math.floor(math.log10(limit))
    return math.floor(limit * 10**digits) / 10**digits


#: Model options: discrete readings that MODEL.md leaves open (docs/model.md,
#: "Model options"), with today's reading as the default. At its default an
#: option is left out of `Params.to_dict`, so a default run's params.toml,
#: checkpoints, sweep store and run-id hash are those of tiheap before the
#: options existed (stores written then stay resumable); a non-default value
#: is written and hashed like any parameter.
OPTION_DEFAULTS: dict[str, Any] = {"hop_rounding": "truncate", "launch_hops": True}
#: How a hop's displacement (R cos phi, R sin phi) becomes a lattice offset.
HOP_ROUNDINGS = ("truncate", "nearest")


def xi_from_grain_diameter(d_mm: float) -> float:
    """Hop-range scale in lattice units for grains of diameter `d_mm` (mm)."""
    if isinstance(d_mm, bool) or not (isinstance(d_mm, int | float) and math.isfinite(d_mm)
                                      and d_mm > 0):
        raise ParameterError(f"grain diameter must be a positive number of mm, got {d_mm!r}")
    return XI_PHYSICAL_MM / float(d_mm)


# name -> (unit, one-line meaning); also the CLI help text.
DOCS: dict[str, tuple[str, str]] = {
    "L": ("sites", "lattice side (periodic L x L)"),
    "nbar": ("grains", "mean thickness of the initial layer"),
    "delta": ("1", "initial noise: n uniform in [nbar(1-delta), nbar(1+delta)]"),
    "gamma": ("U0", "shaking intensity: impact speed on the plate"),
    "n0sq": ("grains^2", "restitution alpha(n) = n0sq / (n^2 + n1sq): numerator"),
    "n1sq": ("grains^2", "restitution alpha(n) = n0sq / (n^2 + n1sq): width"),
    "xi": ("a", "hop-range scale: Rmax = xi (u/U0)^2"),
    "nu": ("a^2 g/U0", "lateral velocity coupling"),
    "eta": ("1", "avalanche rate (convergence speed of relaxation only)"),
    "theta_c": ("rad", "angle of repose; tan(theta_c) = 1/sqrt(beta)"),
    "cutoff": ("1", "avalanche stops when every face slope <= tan(theta_c)(1+cutoff)"),
    "shakes": ("shakes", "number of shake cycles K"),
    "seed": ("1", "random seed (every random number derives from it)"),
    "dt": ("U0/g", "RK4 flight time step"),
    "avalanche_dt": ("1/eta", "avalanche step scale: every sweep's pseudo-time step is "
                     "proportional to it (about it near repose, less on steep faces)"),
    "max_sweeps": ("sweeps", "give up (error) if an avalanche needs more sweeps"),
    "max_flight_time": ("U0/g", "give up (error) if a flight phase lasts longer"),
    "hop_rounding": ("-", "hop offset from (R cos phi, R sin phi): \"truncate\" toward zero "
                     "in each component, or \"nearest\" site"),
    "launch_hops": ("-", "whether the launch (first rebound, at alpha(n) gamma) redistributes "
                    "grains; false: it only sets u = alpha(n) gamma, h = 0"),
}


@dataclass(frozen=True)
class Params:
    """Every number that decides a run's physics. Defaults are docs/model.md's."""

    L: int = 128
    nbar: float = 1.0
    delta: float = 0.1
    gamma: float = 7.0
    n0sq: float = 1.0 / 3.0
    n1sq: float = 2.0 / 3.0
    xi: float = 5.959
    nu: float = 1.0
    eta: float = 1.0
    theta_c: float = math.pi / 6.0
    cutoff: float = 0.01
    shakes: int = 50
    seed: int = 0
    # Numerical parameters (docs/model.md, "Numerical method").
    dt: float = 0.04  # chosen by scripts/step_convergence.py (docs/model.md)
    avalanche_dt: float = 0.05  # converged: scripts/step_convergence.py (docs/model.md)
    max_sweeps: int = 1_000_000
    max_flight_time: float = 1.0e4
    # Model options: readings MODEL.md leaves open (OPTION_DEFAULTS; docs/model.md).
    hop_rounding: str = "truncate"  # or "nearest"
    launch_hops: bool = True

    def __post_init__(self) -> None:
        _validate(self)

    # ---- derived numbers -------------------------------------------------
    @property
    def beta(self) -> float:
        """beta = 1 / tan^2(theta_c)."""
        return 1.0 / math.tan(self.theta_c) ** 2

    @property
    def slope_c(self) -> float:
        """Critical slope tan(theta_c) = 1/sqrt(beta)."""
        return math.tan(self.theta_c)

    @property
    def slope_stop(self) -> float:
        """Avalanche stops once every face slope is at most this."""
        return math.tan(self.theta_c) * (1.0 + self.cutoff)

    def alpha(self, n: float) -> float:
        """Restitution coefficient alpha(n) = n0sq / (n^2 + n1sq)."""
        return self.n0sq / (n * n + self.n1sq)

    def gamma_0(self, nbar: float | None = None) -> float:
        """Mean-field depinning threshold of a uniform layer of thickness nbar."""
        nb = self.nbar if nbar is None else nbar
        return math.sqrt(1.0 / self.xi) * (nb * nb + self.n1sq) / self.n0sq

    @property
    def rmax_launch_max(self) -> float:
        """Largest hop range any launch can produce (at n -> 0)."""
        a = self.gamma * self.n0sq / self.n1sq
        return self.xi * a * a  # a * a overflows to inf (then refused), ** 2 would raise

    # ---- (de)serialisation ---------------------------------------------
    def replace(self, **changes: Any) -> Params:
        """A copy with some parameters changed (validated again)."""
        unknown = set(changes) - set(names())
        if unknown:
            raise ParameterError(_unknown_message(unknown))
        return dataclasses.replace(self, **changes)

    def to_dict(self, full: bool = False) -> dict[str, Any]:
        """Every parameter by name, except the model options at their defaults
        (OPTION_DEFAULTS) unless `full`: this is what params.toml, checkpoints,
        sweep stores and the run-id hash hold, so they read as before the
        options existed. `from_dict` of either form gives the same Params."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if full or f.name not in OPTION_DEFAULTS
                or getattr(self, f.name) != OPTION_DEFAULTS[f.name]}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Params:
        unknown = set(data) - set(names())
        if unknown:
            raise ParameterError(_unknown_message(unknown))
        return cls(**data)

    @classmethod
    def from_toml(cls, path: str | Path) -> Params:
        """Load the model parameters of a config file (run options ignored)."""
        model, _run = load_config(path)
        return cls.from_dict(model)


def names() -> list[str]:
    return [f.name for f in fields(Params)]


_INT_FIELDS = {"L", "shakes", "seed", "max_sweeps"}


def _unknown_message(unknown: set[str]) -> str:
    return (
        f"unknown parameter(s) {', '.join(sorted(_show(u) for u in unknown))}; "
        f"known: {', '.join(names())}"
    )


def _show(v: Any) -> str:
    """A value for a one-line message: repr folded to one line, at most 80 chars."""
    text = " ".join(repr(v).split())
    return text if len(text) <= 80 else text[:77] + "..."


def _normalise(name: str, value: Any) -> int | float:
    """The value as a plain int or float, or a one-line ParameterError.

    Floats given as ints (gamma = 7 in TOML) or as NumPy scalars become plain
    floats, so outputs and comparisons do not depend on how they were written.
    """
    if isinstance(value, bool):
        raise ParameterError(f"{name} must be a number, got a boolean ({value})")
    if name in _INT_FIELDS:
        if not isinstance(value, numbers.Integral):
            raise ParameterError(f"{name} must be an integer, got {_show(value)}")
        return int(value)
    if not isinstance(value, numbers.Real):
        raise ParameterError(f"{name} must be a number, got {_show(value)}")
    try:
        x = float(value)
    except (OverflowError, ValueError, TypeError):
        raise ParameterError(f"{name} is too large to be a number, got {_show(value)}") from None
    if not math.isfinite(x):
        raise ParameterError(f"{name} must be finite, got {_show(value)}")
    if x != 0.0 and abs(x) < sys.float_info.min:
        raise ParameterError(f"{name} = {x!r} is subnormal (too close to 0 to be kept exactly)")
    return x


def _option(name: str, value: Any) -> str | bool:
    """A model option's value, normalised, or a one-line ParameterError."""
    if name == "hop_rounding":
        v = value.strip().lower() if isinstance(value, str) else None
        if v not in HOP_ROUNDINGS:
            raise ParameterError(
                f"hop_rounding (how a hop's displacement (R cos phi, R sin phi) becomes a "
                f"lattice offset) must be \"truncate\" (toward zero in each component, "
                f"MODEL.md's reading) or \"nearest\" (the nearest lattice site), got "
                f"{_show(value)}")
        return v
    if getattr(value, "shape", None) == () and getattr(getattr(value, "dtype", None), "kind",
                                                      None) == "b":
        value = bool(value)  # a NumPy bool scalar, as numbers accept NumPy scalars
    if not isinstance(value, bool):
        raise ParameterError(
            f"launch_hops (whether the launch, the first rebound at speed alpha(n) gamma, "
            f"redistributes grains) must be true or false, got {_show(value)}")
    return value


def _validate(p: Params) -> None:
    for f in fields(p):
        v = getattr(p, f.name)
        v = _option(f.name, v) if f.name in OPTION_DEFAULTS else _normalise(f.name, v)
        object.__setattr__(p, f.name, v)

    def need(cond: bool, msg: str) -> None:
        if not cond:
            raise ParameterError(msg)

    need(4 <= p.L <= L_MAX, f"L must be between 4 and {L_MAX} (Taichi's 32-bit field "
         f"index limit for an L x L field), got {p.L}")
    need(p.gamma > 0, f"gamma (impact speed in units of U0) must be > 0, got {p.gamma}")
    need(p.nbar > 0, f"nbar (mean layer thickness in grains) must be > 0, got {p.nbar}")
    need(0 <= p.delta < 1, f"delta (relative initial noise) must be in [0, 1), got {p.delta}")
    need(p.n0sq > 0, f"n0sq must be > 0, got {p.n0sq}")
    need(p.n1sq > 0, f"n1sq must be > 0 (alpha(0) = n0sq/n1sq), got {p.n1sq}")
    need(p.n0sq < p.n1sq, f"n0sq must be < n1sq so that restitution alpha(n) < 1 "
         f"(energy is lost at every bounce), got n0sq={p.n0sq}, n1sq={p.n1sq}")
    need(p.xi > 0, f"xi (hop-range scale, lattice units) must be > 0, got {p.xi}")
    need(p.nu >= 0, f"nu (lateral coupling) must be >= 0, got {p.nu}")
    need(p.eta > 0, f"eta (avalanche rate) must be > 0, got {p.eta}")
    need(1e-3 <= p.theta_c <= math.pi / 2 - 1e-3, f"theta_c (angle of repose, radians) must "
         f"be in [0.001, pi/2 - 0.001], got {p.theta_c}")
    need(p.cutoff >= 1e-3, f"cutoff must be >= 0.001 (finer cutoffs fall below the "
         f"mass quantum of the fixed-point density), got {p.cutoff}")
    need(p.cutoff <= 1.0, f"cutoff must be <= 1, got {p.cutoff}")
    need(p.shakes >= 0, f"shakes must be >= 0, got {p.shakes}")
    need(0 <= p.seed < 2**32, f"seed must be in [0, 2^32), got {p.seed}")
    need(p.dt > 0, f"dt (flight time step, units U0/g) must be > 0, got {p.dt}")
    # RK4 is stable for the lattice Laplacian (eigenvalues down to -8 nu) when
    # 8 nu dt < 2.78; keep a margin.
    need(p.nu * p.dt <= 0.3, f"nu*dt must be <= 0.3 for a stable RK4 flight step, got "
         f"nu*dt = {p.nu * p.dt:g}; lower dt")
    # Landing is found inside a step; a step must be short against the
    # shortest flight that still moves mass, 2 u_min/g with xi u_min^2 = 1.
    need(p.dt <= dt_limit(p.xi), f"dt must be <= {dt_limit(p.xi):.4g} "
         f"(a tenth of the shortest flight that moves mass, 2/sqrt(xi)), got {p.dt}; "
         f"pass a smaller dt (the default 0.04 needs xi <= 25, grains of 0.24 mm or more; "
         f"`tiheap run` picks one itself when dt is not given)")
    need(0 < p.avalanche_dt * p.eta <= 0.125, f"eta*avalanche_dt must be in (0, 0.125] for "
         f"a stable avalanche sweep, got {p.eta * p.avalanche_dt:g}")
    need(p.max_sweeps >= 1, f"max_sweeps must be >= 1, got {p.max_sweeps}")
    need(p.max_flight_time > 0, f"max_flight_time must be > 0, got {p.max_flight_time}")
    need(p.max_flight_time / p.dt <= 1e9, f"max_flight_time/dt must be <= 1e9 steps, got "
         f"{p.max_flight_time / p.dt:.3g}")
    need(p.rmax_launch_max < 1e8, f"the hop range xi (alpha gamma)^2 reaches "
         f"{p.rmax_launch_max:.3g} lattice sites; it must stay below 1e8 (gamma too large)")
    need(p.nbar * (1 + p.delta) < 0.5 * N_SITE_MAX, f"nbar is too large for the fixed-point "
         f"density (a site holds at most {N_SITE_MAX:.0f} grains)")


# ---- config files ---------------------------------------------------------

#: Run options a config file may set in a [run] table (or at top level).
RUN_OPTIONS = ("arch", "threads", "out", "frame_every", "movie", "quiet", "checkpoint_every")
#: Provenance keys that tiheap writes into params.toml; ignored on load.
PROVENANCE = ("tiheap_version", "git_revision", "arch_used", "threads_used", "created",
              "resumed_from", "observe_every", "device", "device_type", "checkpoint_arch")


def load_config(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read a TOML config into (model parameters, run options), unvalidated.

    Model parameters are top-level keys; run options may sit at top level or
    in a [run] table, which is also where tiheap writes its provenance, so an
    output's params.toml is itself a valid config.
    """
    path = Path(path)
    data = read_toml(path, "config file")
    return split_config(data, source=str(path))


#: Largest TOML file read (config or sweep file).
MAX_TOML_BYTES = 1 << 20


def read_toml(path: str | Path, what: str = "file") -> dict[str, Any]:
    """Parse a TOML file; every way it can fail is a one-line ParameterError
    that names `what` it is (e.g. "config file", "sweep file")."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            # A config is a few kB; never read a device or a huge file to its end.
            raw = f.read(MAX_TOML_BYTES + 1)
    except FileNotFoundError:
        raise ParameterError(f"{what} {path} does not exist") from None
    except IsADirectoryError:
        raise ParameterError(f"{what} {path} is a directory") from None
    except OSError as e:
        raise ParameterError(f"cannot read {what} {path}: {e.strerror}") from None
    if len(raw) > MAX_TOML_BYTES:
        raise ParameterError(f"{what} {path} is larger than {MAX_TOML_BYTES // 1024} KiB; "
                             f"is it really a TOML file?")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ParameterError(f"{what} {path} is not UTF-8 text") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ParameterError(f"{what} {path} is not valid TOML: {e}") from None
    except RecursionError:
        raise ParameterError(f"{what} {path} is not valid TOML: nested too deeply") from None


def split_config(data: dict[str, Any], source: str = "config") -> tuple[dict, dict]:
    model: dict[str, Any] = {}
    run: dict[str, Any] = {}
    known = set(names())
    for key, value in data.items():
        if key == "run" and isinstance(value, dict):
            for rk, rv in value.items():
                if rk in RUN_OPTIONS:
                    run[rk] = rv
                elif rk not in PROVENANCE:
                    name = rk if rk.isprintable() else _show(rk)
                    raise ParameterError(f"{source}: unknown key run.{name}; known run options: "
                                         f"{', '.join(RUN_OPTIONS)}")
        elif key in known:
            model[key] = value
        elif key in RUN_OPTIONS:
            run[key] = value
        else:
            raise ParameterError(f"{source}: unknown key {_show(key)}; known: "
                                 f"{', '.join(names() + list(RUN_OPTIONS))}")
    return model, run


def to_toml(p: Params, run: dict[str, Any] | None = None) -> str:
    """TOML text for the parameters (and an optional [run] table)."""
    lines = ["# tiheap run parameters (units: lengths a, velocities U0, times U0/g)"]
    for key, value in p.to_dict().items():
        unit, meaning = DOCS[key]
        lines.append(f"{key} = {_toml_value(value)}  # [{unit}] {meaning}")
    if run:
        lines.append("")
        lines.append("[run]")
        for key, value in run.items():
            if value is not None:
                lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)  # repr round-trips a float exactly
    out = []
    for ch in str(v):
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")  # control characters are not allowed raw
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'
