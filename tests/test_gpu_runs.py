"""The gpu set: what a user runs, on the Vulkan device (``python -m pytest -m gpu``).

The default run end to end, its bits from two runs, a checkpoint resumed on
the device and across archs, a sweep, the guards, the memory cap, `--arch gpu`
on a machine whose only Vulkan device is a CPU emulation, and
scripts/gpu_check.py. Each command runs in a fresh process (tests/gpu_support.py).
"""

import json
import os
import tomllib

import numpy as np
import pytest
from gpu_support import run_py

from tiheap import devices
from tiheap.params import Params
from tiheap.simulation import Simulation
from tiheap.sweep import open_sweep

pytestmark = pytest.mark.gpu

SMALL = ["--L", "32", "--gamma", "10", "--seed", "3"]


def tiheap(*args, check=True, env=None):
    return run_py(["-m", "tiheap", *map(str, args)], check=check, env=env)


def run_table(out) -> dict:
    return tomllib.loads((out / "params.toml").read_text())["run"]


def same_run(a, b) -> None:
    """Two run directories hold the same series and the same final density."""
    assert (a / "series.csv").read_text() == (b / "series.csv").read_text()
    fa, fb = np.load(a / "final.npz"), np.load(b / "final.npz")
    for k in fa.files:
        np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)


@pytest.fixture(scope="module")
def default_run(vulkan, tmp_path_factory):
    """The default run's outputs on the device: 4 shakes, a checkpoint every 2."""
    out = tmp_path_factory.mktemp("vk") / "run"
    tiheap("--arch", "vulkan", *SMALL, "--shakes", 4, "--checkpoint-every", 2, "--out", out)
    return out


def test_default_run_end_to_end(default_run):
    out = default_run
    for f in ("series.csv", "V.png", "movie.gif", "final.npz", "timing.csv"):
        assert (out / f).is_file(), f
    assert len(list((out / "frames").glob("*.png"))) == 5  # k = 0..4
    lines = (out / "series.csv").read_text().splitlines()
    cols = lines[0].split(",")
    rows = [dict(zip(cols, r.split(","), strict=True)) for r in lines[1:]]
    assert [int(r["k"]) for r in rows] == [0, 1, 2, 3, 4]
    assert all(int(r["mass_drift"]) == 0 for r in rows)  # exact mass
    assert all(int(r["flight_steps"]) > 0 for r in rows[1:])
    run = run_table(out)
    assert run["arch_used"] == "vulkan" and run["device"] and run["device_type"]


def test_two_runs_on_the_device_give_the_same_bits(default_run, tmp_path):
    again = tmp_path / "again"
    tiheap("--arch", "vulkan", *SMALL, "--shakes", 4, "--out", again, "--quiet")
    same_run(default_run, again)


def test_checkpoint_resumed_on_the_device_bit_for_bit(default_run, tmp_path):
    out = tmp_path / "half"
    tiheap("--arch", "vulkan", *SMALL, "--shakes", 2, "--checkpoint-every", 2, "--out", out,
           "--quiet")
    tiheap("resume", out, "--shakes", 4, "--quiet")
    same_run(default_run, out)
    assert run_table(out)["arch_used"] == "vulkan"


def test_checkpoint_from_the_cpu_resumes_on_the_device_and_says_so(tmp_path):
    out = tmp_path / "cpu"
    tiheap("--arch", "cpu", *SMALL, "--shakes", 2, "--checkpoint-every", 2, "--out", out,
           "--quiet")
    r = tiheap("resume", out, "--arch", "vulkan", "--shakes", 3, "--quiet")
    assert "checkpoint written on cpu, resuming on vulkan" in r.stderr
    run = run_table(out)
    assert run["checkpoint_arch"] == "cpu" and run["arch_used"] == "vulkan"


def test_sweep_on_the_device(vulkan, tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[base]\nL = 16\nshakes = 2\n[axes]\nseed = [0, 1, 2]\n'
                    '[run]\narch = "vulkan"\n')
    tiheap("sweep", spec, "--workers", 1, "--no-progress")
    ds = open_sweep(tmp_path / "s.zarr")
    assert ds["complete"].values.all()
    assert np.all(ds["mass_drift"].values == 0)
    for s in (0, 1, 2):  # the initial layer is the CPU's, bit for bit
        with Simulation(Params(L=16, shakes=2, seed=s)) as sim:
            assert ds["V"].sel(seed=s, k=0).item() == sim.records[0].V


def test_guard_trips_on_the_device_with_one_line(vulkan, tmp_path):
    r = tiheap("--arch", "vulkan", "--L", 16, "--gamma", 60, "--delta", 0.05,
               "--max-flight-time", 2, "--shakes", 1, "--out", tmp_path / "g", "--quiet",
               check=False)
    assert r.returncode != 0
    assert "flight still going" in r.stderr and "Traceback" not in r.stderr


def test_memory_cap_refuses_a_lattice_that_does_not_fit(vulkan, tmp_path):
    env = dict(os.environ, TIHEAP_GPU_MEMORY_GB="0.001")
    r = tiheap("--arch", "vulkan", "--L", 256, "--shakes", 1, "--out", tmp_path / "m",
               "--quiet", check=False, env=env)
    assert r.returncode != 0
    assert "device memory" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_arch_gpu_passes_over_a_cpu_emulation(vulkan, tmp_path):
    out = tmp_path / "gpu"
    r = tiheap("--arch", "gpu", "--L", 16, "--shakes", 1, "--out", out, "--quiet")
    emulated = [d for d in devices.vulkan_devices() if d.is_cpu]
    picked = devices.taichi_vulkan_device(devices.vulkan_devices())
    if picked is not None and picked.is_cpu and devices.cuda_device() is None:
        assert emulated and run_table(out)["arch_used"] == "cpu"
        assert "CPU emulation" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    else:  # a real GPU: it runs there
        assert run_table(out)["arch_used"] in ("cuda", "vulkan")


def test_gpu_check_script_on_the_device(vulkan, tmp_path):
    out = tmp_path / "gpu_check.json"
    r = run_py(["scripts/gpu_check.py", "--arch", "vulkan", "--seeds", 4, "--L", 16,
                "--shakes", 3, "--no-bench", "--out", out])
    res = json.loads(out.read_text())["ensemble"]
    assert res["ok"] and "max |z|" in r.stdout
    assert res["paired"]["identical"][0] == 4  # the initial layers agree bit for bit
