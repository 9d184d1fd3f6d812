"""Checkpoints: bit-identical restart after SIGKILL, refusals, guards, soak."""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import cli_run, tiheap_cli

from tiheap.callbacks import Callback
from tiheap.errors import SimulationGuardError
from tiheap.params import Params
from tiheap.simulation import Simulation, observe_replicas

ROOT = Path(__file__).resolve().parents[1]
RUN = ["--L", "24", "--shakes", "40", "--gamma", "9", "--seed", "5", "--movie", "none",
       "--quiet"]


def tiheap_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "tiheap", *args]


def env() -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT))


run = tiheap_cli  # python -m tiheap ARGS in a fresh process (conftest)


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Path:
    return cli_run(tmp_path_factory, "ref", *RUN)


def current_k(out: Path) -> int:
    try:
        return json.loads((out / "checkpoints" / "CURRENT.json").read_text())["k"]
    except (OSError, ValueError):
        return -1


def assert_same_run(a: Path, b: Path) -> None:
    assert (a / "series.csv").read_bytes() == (b / "series.csv").read_bytes()
    fa, fb = np.load(a / "final.npz"), np.load(b / "final.npz")
    assert np.array_equal(fa["nq"], fb["nq"])
    assert int(fa["k"]) == int(fb["k"])
    snaps = sorted(p.name for p in (a / "snapshots").glob("*.npy"))
    assert snaps == sorted(p.name for p in (b / "snapshots").glob("*.npy"))
    for name in snaps:
        assert np.array_equal(np.load(a / "snapshots" / name), np.load(b / "snapshots" / name))
    ta = [ln.split(",")[0] for ln in (a / "timing.csv").read_text().splitlines()]
    assert ta == ["k", *map(str, range(41))], "timing rows duplicated or missing"


# A second kill at another moment: slow (-m slow), to keep the default suite in budget.
@pytest.mark.parametrize("trial", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_sigkill_and_resume_is_bit_identical(tmp_path, reference_run, trial):
    # A random moment mid-run; on a loaded machine the rest of the run can
    # finish within that moment, so a try that comes too late is made again
    # with a shorter wait (never skipped: one try must kill the run mid-way).
    rng = random.Random(trial)
    for attempt in range(4):
        out = tmp_path / f"run{attempt}"
        proc = subprocess.Popen(tiheap_cmd(*RUN, "--checkpoint-every", "2", "--out", str(out)),
                                env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        deadline = time.time() + 120
        while current_k(out) < 4 and proc.poll() is None and time.time() < deadline:
            time.sleep(0.02)
        assert proc.poll() is None, "run finished before it could be killed; make it longer"
        time.sleep(rng.uniform(0.0, 0.3) / 4**attempt)
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        k_killed = current_k(out)
        if k_killed < 40:
            break
    assert 4 <= k_killed < 40
    r = run("resume", str(out), "--threads", "1")
    assert r.returncode == 0, r.stderr
    assert_same_run(out, reference_run)


def test_resume_extends_a_finished_run(tmp_path, reference_run):
    out = tmp_path / "run"
    r = run(*[a if a != "40" else "25" for a in RUN], "--checkpoint-every", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    r = run("resume", str(out), "--shakes", "40")
    assert r.returncode == 0, r.stderr
    assert np.array_equal(np.load(out / "final.npz")["nq"],
                          np.load(reference_run / "final.npz")["nq"])
    assert (out / "series.csv").read_bytes() == (reference_run / "series.csv").read_bytes()


@pytest.fixture
def checkpointed(tmp_path) -> Path:
    out = tmp_path / "run"
    r = run("--L", "16", "--shakes", "4", "--checkpoint-every", "2", "--movie", "none",
            "--quiet", "--out", str(out))
    assert r.returncode == 0, r.stderr
    return out


def current_file(out: Path) -> Path:
    return out / "checkpoints" / json.loads((out / "checkpoints" / "CURRENT.json")
                                            .read_text())["file"]


def test_corrupt_checkpoint_is_refused_and_the_previous_one_still_works(checkpointed):
    path = current_file(checkpointed)
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))
    r = run("resume", str(checkpointed))
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip()
    assert len(line.splitlines()) == 1 and "Traceback" not in line
    assert "corrupt" in line and "older one exists" in line
    older = line.rsplit("--checkpoint ", 1)[1].strip()
    r = run("resume", str(checkpointed), "--checkpoint", older, "--quiet")
    assert r.returncode == 0, r.stderr


def test_truncated_checkpoint_is_refused(checkpointed):
    path = current_file(checkpointed)
    path.write_bytes(path.read_bytes()[:100])
    r = run("resume", str(checkpointed))
    assert r.returncode == 2 and "truncated or corrupt" in r.stderr, r.stderr


def test_checkpoint_of_another_run_is_refused(checkpointed, tmp_path):
    other = tmp_path / "other"
    r = run("--L", "16", "--shakes", "4", "--gamma", "8", "--checkpoint-every", "2",
            "--movie", "none", "--quiet", "--out", str(other))
    assert r.returncode == 0, r.stderr
    r = run("resume", str(checkpointed), "--checkpoint", str(current_file(other)))
    assert r.returncode == 2 and "another run" in r.stderr and "gamma" in r.stderr


def test_resume_without_checkpoint_or_run_dir(tmp_path):
    r = run("resume", str(tmp_path))
    assert r.returncode == 2 and "not a tiheap run directory" in r.stderr
    out = tmp_path / "run"
    assert run("--L", "8", "--shakes", "1", "--movie", "none", "--quiet",
               "--out", str(out)).returncode == 0
    r = run("resume", str(out))
    assert r.returncode == 2 and "--checkpoint-every" in r.stderr


class _Poison(Callback):
    """Add one mass quantum at site (3, 4) after shake 2 (a bug's signature)."""

    def __call__(self, sim, record):
        if record.k == 2:
            nq = sim.quanta()
            nq[3, 4] += 1
            sim.state.set_nq(nq)


def test_guard_stops_the_run_and_keeps_the_last_good_state():
    sim = Simulation(Params(L=16, shakes=6), callbacks=[_Poison()])
    with pytest.raises(SimulationGuardError, match=r"shake 3: total mass changed by 1 quanta"):
        sim.run()
    k, nq = sim.last_good_state()
    assert k == 2 and nq.shape == (16, 16)
    sim.close()


def test_guard_names_the_site_of_a_nan():
    with Simulation(Params(L=16, shakes=1)) as sim:
        sim.shake()
        sim.state.h[0, 3, 4] = float("nan")
        with pytest.raises(SimulationGuardError, match=r"site \(3, 4\)"):
            observe_replicas(sim.state, 1, np.array([sim.mass0]), None, 0.0)


@pytest.mark.slow
def test_soak_ten_thousand_shakes(tmp_path):
    """10^4 shakes at L = 64: exact mass every shake, no guard trips (~20 min)."""
    out = tmp_path / "soak"
    r = run("--L", "64", "--shakes", "10000", "--gamma", "10", "--movie", "none",
            "--frame-every", "1000", "--checkpoint-every", "1000", "--quiet",
            "--out", str(out), timeout=7200)
    assert r.returncode == 0, r.stderr
    rows = (out / "series.csv").read_text().splitlines()[1:]
    assert len(rows) == 10001
    assert all(row.split(",")[4] == "0" for row in rows)
