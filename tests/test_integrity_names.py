"""A run group is the run its name says (issue 19, item 5).

A group's directory name, its ``run_id`` attribute and the hash of its
parameters (the last part of every run id) must agree: a complete group
copied (``cp -r``) under another run's name, or a forged one whose run_id and
attributes checksum were rewritten to match, is damaged, not that run.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from tiheap import cli
from tiheap.params import Params
from tiheap.sweep import integrity, open_sweep
from tiheap.sweep import store as st
from tiheap.sweep.dataset import DamagedRunWarning
from tiheap.sweep.spec import params_hash, parse_spec

K = 4


def data(params: Params) -> st.RunData:
    rng = np.random.default_rng(params.seed)
    return st.RunData(series={"k": np.arange(K + 1), "V": rng.random(K + 1)},
                      snapshots=rng.random((1, 8, 8)).astype(np.float32),
                      snapshot_k=np.array([K]),
                      attrs={"params": params.to_dict(), "coords": {"seed": params.seed}})


def make_store(tmp_path: Path, written: int = 3) -> tuple[Path, list]:
    spec = parse_spec({"base": {"L": 8, "shakes": K}, "axes": {"seeds": 3},
                       "snapshots": {"at": [K]}})
    runs = spec.runs()
    path = tmp_path / "s.zarr"
    st.init_store(path, spec.to_dict(), spec.axes, spec.base_params,
                  {r.run_id: r.coords for r in runs})
    for r in runs[:written]:
        assert st.write_run(path, r.run_id, data(r.params)) == "written"
    return path, runs


def test_the_parameter_hash_is_the_run_ids() -> None:
    """integrity hashes the stored parameters (a dict read back from JSON) as the
    run id's hash was made from the Params: the two must never drift apart."""
    for p in [Params(), Params(L=8, seed=3, gamma=0.1 + 0.2), Params(nu=2.0, xi=1e-3, seed=7)]:
        stored = json.loads(json.dumps(p.to_dict()))
        assert integrity.params_digest(stored) == params_hash(p)


def test_a_group_copied_under_another_runs_name_is_damaged(tmp_path: Path, capsys) -> None:
    store, runs = make_store(tmp_path, written=2)
    ids = [r.run_id for r in runs]
    shutil.copytree(store / ids[0], store / ids[2])  # cp -r of a complete group
    status, reason = st.check_run(store, ids[2], full=True)
    assert status == st.DAMAGED
    assert f"its run_id is {ids[0]}, not its name" in reason and "\n" not in reason
    assert st.check_run(store, ids[0], full=True) == (st.COMPLETE, "")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ds = open_sweep(store)
    assert ds["complete"].values.tolist() == [True, True, False]
    assert np.isnan(ds["V"].values[2]).all()
    assert any(f"run {ids[2]} is damaged" in str(w.message) for w in caught
               if w.category is DamagedRunWarning)
    with pytest.raises(st.RunNotComplete, match="not its name"):
        st.read_run(store, ids[2])
    assert cli.main(["verify", str(store)]) == 1
    assert f"DAMAGED {ids[2]}: its run_id is {ids[0]}" in capsys.readouterr().out


def test_a_forged_run_id_is_caught_by_the_parameter_hash(tmp_path: Path) -> None:
    store, runs = make_store(tmp_path, written=2)
    ids = [r.run_id for r in runs]
    shutil.copytree(store / ids[0], store / ids[2])
    f = store / ids[2] / "zarr.json"
    meta = json.loads(f.read_text())
    attrs = meta["attributes"]
    attrs["run_id"] = ids[2]
    attrs["manifest"]["attrs_sha256"] = integrity.attrs_sha256(attrs)
    f.write_text(json.dumps(meta))
    status, reason = st.check_run(store, ids[2])
    digest = params_hash(runs[0].params)
    assert status == st.DAMAGED
    assert f"its parameters hash to {digest}, its name says {ids[2].rsplit('-', 1)[1]}" in reason
    # A group without parameters, or a name without a hash, is not a run of a sweep.
    del attrs["params"]
    attrs["manifest"]["attrs_sha256"] = integrity.attrs_sha256(attrs)
    f.write_text(json.dumps(meta))
    assert "no params attribute" in st.check_run(store, ids[2])[1]


def test_write_run_refuses_results_under_another_runs_name(tmp_path: Path) -> None:
    store, runs = make_store(tmp_path, written=0)
    with pytest.raises(OSError, match="fails its own check: its parameters hash to"):
        st.write_run(store, runs[1].run_id, data(runs[0].params))
    assert st.check_run(store, runs[1].run_id) == (st.MISSING, "")
    assert not st.staging_dir(store).exists()
