"""V.png (tiheap.output.vplot): every run directory gets V(k) with its stage
fit; `analyze RUN_DIR --plot` draws it; without matplotlib, one line."""

from __future__ import annotations

from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from tiheap import cli
from tiheap.job import RunOptions, run_job
from tiheap.output import vplot
from tiheap.params import Params

pytest.importorskip("matplotlib")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_png(path: Path) -> np.ndarray:
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = iio.imread(path)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
    assert img.std() > 5  # not blank
    return img


def test_draw_v_with_and_without_a_fit(tmp_path: Path) -> None:
    k = np.arange(0, 101)
    V = 5.0 * np.clip(np.maximum(k, 1) / 10.0, 1.0, 4.0) ** 0.5
    _is_png(vplot.draw_v(k, V, tmp_path / "a" / "V.png", "grew and saturated"))
    # Too few shakes to fit: the points alone, still a picture, nothing raised.
    _is_png(vplot.draw_v(k[:3], V[:3], tmp_path / "V3.png"))
    assert not list(tmp_path.rglob(".*.tmp"))  # written all or nothing


def test_single_run_writes_v_png_and_analyze_draws_it(tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    res = run_job(Params(L=8, gamma=10.0, shakes=6),
                  RunOptions(out=out, movie="none", quiet=True, progress=False))
    assert res.outputs["V plot"] == out / "V.png"
    first = _is_png(out / "V.png")
    assert "V plot: V.png" in res.summary()
    (out / "V.png").unlink()
    assert cli.main(["analyze", str(out), "--plot", "--boot", "0"]) == 0
    assert f"plot in {out / 'V.png'}" in capsys.readouterr().out
    np.testing.assert_array_equal(_is_png(out / "V.png"), first)  # the same picture


def test_plot_needs_a_run_directory(tmp_path: Path, capsys) -> None:
    assert cli.main(["analyze", str(tmp_path), "--plot"]) == 2
    err = capsys.readouterr().err
    assert "has no series.csv" in err and err.count("\n") == 1


def test_without_matplotlib_one_line(tmp_path: Path, monkeypatch, capsys) -> None:
    monkeypatch.setattr(vplot, "have_matplotlib", lambda: False)
    recs = [type("R", (), {"k": k, "V": 1.0 + k})() for k in range(5)]
    assert vplot.write_run_plot(tmp_path, recs) is None
    assert capsys.readouterr().err == (
        "tiheap: V.png not drawn: matplotlib is not installed (pip install 'tiheap[plots]')\n")
    assert vplot.write_run_plot(tmp_path, recs, quiet=True) is None
    assert capsys.readouterr().err == ""
    assert not (tmp_path / "V.png").exists()
