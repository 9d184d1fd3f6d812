"""The worked examples of the documentation (docs/examples/*.py, included
into their pages) run as a user runs them, at their own small sizes, so the
pages cannot rot."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "docs" / "examples"


def _run(name: str, out: Path) -> str:
    env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON", MPLBACKEND="Agg")
    r = subprocess.run([sys.executable, str(EXAMPLES / name), str(out)], capture_output=True,
                       text=True, timeout=600, env=env, cwd=out.parent)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    return r.stdout


def test_ensemble_example(tmp_path):
    """A Batch of 4 seeds, the same runs in a sweep read back with open_sweep
    (the script asserts they are the same bits), and the plot."""
    out = tmp_path / "ensemble"
    text = _run("ensemble.py", out)
    assert "Batch: ln V(20) per seed:" in text and "gamma" in text
    assert (out / "ensemble.zarr" / "zarr.json").is_file()
    png = out / "ensemble.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_observer_example(tmp_path):
    """The observer's column is in the records and series.csv, missing between
    its shakes (the script asserts it and that the other columns are unchanged)."""
    out = tmp_path / "observer"
    text = _run("observer.py", out)
    header = (out / "series.csv").read_text().splitlines()[0].split(",")
    assert header[-1] == "largest_heap" and "None" in text


@pytest.mark.parametrize("page", ["ensemble.md", "observer.md"])
def test_each_example_page_includes_its_script(page):
    """What a page shows is the script that runs here (a snippet include)."""
    text = (EXAMPLES / page).read_text()
    assert f'--8<-- "docs/examples/{page[:-3]}.py"' in text
