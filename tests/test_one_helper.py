"""One helper per fact (#20 item 4): block means, strict JSON, and synced
atomic writes each live in one place, and the callers that had their own
copies get what those copies gave."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from tiheap.output import frames, writers
from tiheap.output.frames import block_mean
from tiheap.output.jsonio import as_json, dumps, loads, to_jsonable

PACKAGE = Path(__file__).resolve().parents[1] / "tiheap"


# ---- block means ------------------------------------------------------------------


def test_block_mean_edge_rules():
    a = np.arange(25, dtype=np.float64).reshape(5, 5)
    avg = block_mean(a, 2, edge="average")  # the ragged row and column are tiles too
    assert avg.shape == (3, 3)
    assert avg[0, 0] == a[:2, :2].mean() and avg[2, 2] == a[4, 4]
    assert avg[0, 2] == a[:2, 4].mean() and avg[2, 0] == a[4, :2].mean()
    crop = block_mean(a, 2, edge="crop")  # left out
    np.testing.assert_array_equal(crop, avg[:2, :2])
    with pytest.raises(ValueError, match="edge"):
        block_mean(a, 2, edge="pad")
    with pytest.raises(ValueError, match="block"):
        block_mean(a, 0, edge="crop")


def _old_frames_block_mean(a, block):  # frames.py before: ragged edge averaged
    h, w = a.shape
    rows, cols = np.arange(0, h, block), np.arange(0, w, block)
    sums = np.add.reduceat(np.add.reduceat(a, rows, axis=0), cols, axis=1)
    return sums / np.outer(np.diff(np.append(rows, h)), np.diff(np.append(cols, w)))


def _old_downsample(n, side):  # writers.py before: ragged edge cropped
    L = n.shape[0]
    b = -(-L // side)
    if b <= 1:
        return n.astype(np.float32)
    m = L // b * b
    return n[:m, :m].reshape(m // b, b, m // b, b).mean(axis=(1, 3)).astype(np.float32)


@pytest.mark.parametrize("L", [7, 64, 100, 130, 257])
def test_each_caller_gets_the_bits_it_got(L):
    rng = np.random.default_rng(L)
    n = rng.exponential(1.0, (L, L)) * (rng.random((L, L)) < 0.3)
    for side in (16, 50, 64, 512):
        got = writers.downsample(n, side)
        want = _old_downsample(n, side)
        assert got.dtype == want.dtype and got.tobytes() == want.tobytes()
    for target in (8, 24, 50, 512):
        small, up = frames._fit(n, target)
        block = max(1, round(L / target)) if L > target else 1
        want = _old_frames_block_mean(n, block) if block > 1 else n
        assert small.tobytes() == want.tobytes()


# ---- strict JSON ------------------------------------------------------------------


def _old_coarsening_clean(v):  # coarsening_figures._jsonable's before
    if isinstance(v, dict):
        return {k: _old_coarsening_clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_old_coarsening_clean(x) for x in v]
    if isinstance(v, float | np.floating):
        return float(f"{float(v):.6g}") if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    return v


def _old_store_jsonable(obj):  # store._finite and _jsonable before
    def finite(o):
        if isinstance(o, np.generic):
            o = o.item()
        if isinstance(o, float) and not math.isfinite(o):
            return None
        if isinstance(o, dict):
            return {k: finite(v) for k, v in o.items()}
        if isinstance(o, list | tuple):
            return [finite(v) for v in o]
        return o
    return json.loads(json.dumps(finite(obj), allow_nan=False))


SAMPLE = {"a": 1.23456789, "b": [np.float32(2.5), np.float64(np.nan), float("inf"), 3],
          "c": {"d": (np.int64(7), -float("inf"), 1e-300, "x", True, None)},
          "e": [{"f": np.float64(123456789.0)}], 4: 0.1}


def test_the_json_helpers_give_what_each_copy_gave():
    from tiheap.experiments import coarsening_figures as cf

    assert to_jsonable(SAMPLE, digits=6)["a"] == 1.23457 and to_jsonable(SAMPLE)["a"] == 1.23456789
    # coarsening.json's bytes, as the old copy wrote them
    compact = {"separators": (",", ":")}
    assert dumps(cf._jsonable({**SAMPLE, "S_ens": [1.0], "q": [2.0]}), indent=None,
                 **compact) == json.dumps(_old_coarsening_clean(SAMPLE), allow_nan=False,
                                          **compact)
    assert as_json(SAMPLE) == _old_store_jsonable(SAMPLE)
    meta = {"attributes": as_json(SAMPLE), "zarr_format": 3}
    assert dumps(meta, indent=2) == json.dumps(meta, indent=2, allow_nan=False)
    assert loads(dumps(SAMPLE)) == as_json(SAMPLE)


# ---- one place each -----------------------------------------------------------------


def _modules_with(text: str) -> list[str]:
    return sorted(str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py")
                  if text in p.read_text())


def test_files_are_synced_and_renamed_into_place_by_output_files_only():
    """fsync, mkstemp and os.replace appear in output/files.py alone, and in
    the sweep lock, whose lock file is flock-held while it is renamed (a
    protocol of its own, not a result file)."""
    for call in ("os.fsync(", "mkstemp(", "os.replace("):
        assert set(_modules_with(call)) <= {"output/files.py", "sweep/lock.py"}, call


def test_strict_json_is_written_by_output_jsonio_only():
    assert _modules_with("allow_nan=False") == ["output/jsonio.py"]
