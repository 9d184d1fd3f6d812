"""Issue 19, part A, the command line: every flag of a resume is applied or
refused in one line, a user's mistake in a resumed run is one line and exit
code 2 (never a traceback), and a read failure is reported as one."""

from __future__ import annotations

import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
from conftest import cli_run, tiheap_cli

RUN = ["--L", "8", "--shakes", "4", "--gamma", "7", "--seed", "3", "--checkpoint-every", "2",
       "--movie", "none", "--quiet"]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    """A finished L = 8 run of 4 shakes with checkpoints at 2 and 4."""
    return cli_run(tmp_path_factory, "hardening", *RUN)


@pytest.fixture
def run_dir(finished_run, tmp_path) -> Path:
    """A copy of `finished_run` that a test may change."""
    return Path(shutil.copytree(finished_run, tmp_path / "run"))


def one_line_error(r: subprocess.CompletedProcess) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("tiheap: error: "), r.stderr
    assert "Traceback" not in r.stderr
    return lines[0]


def snapshot(d: Path) -> dict[str, bytes]:
    return {str(p.relative_to(d)): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


# ---- item 1: flags on resume are applied or refused ------------------------------


@pytest.mark.parametrize("flags,name", [
    (["--gamma", "5", "--shakes", "6"], "gamma"),  # the example
    (["--seed", "4"], "seed"),
    (["--hop-rounding", "nearest"], "hop_rounding"),
    (["--grain-diameter", "2"], "xi"),
    (["--frame-every", "3"], "frame_every"),
    (["--movie", "gif"], "movie"),
], ids=["gamma", "seed", "model-option", "grain-diameter", "frame-every", "movie"])
def test_resume_refuses_a_flag_that_would_change_the_run(run_dir, flags, name):
    before = snapshot(run_dir)
    line = one_line_error(tiheap_cli("run", "--resume", str(run_dir), *flags))
    assert name in line and "resume" in line, line
    assert snapshot(run_dir) == before  # refused before anything was touched


def test_resume_refuses_a_config_and_an_out_that_differ(run_dir, tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("gamma = 9.5\nL = 8\n")  # L agrees, gamma does not
    line = one_line_error(tiheap_cli("run", "--resume", str(run_dir), "--config", str(cfg)))
    assert "gamma" in line and "9.5" in line and " L " not in line, line
    line = one_line_error(tiheap_cli("run", "--resume", str(run_dir),
                                 "--out", str(tmp_path / "elsewhere")))
    assert "out" in line, line
    assert not (tmp_path / "elsewhere").exists()


def test_resume_applies_and_records_the_flags_that_can_change(run_dir):
    """shakes, threads, checkpoint interval and quiet are applied; flags that
    repeat the run's own values (gamma, L, its own params.toml) are accepted."""
    r = tiheap_cli("run", "--resume", str(run_dir), "--shakes", "6", "--threads", "1",
               "--checkpoint-every", "3", "--quiet", "--gamma", "7", "--L", "8",
               "--config", str(run_dir / "params.toml"))
    assert r.returncode == 0, r.stderr
    assert r.stdout == "", r.stdout  # quiet: no "running on", no summary
    p = tomllib.loads((run_dir / "params.toml").read_text())
    assert p["shakes"] == 6 and p["gamma"] == 7.0
    assert p["run"]["threads_used"] == 1 and p["run"]["checkpoint_every"] == 3
    assert p["run"]["resumed_from"] == 4
    ks = [ln.split(",")[0] for ln in (run_dir / "series.csv").read_text().splitlines()[1:]]
    assert ks == [str(k) for k in range(7)]
    assert (run_dir / "checkpoints" / "ckpt-0000006.npz").is_file()  # every 3: at 6


# ---- item 4: a user's mistake is one line, a read failure is one -----------------


def _set_cell(path: Path, line: int, column: str, value: str) -> None:
    lines = path.read_text().splitlines(keepends=True)
    header = lines[0].strip().split(",")
    cells = lines[line].rstrip("\n").split(",")
    cells[header.index(column)] = value
    lines[line] = ",".join(cells) + "\n"
    path.write_text("".join(lines))


def test_resume_with_a_series_of_another_mass_is_one_line(run_dir):
    """The checkpoint's density and the series' initial layer disagree
    (simulation.restore): a user error, not a ValueError traceback."""
    _set_cell(run_dir / "series.csv", 1, "mass", "12345.5")
    line = one_line_error(tiheap_cli("resume", str(run_dir), "--shakes", "6"))
    assert "mass" in line, line


@pytest.mark.parametrize("name,column", [("series.csv", "hops"), ("series.csv", "k"),
                                         ("timing.csv", "k")])
def test_resume_with_a_damaged_row_names_the_file_and_line(run_dir, name, column):
    before = snapshot(run_dir)
    _set_cell(run_dir / name, 3, column, "x7")  # lines[3]: line 4, the row of shake 2
    damaged = snapshot(run_dir)
    line = one_line_error(tiheap_cli("resume", str(run_dir), "--shakes", "6"))
    assert f"{name} line 4: {column} is 'x7'" in line, line
    assert snapshot(run_dir) == damaged != before  # refused before anything was written


def test_a_read_failure_is_not_called_a_write_failure(run_dir):
    """series.csv that cannot be read (a directory in its place: fails as
    root too) is reported as a read failure."""
    (run_dir / "series.csv").unlink()
    (run_dir / "series.csv").mkdir()
    line = one_line_error(tiheap_cli("resume", str(run_dir), "--shakes", "6"))
    assert "cannot read" in line and "series.csv" in line and "write" not in line, line
