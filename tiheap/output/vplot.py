"""V.png: a run's V(k) on log-log axes with its stage fit drawn over it.

The fit is `tiheap.analysis.growth.fit_growth(k, V)` (what `analyze` reports
for a run directory): the early level up to the onset k0, the fast growth
V ~ k^z up to k1, then the slower crossover and the saturation from ks when
the fit has them, each break marked.
matplotlib is a base dependency; an environment without it (installed
with --no-deps, say) still runs: `write_run_plot` then draws nothing and
says so in one line. Drawn on a bare `Figure` (Agg), so no
pyplot state and no display are involved.
"""

from __future__ import annotations

import io
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .files import atomic_write

FILENAME = "V.png"
MISSING = ("tiheap: {name} not drawn: matplotlib is not installed "
           "(pip install 'tiheap[plots]')")


def have_matplotlib() -> bool:
    import importlib.util

    return importlib.util.find_spec("matplotlib") is not None


def draw_v(k: Sequence[float], V: Sequence[float], out: str | Path, title: str = "") -> Path:
    """Fit the stages of V(k), draw both and write the PNG `out` (all or
    nothing). Shakes k < 1 and non-positive V are left off the log axes
    (V(0), the initial layer, is the dotted line). Too few shakes to fit: the
    data alone, saying so. Raises ImportError without matplotlib."""
    from matplotlib.figure import Figure  # optional, and ~0.5 s to import

    from ..analysis.growth import fit_growth

    k = np.asarray(k, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    ok = (k >= 1) & np.isfinite(V) & (V > 0)
    fig = Figure(figsize=(6.0, 4.2), dpi=100, layout="constrained")
    ax = fig.add_subplot()
    ax.set_xscale("log")
    ax.set_yscale("log")
    if ok.any():
        ax.plot(k[ok], V[ok], "o", ms=3, color="C0", label="V(k)")
    first = np.flatnonzero((k == 0) & np.isfinite(V) & (V > 0))
    if first.size:
        ax.axhline(V[first[0]], color="0.55", lw=0.9, ls=":", label="V(0)")
    try:
        fit = fit_growth(k[ok], V[ok])
    except ValueError as e:
        fit = None
        ax.text(0.02, 0.97, f"no stage fit: {e}", transform=ax.transAxes, va="top",
                fontsize=8, color="C3")
    if fit is not None:
        kk = np.geomspace(k[ok].min(), k[ok].max(), 400)
        if fit.grew:
            label = f"stage fit: k0 = {fit.k0:.3g}, z = {fit.z:.3g}"
            if fit.k1 is not None and fit.k1 != fit.ks:
                label += f", k1 = {fit.k1:.3g}"
            if fit.ks is not None:
                label += f", ks = {fit.ks:.3g}"
        else:
            label = "stage fit: no growth"
        ax.plot(kk, fit.predict(kk), "-", color="C3", lw=1.6, label=label)
        k1 = fit.k1 if fit.k1 != fit.ks else None
        for kx, name in ((fit.k0, "k0"), (k1, "k1"), (fit.ks, "ks")):
            if kx is not None:
                ax.axvline(kx, color="C3", lw=0.8, ls="--")
                ax.annotate(name, (kx, 1.0), xycoords=("data", "axes fraction"),
                            xytext=(3, -12), textcoords="offset points", color="C3",
                            fontsize=8)
    ax.set_xlabel("shake k")
    ax.set_ylabel("V = l³ (lattice units)")
    if title:
        ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.25)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="lower right")
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(out, buf.getvalue())


def _title(p: Any) -> str:
    return (f"L = {p.L}, gamma = {p.gamma:g}, nbar = {p.nbar:g}, delta = {p.delta:g}, "
            f"seed = {p.seed}")


def write_run_plot(out_dir: str | Path, records: Sequence[Any], params: Any = None,
                   quiet: bool = False) -> Path | None:
    """`out_dir`/V.png of a run's records (ShakeRecords, k = 0..K); None, with
    one line on stderr (unless `quiet`), when matplotlib is not installed."""
    path = Path(out_dir) / FILENAME
    if not have_matplotlib():
        if not quiet:
            print(MISSING.format(name=FILENAME), file=sys.stderr)
        return None
    return draw_v([r.k for r in records], [r.V for r in records], path,
                  _title(params) if params is not None else "")


def run_dir_series(run_dir: str | Path) -> Path:
    """The series.csv of a run directory; a `UserError` for anything else."""
    from ..errors import UserError

    series = Path(run_dir) / "series.csv"
    if not series.is_file():
        raise UserError(f"--plot draws V.png of a run directory; {run_dir} has no series.csv")
    return series


def plot_run_dir(run_dir: str | Path) -> Path | None:
    """Draw `run_dir`/V.png from its series.csv (and params.toml for the
    title), as `analyze RUN_DIR --plot` does; None when matplotlib is missing."""
    from ..records import read_series

    run_dir = Path(run_dir)
    _, rows = read_series(run_dir_series(run_dir))
    title = ""
    if (run_dir / "params.toml").is_file():
        try:
            from ..params import Params, load_config

            title = _title(Params.from_dict(load_config(run_dir / "params.toml")[0]))
        except Exception:  # noqa: BLE001 - a title is not worth failing the plot
            title = run_dir.name
    if not have_matplotlib():
        print(MISSING.format(name=FILENAME), file=sys.stderr)
        return None
    return draw_v([r["k"] for r in rows], [r["V"] for r in rows], run_dir / FILENAME, title)
