"""The command line: the default run's outputs, and one-line errors for bad input."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]


def tiheap(*args: str, cwd: Path | None = None, timeout: float = 300):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-m", "tiheap", *args], capture_output=True,
                          text=True, cwd=cwd, env=env, timeout=timeout)


def check_outputs(out: Path, L: int, shakes: int, movie: str = "gif") -> None:
    params = tomllib.loads((out / "params.toml").read_text())
    assert params["L"] == L and params["shakes"] == shakes
    assert params["run"]["arch_used"] == "cpu" and params["run"]["threads_used"] >= 1
    assert params["run"]["tiheap_version"]
    with (out / "series.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["k"]) for r in rows] == list(range(shakes + 1))
    for col in ("k", "V", "l", "mass", "n_max", "flight_time", "bounces", "hops", "sweeps"):
        assert col in rows[0]
    assert all(int(r["mass_drift"]) == 0 for r in rows)
    frames = sorted((out / "frames").glob("*.png"))
    assert frames, "no frames written"
    img = iio.imread(frames[-1])
    assert img.ndim == 3 and img.shape[0] >= 256 and img.shape[1] >= 256
    if movie != "none":
        assert (out / f"movie.{movie}").stat().st_size > 0
    final = np.load(out / "final.npz")
    for name in ("n", "h", "u"):
        assert final[name].shape == (L, L)
    assert (final["n"] >= 0).all()
    # The final state and the last series row describe the same layer.
    n = final["n"]
    assert np.isclose(n.sum(), float(rows[-1]["mass"]), rtol=1e-12)
    assert np.isclose((n**2).sum() / n.sum(), float(rows[-1]["l"]), rtol=1e-9)


def test_default_run_writes_every_output(tmp_path):
    """The README's first command, exactly (default configuration, L = 128, 50 shakes)."""
    out = tmp_path / "default"
    r = tiheap("--arch", "cpu", "--out", str(out))
    assert r.returncode == 0, r.stderr
    check_outputs(out, L=128, shakes=50)
    assert "shakes/s" in r.stdout and "mass drift 0" in r.stdout
    assert str(out) in r.stdout
    assert len(list((out / "frames").glob("*.png"))) == 51


def test_small_grains_get_a_step_that_resolves_their_flights(tmp_path):
    """--grain-diameter 0.2 mm makes xi = 29.8, where the default dt = 0.04 is
    longer than a tenth of the shortest flight that moves mass: the run takes
    the largest step that is (two digits), says so, and records it; a dt given
    explicitly is still checked and refused in one line."""
    import tomllib

    out = tmp_path / "run"
    r = tiheap("--grain-diameter", "0.2", "--L", "8", "--shakes", "1", "--movie", "none",
               "--quiet", "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "dt = 0.036 (the default 0.04 would not resolve" in r.stderr
    assert tomllib.loads((out / "params.toml").read_text())["dt"] == 0.036
    bad = tiheap("--grain-diameter", "0.2", "--dt", "0.04", "--L", "8", "--shakes", "1",
                 "--movie", "none", "--quiet", "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and "dt must be <= 0.03664" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1
    # Grains of 1 mm keep the default step, with nothing said.
    ok = tiheap("--grain-diameter", "1", "--L", "8", "--shakes", "1", "--movie", "none",
                "--quiet", "--out", str(tmp_path / "mm"))
    assert ok.returncode == 0 and "dt =" not in ok.stderr


def test_config_file_and_flag_override(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("L = 16\nshakes = 3\ngamma = 9.0\n[run]\nmovie = \"mp4\"\nframe_every = 2\n")
    out = tmp_path / "run"
    r = tiheap("run", "--config", str(cfg), "--shakes", "4", "--out", str(out), "--quiet")
    assert r.returncode == 0, r.stderr
    assert r.stdout == ""
    check_outputs(out, L=16, shakes=4, movie="mp4")
    params = tomllib.loads((out / "params.toml").read_text())
    assert params["gamma"] == 9.0
    assert len(list((out / "frames").glob("*.png"))) == 3  # k = 0, 2, 4
    # params.toml is itself a valid config: rerunning it gives the same series.
    out2 = tmp_path / "again"
    r = tiheap("run", "--config", str(out / "params.toml"), "--out", str(out2), "--quiet")
    assert r.returncode == 0, r.stderr
    assert (out / "series.csv").read_text().split("\n")[1].split(",")[:10] == \
        (out2 / "series.csv").read_text().split("\n")[1].split(",")[:10]


def test_default_out_dir_is_fresh(tmp_path):
    for _ in range(2):
        r = tiheap("--L", "8", "--shakes", "1", "--movie", "none", "--quiet", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
    runs = list((tmp_path / "runs").iterdir())
    assert len(runs) == 2


def test_help_lists_options_with_units_and_defaults():
    r = tiheap("run", "--help")
    assert r.returncode == 0
    for flag in ("--arch", "--threads", "--config", "--L", "--gamma", "--nbar", "--delta",
                 "--shakes", "--seed", "--xi", "--nu", "--eta", "--cutoff", "--out",
                 "--frame-every", "--movie", "--quiet"):
        assert flag in r.stdout
    assert "U0" in r.stdout and "default: 7" in r.stdout


BAD_INPUTS = [
    (["--gamma", "0"], "gamma"),
    (["--gamma", "-1"], "gamma"),
    (["--nbar", "0"], "nbar"),
    (["--L", "3"], "L must be"),
    (["--L", "50000"], "L must be"),
    (["--delta", "1"], "delta"),
    (["--delta", "-0.1"], "delta"),
    (["--cutoff", "0"], "cutoff"),
    (["--gamma", "nan"], "finite"),
    (["--xi", "inf"], "finite"),
    (["--L", "abc"], "integer"),
    (["--shakes", "-1"], "shakes"),
    (["--seed", "-5"], "seed"),
    (["--arch", "tpu"], "arch"),
    (["--threads", "0"], "threads"),
    (["--frame-every", "0"], "frame_every"),
    (["--config", "/nonexistent/c.toml"], "does not exist"),
    (["--xi", "3", "--grain-diameter", "1"], "either"),
]


@pytest.mark.parametrize("args,needle", BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_is_one_line_and_exit_2(tmp_path, args, needle):
    out = tmp_path / "out"
    r = tiheap(*args, "--out", str(out), "--shakes", "1", cwd=tmp_path) \
        if "--shakes" not in args else tiheap(*args, "--out", str(out), cwd=tmp_path)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert "Traceback" not in r.stderr and needle in lines[0]
    assert not out.exists(), "a failed start must write nothing"


@pytest.mark.parametrize("content,needle", [
    ("L = 16\nfoo = 1\n", "unknown key"),
    ("L = [16\n", "not valid TOML"),
    ("L = \"16\"\n", "integer"),
    ("gamma = true\n", "boolean"),
    ("[run]\nbogus = 1\n", "unknown key run.bogus"),
])
def test_bad_config_is_one_line_and_exit_2(tmp_path, content, needle):
    cfg = tmp_path / "c.toml"
    cfg.write_text(content)
    r = tiheap("--config", str(cfg), "--out", str(tmp_path / "out"))
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, r.stderr
    assert not (tmp_path / "out").exists()


def test_non_utf8_config(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_bytes(b"L = 16\n# \xff\xfe\n")
    r = tiheap("--config", str(cfg))
    assert r.returncode == 2 and "UTF-8" in r.stderr


def test_existing_output_directory_is_never_overwritten(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "series.csv").write_text("precious\n")
    r = tiheap("--L", "8", "--shakes", "1", "--out", str(out))
    assert r.returncode == 2 and "already exists" in r.stderr
    assert (out / "series.csv").read_text() == "precious\n"


def test_unwritable_output_directory(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    r = tiheap("--L", "8", "--shakes", "1", "--out", str(blocker / "sub"))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_unavailable_arch_is_an_error_not_a_fallback(tmp_path):
    # Metal exists only on macOS; on this platform naming it must fail cleanly.
    if sys.platform == "darwin":
        pytest.skip("metal may be available here")
    r = tiheap("--arch", "metal", "--L", "8", "--shakes", "1", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and "metal" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o").exists()


def test_gpu_falls_back_to_cpu_with_a_warning(tmp_path):
    r = tiheap("--arch", "gpu", "--L", "8", "--shakes", "1", "--movie", "none",
               "--out", str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    used = tomllib.loads((tmp_path / "o" / "params.toml").read_text())["run"]["arch_used"]
    assert "running on " + used in r.stdout
    if used == "cpu":
        assert "falling back to cpu" in r.stderr


def strict_json(text: str):
    """json.loads that refuses NaN and Infinity (which Python writes by default
    and most other parsers reject)."""
    import json

    def refuse(constant: str):
        raise ValueError(f"non-standard JSON constant {constant}")

    return json.loads(text, parse_constant=refuse)


def test_strict_json_refuses_nan():
    with pytest.raises(ValueError, match="NaN"):
        strict_json('{"x": NaN}')


def test_bench_runs_and_checks_its_comparisons(tmp_path):
    """The bench command on a tiny workload: every number is there, and the
    batched replicas give identical results. The NumPy reference is the
    tests' (tests/test_bench_reference.py): the bench loads none, and
    --reference-L, kept for old command lines, says it is deprecated and does
    nothing (with 0, the old "skip", it says nothing)."""
    out = tmp_path / "bench.json"
    r = tiheap("bench", "--L", "8", "--shakes", "1", "--repeats", "1", "--threads", "1",
               "--reference-L", "8", "--replicas", "3", "--replica-L", "8", "--json", str(out))
    assert r.returncode == 0, r.stderr
    assert "identical result: True" in r.stdout and "per parallel pass" in r.stdout
    res = strict_json(out.read_text())
    (row,) = res["L"]
    from tiheap.sweep.grouping import BYTES_PER_SITE

    assert row["L"] == 8 and row["shakes_per_s"] > 0 and row["bytes_per_site"] == BYTES_PER_SITE
    assert abs(sum(row["fraction"].values()) - 1) < 1e-9
    assert "reference" not in res and "vs NumPy reference" not in r.stdout
    assert "--reference-L is deprecated and does nothing" in r.stderr
    assert res["batch"]["same_result"]
    assert res["batch"]["R"] == 3 and res["machine"]["pass_overhead_us"] > 0
    bad = tiheap("bench", "--replicas", "-1")
    assert bad.returncode == 2 and "--replicas >= 0" in bad.stderr
    bad = tiheap("bench", "--threads", "1", "0")
    assert bad.returncode == 2 and "--threads >= 1" in bad.stderr


@pytest.mark.slow  # a minute of bench processes; test_bench_runs_and_checks_its_comparisons stays
def test_bench_baselines_and_thread_scaling_without_numba(tmp_path):
    """`bench --baselines --threads 1 2` where numba cannot be imported: the
    equal-dt table comes first, the step study's gain after it under its own
    label, then the thread scaling; the Numba numbers are null (strict JSON)."""
    fake = tmp_path / "nonumba" / "numba"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text('raise ImportError("numba is blocked for this test")\n')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(fake.parent), str(ROOT)]))
    out = tmp_path / "bench.json"
    r = subprocess.run([sys.executable, "-m", "tiheap", "bench", "--L", "8", "--shakes", "1",
                        "--repeats", "1", "--threads", "1", "2", "--reference-L", "0",
                        "--baselines", "8", "--agreement-seeds", "2", "--json", str(out)],
                       capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 0, r.stderr
    text = r.stdout
    equal, study, scaling = (text.index("vs baselines at the same dt = 0.04"),
                             text.index("what tiheap's step study gained"),
                             text.index("thread scaling"))
    assert equal < study < scaling and "Numba baseline skipped" in text
    res = strict_json(out.read_text())
    assert set(res["threads"]) == {"1", "2"}
    for t in ("1", "2"):
        (row,) = res["threads"][t]["baselines"]["rows"]
        assert row["dt"] == 0.04 and row["numba_s"] is None and row["vs_numba"] is None
        assert row["tiheap_s"] > 0 and row["numpy_s"] > 0 and row["vs_numpy"] > 0
        assert row["study_dt"] == 0.01 and row["step_study_gain"] > 0
        assert "agreement" not in res["threads"][t]  # done once, below
    whats = [row["what"] for row in res["scaling"]]
    assert whats == ["tiheap, shakes 1-1", "tiheap, shakes 6-15", "Numba script, shakes 6-15"]
    assert res["scaling"][0]["speedup"]["1"] == 1.0 and res["scaling"][0]["speedup"]["2"] > 0
    assert res["scaling"][2]["seconds"] == {"1": None, "2": None}
    assert set(res["agreement"]) == {"tiheap", "numpy"}


def test_guard_trip_exits_3_and_keeps_the_last_good_state(tmp_path):
    """A flight that outlasts max_flight_time stops the run with exit code 3,
    one line saying why, and the last good state saved as a checkpoint."""
    out = tmp_path / "out"
    r = tiheap("--L", "8", "--shakes", "3", "--gamma", "40", "--max-flight-time", "1",
               "--movie", "none", "--quiet", "--out", str(out))
    assert r.returncode == 3, r.stderr
    msg = r.stderr.strip().splitlines()[-1]
    assert "max_flight_time" in msg and "last good state (after shake 0)" in msg
    saved = list((out / "checkpoints").glob("*"))
    assert saved, "the last good state was not saved"
    rows = (out / "series.csv").read_text().splitlines()
    assert rows[1].startswith("0,")  # the initial layer's record was written


@pytest.mark.parametrize("flag", [[], ["--reference-L", "0"], ["--reference-L", "32"]])
def test_bench_reference_L_is_accepted_and_does_nothing(flag, monkeypatch, capsys):
    """--reference-L is kept for old command lines (scripts/thread_check.sh
    passes 0) and does nothing: the bench gets no reference size whatever it
    says, and a size other than 0 (the old "skip") is told so in one line."""
    from tiheap import bench, cli

    seen = []
    # cli imports run_bench from tiheap.bench when the command is bench (745a822).
    monkeypatch.setattr(bench, "run_bench", lambda *a, **k: seen.append(a[5]))
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        assert cli.main(["bench", "--L", "8", *flag]) == 0
    assert seen == [None]
    notice = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)
              and "--reference-L" in str(w.message)]
    # A DeprecationWarning that names the replacement (shown on stderr in a real
    # run: test_bench_runs_and_checks_its_comparisons).
    assert notice == (["tiheap bench: --reference-L is deprecated and does nothing (the "
                       "reference check is tests/test_bench_reference.py)"]
                      if flag[-1:] == ["32"] else [])
    with pytest.raises(SystemExit):
        cli.main(["bench", "--help"])
    assert "deprecated, does nothing" in " ".join(capsys.readouterr().out.split())


def test_resume_defaults_to_the_arch_the_run_used(tmp_path):
    """A resume without --arch continues on the arch the run ran on ([run] arch_used,
    provenance that load_config drops): a vulkan run once resumed on the cpu."""
    from tiheap.cli import _previous_run_options

    (tmp_path / "params.toml").write_text('L = 16\n[run]\narch = "gpu"\narch_used = "vulkan"\n')
    assert _previous_run_options(tmp_path)["arch_used"] == "vulkan"
    assert _previous_run_options(tmp_path / "nowhere") == {}


def _stub_reproduce_parts(monkeypatch, rp, ran: list | None = None) -> None:
    """reproduce without runs or fits: no cluster, and each part replaced by a
    function of the same name (its label) that appends that name to `ran`."""
    class _NoClient:
        def __init__(self, *a):
            pass

        def __enter__(self):
            return None

        def __exit__(self, *exc):
            return None

    def part(name):
        def record(ctx):
            if ran is not None:
                ran.append(name)
        record.__name__ = name  # the part's label is its function's name
        return record

    for name in ("_morphology", "_coarsening", "_structure", "_onset", "_depinning"):
        monkeypatch.setattr(rp, name, part(name))
    monkeypatch.setattr(rp, "_client", _NoClient)


@pytest.mark.parametrize("progress, lines", [(None, True), (False, False)])
def test_reproduce_says_its_parts_in_a_log(progress, lines, tmp_path, monkeypatch, capsys):
    """reproduce --preset study runs for hours, usually under nohup: the CLI passes
    progress=None, so a log (not a terminal) gets a line as each part starts and
    ends, and the sweeps their per-run lines; progress=False stays silent. (It
    passed stderr.isatty(), and a log showed nothing for hours.)"""
    from tiheap import cli
    from tiheap.experiments import figures
    from tiheap.experiments import reproduce as rp

    seen = []
    monkeypatch.setattr(rp, "reproduce", lambda *a, **k: seen.append(k["progress"])
                        or rp.Report(sizes={}, version="", results={"mode": "quick"}))
    assert cli.main(["reproduce", "--quick", "--out", str(tmp_path / "cli")]) == 0
    assert seen == [None]
    monkeypatch.undo()

    _stub_reproduce_parts(monkeypatch, rp)
    monkeypatch.setattr(rp._Ctx, "sweep", lambda self, *spec: None)
    monkeypatch.setattr(figures, "draw_all", lambda out, report: None)
    monkeypatch.setattr(rp, "write_report", lambda out, report, doc: None)
    capsys.readouterr()
    rp.reproduce(tmp_path / "out", quick=True, progress=progress)
    err = capsys.readouterr().err
    if lines:
        assert "tiheap reproduce: part 1 of 5, morphology" in err
        assert "tiheap reproduce: sweep 1 of 4, morphology (every sweep runs before" in err
        assert "tiheap reproduce: depinning done in 0 s" in err
    else:
        assert "tiheap reproduce" not in err


def test_reproduce_parts_runs_those_and_says_the_report_is_partial(tmp_path, monkeypatch,
                                                                    capsys):
    """--parts runs a subset in the canonical order (a study's analysis can be redone,
    or its cheap parts run, without the rest), the report says which parts it holds,
    and a wrong part is one line with exit 2."""
    from tiheap import cli
    from tiheap.experiments import reproduce as rp

    ran = []
    _stub_reproduce_parts(monkeypatch, rp, ran)
    # Every fixed sweep of the chosen parts runs before any part fits (the workers
    # would wait minutes per fit otherwise).
    monkeypatch.setattr(rp._Ctx, "sweep", lambda self, name, *rest: ran.append(name))
    out = tmp_path / "out"
    assert cli.main(["reproduce", "--quick", "--out", str(out), "--parts", "onset",
                     "morphology"]) == 0
    assert ran == ["morphology", "onset_L24", "_morphology", "_onset"]
    text = (out / "report.md").read_text()
    assert ("**A partial report**: parts morphology, onset only; not run: coarsening, "
            "structure, depinning") in text
    ran.clear()
    rp.reproduce(tmp_path / "all", quick=True, progress=False)
    assert ran == ["morphology", "coarsening_L16", "coarsening_L24", "onset_L24",
                   "_morphology", "_coarsening", "_structure", "_onset", "_depinning"]
    assert "partial" not in (tmp_path / "all" / "report.md").read_text()
    capsys.readouterr()
    for bad, needle in ((["structure"], "reads the morphology"),
                        (["onsets"], "unknown part 'onsets'")):
        ran.clear()
        assert cli.main(["reproduce", "--quick", "--out", str(tmp_path / "x"),
                         "--parts", *bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and needle in err[0], err
        assert ran == []
