"""The gpu set: batches, kernels and ensembles on the Vulkan device against the CPU.

Run with ``python -m pytest -m gpu`` (tests/gpu_support.py says what it needs).
"""

import json

import numpy as np
import pytest
from gpu_support import last_json, run_py

pytestmark = pytest.mark.gpu

def test_batches_give_the_bits_of_runs_alone(vulkan):
    """Batches of 7, 8 and 16: every replica's records and final density are
    those of its run alone (replicas 3 and up of a batch of 8 or more did not fly
    on Vulkan until the tallies were fixed)."""
    out = last_json(run_py(["tests/gpu_worker.py", "batch", "vulkan"]))
    assert out == {"7": [], "8": [], "16": []}


def test_kernels_against_the_cpu_on_the_same_input(vulkan, tmp_path):
    """Each kernel fed the CPU's input state gives the CPU's bits: the initial
    layer, the row sums, the launch with its hops, RK4 steps with their landings
    and bounces, whole flights, one avalanche sweep pair and the relaxation
    (docs/model.md, "Across archs"). A failure lists every array that differs."""
    cpu, vk = tmp_path / "cpu.npz", tmp_path / "vk.npz"
    run_py(["tests/gpu_probe.py", "cpu", cpu])
    run_py(["tests/gpu_probe.py", "vulkan", vk, cpu])
    a, b = np.load(cpu), np.load(vk)
    assert set(a.files) == set(b.files)
    differ = {k: int(np.count_nonzero(a[k] != b[k])) for k in sorted(a.files)
              if not np.array_equal(a[k], b[k])}
    assert differ == {}, f"arrays that differ (sites): {differ}"


def test_paired_ln_v_agrees_with_the_cpu(vulkan, tmp_path):
    """The same 128 seeds as one batch on the CPU and the device (L = 16, 3
    shakes): mass exact on both, every replica flies and relaxes at every shake
    (a one-task tally ran wrongly there for large batches: replicas that never
    flew or never relaxed), identical initial layers, and the paired
    difference of ln V(k) within 3 standard errors at every k (0 where every
    seed agrees)."""
    seeds, shakes = 128, 3
    files = {}
    for arch in ("cpu", "vulkan"):
        files[arch] = tmp_path / f"{arch}.npz"
        run_py(["tests/gpu_worker.py", "ensemble", arch, 16, shakes, seeds, files[arch]])
    c, g = np.load(files["cpu"]), np.load(files["vulkan"])
    assert c["drift"].max() == 0 and g["drift"].max() == 0
    for col in ("flight_steps", "sweeps", "hops"):
        assert np.all(g[col][:, 1:] > 0), col
    np.testing.assert_array_equal(g["lnV"][:, 0], c["lnV"][:, 0])
    d = g["lnV"] - c["lnV"]
    se = d.std(axis=0, ddof=1) / np.sqrt(seeds)
    z = np.divide(d.mean(axis=0), se, out=np.zeros(shakes + 1), where=se > 0)
    assert np.all(np.abs(z) < 3), z
    assert np.all(d[:, se == 0] == 0)
    print(json.dumps({"z": z.round(2).tolist(), "seeds_differing": (d != 0).sum(axis=0).tolist()}))
