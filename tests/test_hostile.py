"""Hostile input: every malformed value, config file, flag or failing disk gives one clear line.

The contract under test (see tiheap/errors.py and tiheap/cli.py):

* in-process, a bad parameter or config raises `ParameterError` / `UserError` (never another
  exception type) whose message is a single line;
* from the command line, a bad input exits with code 2, exactly one stderr line and no
  "Traceback", and a run that refused to start leaves no output directory behind;
* a write that fails mid-run (file size limit, full disk) is exit code 2 with one
  "cannot write outputs" line.

tests/test_cli.py has the basic bad-flag cases; this file does not repeat them. The tests
named test_bug_* pin bugs this file found (and that were fixed): their docstrings say what
went wrong before.
"""

from __future__ import annotations

import datetime as dt
import math
import os
import resource
import shutil
import signal
import subprocess
import sys
import tomllib
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from tiheap import cli
from tiheap.errors import ParameterError, UserError
from tiheap.output import checkpoint as ckpt
from tiheap.params import (
    L_MAX,
    PROVENANCE,
    RUN_OPTIONS,
    Params,
    load_config,
    names,
    split_config,
    to_toml,
    xi_from_grain_diameter,
)

ROOT = Path(__file__).resolve().parents[1]
INT_FIELDS = {"L", "shakes", "seed", "max_sweeps"}
DEFAULTS = Params().to_dict(full=True)
#: The model options (str and bool, not numbers) and the values they accept.
OPTIONS = {"hop_rounding": ["truncate", "nearest"], "launch_hops": [True, False]}
FAST = settings(max_examples=200, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])


def one_line(message: object) -> bool:
    """Exactly one line by any of Python's line breaks (\\n, \\r, \\x85, \\u2028, ...)."""
    return len(str(message).splitlines()) == 1


def _real(v: object) -> bool:
    return type(v) in (int, float)


@pytest.fixture(scope="module")
def scratch(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("hostile")


# ---- Params: hypothesis over every field -------------------------------------------------

WRONG_TYPES = st.one_of(
    st.text(max_size=4), st.lists(st.integers(), max_size=2),
    st.dictionaries(st.text(max_size=2), st.integers(), max_size=1), st.none(), st.booleans(),
    st.complex_numbers(max_magnitude=1e3), st.binary(max_size=2),
    st.tuples(st.floats(allow_nan=False)), st.just(dt.date(2020, 1, 1)),
    st.sampled_from([np.float64(7.0), np.float32(0.5), np.int64(8), np.array([1.0]),
                     "7", "nan", " 1", "1e3"]),
)
# The smallest subnormal. Not the literal 5e-324: once Taichi runs (conftest starts it) the
# CPU flushes subnormal results to zero, so float("5e-324") parses as 0.0 in this process.
SUBNORMAL = math.nextafter(0.0, 1.0)
EDGE_NUMBERS = st.sampled_from([
    math.nan, -math.nan, math.inf, -math.inf, 1e308, -1e308, 1.7976931348623157e308,
    2**63, -(2**63), 2**64 + 1, 2**32, 2**32 - 1, -1, 0, 0.0, -0.0, SUBNORMAL, -SUBNORMAL, 1e-300,
    1e-3, 9.99e-4, 1.0, 1.0000001, 0.9999999, 0.3, 0.125, 0.126, 3, 4, L_MAX, L_MAX + 1,
    math.pi / 2, math.nextafter(math.pi / 2, 0), 10**400, -(10**400),
])


def _near_default(name: str):
    d = DEFAULTS[name]
    if name in OPTIONS:
        return st.sampled_from(OPTIONS[name] + ["Nearest", "round", 0, 1, "true"])
    if name in INT_FIELDS:
        return st.integers(-2, 2 * d + 8)
    return st.floats(-0.5, 2.5).map(lambda f: d * f)


def _field(name: str):
    return st.one_of(st.just(DEFAULTS[name]), _near_default(name), WRONG_TYPES, EDGE_NUMBERS,
                     st.floats(), st.integers())


# Ranges inside which every combination is valid (the cross-field limits included).
VALID = {
    "L": st.integers(4, 64), "nbar": st.floats(0.1, 5.0), "delta": st.floats(0.0, 0.99),
    "gamma": st.floats(0.1, 20.0), "n0sq": st.floats(0.01, 0.5), "n1sq": st.floats(0.6, 2.0),
    "xi": st.floats(1.0, 20.0), "nu": st.floats(0.0, 5.0), "eta": st.floats(0.1, 1.2),
    "theta_c": st.floats(0.01, 1.5), "cutoff": st.floats(1e-3, 1.0),
    "shakes": st.integers(0, 100), "seed": st.integers(0, 2**32 - 1),
    "dt": st.floats(1e-4, 0.04), "avalanche_dt": st.floats(1e-3, 0.1),
    "max_sweeps": st.integers(1, 10**7), "max_flight_time": st.floats(1.0, 1e6),
    "hop_rounding": st.sampled_from(OPTIONS["hop_rounding"]),
    "launch_hops": st.sampled_from(OPTIONS["launch_hops"]),
}
assert set(VALID) == set(names())
VALID_KWARGS = st.fixed_dictionaries({}, optional=VALID)
ANY_KWARGS = st.fixed_dictionaries({}, optional={n: _field(n) for n in names()})
# Valid parameters with one hostile value: reaches the later, cross-field checks.
ONE_BAD = st.tuples(
    VALID_KWARGS, st.sampled_from(names()),
    st.one_of(WRONG_TYPES, EDGE_NUMBERS, st.floats(), st.integers()),
).map(lambda t: {**t[0], t[1]: t[2]})


@FAST
@given(kw=st.one_of(ANY_KWARGS, ONE_BAD, VALID_KWARGS))
def test_params_valid_and_round_trips_or_parameter_error(kw, scratch):
    try:
        p = Params(**kw)
    except ParameterError as e:
        event("rejected")
        assert one_line(e), str(e)
        return
    event("accepted")
    # Accepted: clean types, finite values, finite derived numbers ...
    for name, v in p.to_dict().items():
        if name in OPTIONS:
            assert v in OPTIONS[name] and v != DEFAULTS[name], (name, v)
            continue
        assert type(v) is (int if name in INT_FIELDS else float), (name, v)
        assert math.isfinite(v), (name, v)
    for derived in (p.beta, p.slope_c, p.slope_stop, p.rmax_launch_max):
        assert math.isfinite(derived)
    # ... and params.toml text that loads back into an equal, re-validated object.
    path = scratch / "roundtrip.toml"
    path.write_text(to_toml(p))
    model, run = load_config(path)
    assert run == {}
    assert Params.from_dict(model) == p
    assert p.replace() == p


@pytest.mark.parametrize("kw,needle", [
    ({"L": "16"}, "integer"), ({"L": 16.0}, "integer"), ({"L": None}, "integer"),
    ({"L": [16]}, "integer"), ({"L": True}, "boolean"), ({"gamma": 1j}, "number"),
    ({"gamma": {"v": 7}}, "number"), ({"gamma": b"7"}, "number"),
    ({"gamma": -math.inf}, "finite"), ({"nbar": math.nan}, "finite"),
    ({"L": 3}, "L must be"), ({"L": L_MAX + 1}, "L must be"), ({"L": 2**63}, "L must be"),
    ({"seed": -1}, "seed"), ({"seed": 2**32}, "seed"), ({"delta": 1.0}, "delta"),
    ({"theta_c": math.pi / 2}, "theta_c"), ({"theta_c": 0}, "theta_c"),
    ({"nu": 16.0}, "nu*dt"), ({"eta": 2.51}, "eta*avalanche_dt"),
    ({"avalanche_dt": 0.0}, "eta*avalanche_dt"), ({"cutoff": 9.99e-4}, "cutoff"),
    ({"cutoff": 1.5}, "cutoff"), ({"n0sq": 0.7, "n1sq": 0.7}, "n0sq must be < n1sq"),
    ({"n1sq": 0.0}, "n1sq"), ({"dt": 0.0}, "dt"), ({"dt": 0.09}, "dt must be <="),
    ({"max_sweeps": 0}, "max_sweeps"), ({"max_flight_time": -1e-300}, "max_flight_time"),
    ({"gamma": 5e8}, "hop range"), ({"nbar": 1e5}, "nbar is too large"),
    ({"xi": -0.0}, "xi"), ({"shakes": -(2**63)}, "shakes"),
])
def test_params_table(kw, needle):
    with pytest.raises(ParameterError) as e:
        Params(**kw)
    assert one_line(e.value) and needle in str(e.value), str(e.value)


@pytest.mark.parametrize("data", [{"bogus": 1}, {"L": 8, "gamma ": 7.0}, {"": 0}])
def test_from_dict_and_replace_reject_unknown_names(data):
    with pytest.raises(ParameterError, match="unknown parameter"):
        Params.from_dict(data)
    with pytest.raises(ParameterError, match="unknown parameter"):
        Params().replace(**data)


@pytest.mark.parametrize("d", [0, -1.0, math.nan, math.inf, "1", None, [1.0], 1j])
def test_grain_diameter_rejects(d):
    with pytest.raises(ParameterError, match="grain diameter"):
        xi_from_grain_diameter(d)


# ---- Params: known bugs ------------------------------------------------------------------

@pytest.mark.parametrize("gamma", [1e308, 1e200, 4e154])
def test_bug_huge_gamma_overflows(gamma):
    with pytest.raises(ParameterError):
        Params(gamma=gamma)


def test_bug_huge_int_for_a_float_field():
    with pytest.raises(ParameterError):
        Params(gamma=10**400)


def test_bug_numpy_float_is_accepted_but_breaks_params_toml():
    p = Params(gamma=np.float64(7.5))
    assert Params.from_dict(tomllib.loads(to_toml(p))) == p


@pytest.mark.parametrize("kw,needle", [
    ({"dt": 1e-300, "max_flight_time": 1e10}, "max_flight_time/dt must be <= 1e9 steps"),
    ({"max_flight_time": 1e308, "dt": 1e-3}, "max_flight_time/dt must be <= 1e9 steps"),
    ({"theta_c": 1e-300}, "theta_c (angle of repose, radians) must be in"),
], ids=["tiny-dt", "huge-max-flight-time", "tiny-theta-c"])
def test_bug_accepted_value_crashes_the_run(kw, needle):
    """Values that once passed validation and then crashed (or hung) the run
    are refused up front, in one line that says what is wrong."""
    with pytest.raises(ParameterError) as e:
        Params(L=8, shakes=1, **kw)
    assert one_line(e.value) and needle in str(e.value), str(e.value)


def test_bug_subnormal_value_does_not_round_trip():
    """A subnormal that would not survive params.toml is refused up front."""
    with pytest.raises(ParameterError, match="delta = 5e-324 is subnormal") as e:
        Params(delta=SUBNORMAL)
    assert one_line(e.value)
    p = Params(delta=2.5e-308)  # the smallest normal numbers are kept, exactly
    assert Params.from_dict(tomllib.loads(to_toml(p))) == p


def test_bug_message_of_a_2d_array_is_multiline():
    with pytest.raises(ParameterError) as e:
        Params(gamma=np.zeros((3, 3)))
    assert one_line(e.value), str(e.value)


def test_bug_from_dict_with_a_non_string_key():
    with pytest.raises(ParameterError):
        Params.from_dict({1: 2})


def test_bug_grain_diameter_true():
    with pytest.raises(ParameterError):
        xi_from_grain_diameter(True)


def test_bug_to_toml_run_string_with_newline():
    text = to_toml(Params(), {"out": "a\nb", "note": "tab\there\x7f"})
    assert tomllib.loads(text)["run"]["out"] == "a\nb"


# ---- config files ------------------------------------------------------------------------

DEEP = b"gamma = " + b"[" * 2000 + b"]" * 2000 + b"\n"
BINARY = bytes(range(256)) * 4

CONFIG_BAD = [
    # (id, bytes, needle in the message)
    ("unknown-top-key", b"L = 8\nheight = 3\n", "unknown key 'height'"),
    ("unknown-key-dotted", b"gamma.value = 7.0\n", "gamma must be a number"),
    ("table-for-a-scalar", b"[gamma]\nvalue = 7.0\n", "gamma must be a number"),
    ("subtable-of-run", b"[run.sub]\nx = 1\n", "unknown key run.sub"),
    ("array-of-tables-run", b"[[run]]\nmovie = 'gif'\n", "unknown key 'run'"),
    ("run-is-a-scalar", b"run = 5\n", "unknown key 'run'"),
    ("inline-table-for-L", b"L = {value = 8}\n", "integer"),
    ("array-for-gamma", b"gamma = [7.0, 8.0]\n", "number"),
    ("array-for-L", b"L = [8]\n", "integer"),
    ("empty-array", b"nu = []\n", "number"),
    ("date-for-gamma", b"gamma = 1979-05-27\n", "number"),
    ("datetime-for-seed", b"seed = 1979-05-27T07:32:00Z\n", "integer"),
    ("time-for-dt", b"dt = 07:32:00\n", "number"),
    ("string-for-gamma", b"gamma = \"7.0\"\n", "number"),
    ("float-for-int", b"L = 16.0\n", "integer"),
    ("bool-for-int", b"shakes = false\n", "boolean"),
    ("toml-nan", b"delta = nan\n", "finite"),
    ("toml-neg-inf", b"eta = -inf\n", "finite"),
    ("float-literal-overflow", b"xi = 1e999\n", "finite"),
    ("int-beyond-int64", b"L = 9223372036854775808\n", "L must be"),
    ("hex-seed-too-big", b"seed = 0x1_0000_0000\n", "seed"),
    ("duplicate-key", b"L = 8\nL = 9\n", "not valid TOML"),
    ("duplicate-key-run", b"[run]\nmovie = 'gif'\nmovie = 'mp4'\n", "not valid TOML"),
    ("duplicate-table", b"[run]\nquiet = true\n[run]\narch = 'cpu'\n", "not valid TOML"),
    ("dotted-vs-table", b"run.movie = 'gif'\n[run]\narch = 'cpu'\n", "not valid TOML"),
    ("dup-inline-key", b"run = {movie = 'gif', movie = 'mp4'}\n", "not valid TOML"),
    ("latin1-string", b"L = 8\n[run]\nout = \"caf\xe9\"\n", "not UTF-8"),
    ("utf16-with-bom", "L = 8\n".encode("utf-16"), "not UTF-8"),
    ("overlong-utf8", b"L = 8 # \xc0\xaf\n", "not UTF-8"),
    ("encoded-surrogate", b"L = 8 # \xed\xa0\x80\n", "not UTF-8"),
    ("nul-byte", b"L = 8\x00\n", "not valid TOML"),
    ("control-char-in-string", b"[run]\nout = \"a\x01b\"\n", "not valid TOML"),
    ("truncated-value", b"L = 8\ngamma = 7.", "not valid TOML"),
    ("truncated-string", b"L = 8\n[run]\nout = \"ab", "not valid TOML"),
    ("truncated-table", b"L = 8\n[ru", "not valid TOML"),
    ("truncated-array", b"gamma = [1.0,", "not valid TOML"),
    ("binary", BINARY, "not UTF-8"),
    ("png-header", b"\x89PNG\r\n\x1a\n\x00\x00\x00\rIHDR", "not UTF-8"),
    ("ini-syntax", b"[run]\nmovie: gif\n", "not valid TOML"),
    ("json", b'{"L": 8}\n', "not valid TOML"),
    ("provenance-at-top-level", b"git_revision = 'abc'\n", "unknown key 'git_revision'"),
    ("unknown-run-key-beside-known", b"[run]\nframe_every = 2\nbogus = 1\n",
     "unknown key run.bogus"),
    ("newline-in-top-key", b"\"bo\\ngus\" = 1\n", "unknown key"),
    ("run-key-with-space", b"[run]\n\"x y\" = 1\n", "unknown key run.x y"),
    pytest.param("run-key-with-newline", b"[run]\n\"bo\\ngus\" = 1\n", "unknown key"),
    pytest.param("deeply-nested-array", DEEP, "not valid TOML"),
    pytest.param("huge-int-for-gamma", b"gamma = 1" + b"0" * 400 + b"\n", "gamma"),
    pytest.param("huge-gamma", b"gamma = 1e300\n", "gamma"),
]


def _load_and_validate(path: Path):
    model, run = load_config(path)
    return Params.from_dict(model), run


@pytest.mark.parametrize("case,content,needle", CONFIG_BAD,
                         ids=[c.values[0] if hasattr(c, "values") else c[0] for c in CONFIG_BAD])
def test_bad_config_file(tmp_path, case, content, needle):
    path = tmp_path / "c.toml"
    path.write_bytes(content)
    with pytest.raises(UserError) as e:
        _load_and_validate(path)
    assert isinstance(e.value, ParameterError)
    assert one_line(e.value) and needle in str(e.value), str(e.value)


@pytest.mark.parametrize("content", [b"", b"\n\n", b"# only a comment\n", b"   \t\n",
                                     b"[run]\n", b"\xef\xbb\xbf"])
def test_empty_config_means_defaults(tmp_path, content):
    path = tmp_path / "c.toml"
    path.write_bytes(content)
    try:
        p, run = _load_and_validate(path)
    except ParameterError as e:  # a lone BOM may be refused, but cleanly
        assert content.startswith(b"\xef\xbb\xbf") and one_line(e)
        return
    assert p == Params() and run == {}


def test_utf8_bom_is_accepted_or_refused_cleanly(tmp_path):
    path = tmp_path / "c.toml"
    path.write_bytes(b"\xef\xbb\xbfL = 8\n")
    try:
        p, _ = _load_and_validate(path)
    except ParameterError as e:
        assert one_line(e)
    else:
        assert p.L == 8


def _unreadable(tmp: Path) -> Path:
    p = tmp / "locked.toml"
    p.write_text("L = 8\n")
    p.chmod(0)
    return p


def _read_fails_even_as_root(tmp: Path) -> Path:
    """A file that opens but whose read fails (EIO), whoever reads it."""
    path = Path("/proc/self/mem")  # reading at offset 0 (unmapped) is an I/O error
    if not path.exists():
        pytest.skip("needs Linux's /proc/self/mem for a read that fails as root")
    return path


def _through_a_file(tmp: Path) -> Path:
    (tmp / "plain").write_text("L = 8\n")
    return tmp / "plain" / "c.toml"


def _dangling_link(tmp: Path) -> Path:
    (tmp / "dangling.toml").symlink_to(tmp / "nowhere.toml")
    return tmp / "dangling.toml"


def _link_loop(tmp: Path) -> Path:
    (tmp / "a.toml").symlink_to(tmp / "b.toml")
    (tmp / "b.toml").symlink_to(tmp / "a.toml")
    return tmp / "a.toml"


@pytest.mark.parametrize("make,needle", [
    (lambda t: t, "is a directory"),
    (lambda t: t / "x" / "..", "does not exist"),
    (_through_a_file, "Not a directory"),
    (_dangling_link, "does not exist"),
    (_link_loop, "cannot read config file"),
    (lambda t: t / ("n" * 300 + ".toml"), "cannot read config file"),
    (_unreadable, "cannot read config file"),
    (_read_fails_even_as_root, "cannot read config file /proc/self/mem: Input/output error"),
], ids=["directory", "missing-dir-dotdot", "path-through-a-file", "dangling-symlink",
        "symlink-loop", "name-too-long", "chmod-000", "read-error-eio"])
def test_config_path_that_cannot_be_read(tmp_path, make, needle):
    path = make(tmp_path)
    if path.name == "locked.toml" and os.access(path, os.R_OK):
        # Root (how CI runs) reads a chmod 000 file: it is then a config like
        # any other. The read failure root cannot bypass is read-error-eio.
        assert load_config(path) == ({"L": 8}, {})
        return
    with pytest.raises(ParameterError) as e:
        load_config(path)
    assert one_line(e.value) and needle in str(e.value), str(e.value)


def test_dev_null_config_means_defaults():
    model, run = load_config("/dev/null")
    assert Params.from_dict(model) == Params() and run == {}


# Random TOML documents (valid or not) built from TOML's own syntax.

def _q(s: str) -> str:
    """A TOML basic string (control characters and DEL escaped)."""
    return '"' + "".join(c if c >= " " and c not in '"\\\x7f' else f"\\u{ord(c):04x}"
                         for c in s) + '"'


KEY = st.one_of(
    st.sampled_from(names() + list(RUN_OPTIONS) + list(PROVENANCE)
                    + ["run", "foo", "gamma.x", "run.movie", "run.bogus", "run.run", "L.L"]),
    st.text(max_size=4).map(_q),
)
SCALAR = st.one_of(
    st.integers(-(2**63), 2**63 - 1).map(str), st.floats().map(repr),
    st.sampled_from(["true", "false", "0x10", "0o17", "0b101", "1_000", "+inf", "-nan",
                     "1979-05-27T07:32:00Z", "07:32:00", "'lit'", '""', "7", "8", "0.5"]),
    st.text(max_size=5).map(_q), st.dates().map(dt.date.isoformat),
)
VALUE = st.recursive(SCALAR, lambda inner: st.one_of(
    st.lists(inner, max_size=3).map(lambda xs: "[" + ", ".join(xs) + "]"),
    st.lists(st.tuples(KEY, inner), max_size=3).map(
        lambda kv: "{" + ", ".join(f"{k} = {v}" for k, v in kv) + "}")), max_leaves=6)
LINE = st.one_of(
    st.tuples(KEY, VALUE).map(lambda kv: f"{kv[0]} = {kv[1]}"),
    st.sampled_from(["[run]", "[run]", "[gamma]", "[run.sub]", "[[run]]", "[L]", '["run"]',
                     "[x.y]", "# comment", "", "[run", "L =", "= 8", "L = 8 = 9"]),
)
RANDOM_DOCUMENT = st.lists(LINE, max_size=8).map("\n".join)
# A valid config with a few random lines appended (often duplicates: invalid TOML).
NEAR_VALID_DOCUMENT = st.tuples(VALID_KWARGS, st.lists(LINE, max_size=2)).map(
    lambda t: "\n".join([f"{k} = {str(v).lower() if isinstance(v, bool) else repr(v)}"
                         for k, v in t[0].items()] + t[1]))
DOCUMENT = st.one_of(RANDOM_DOCUMENT, NEAR_VALID_DOCUMENT)


def _cli_options(path: Path):
    args = cli.build_parser().parse_args(["run", "--config", str(path)])
    return cli._params_and_options(args)


@FAST
@given(text=DOCUMENT)
def test_random_toml_document(text, scratch):
    path = scratch / "random.toml"
    path.write_text(text, encoding="utf-8")
    try:
        params, opts = _cli_options(path)
    except UserError as e:
        event("rejected")
        assert one_line(e), str(e)
        return
    event("accepted")
    assert isinstance(params, Params)
    for name in ("frame_every", "checkpoint_every"):  # threads, arch, movie: run_job checks
        v = getattr(opts, name)
        assert v is None or type(v) is int, (name, v)


@FAST
@given(raw=st.one_of(st.binary(max_size=80),
                     st.text(max_size=40).map(lambda s: s.encode("utf-8")),
                     st.tuples(st.sampled_from([b"L = 8\n", b"[run]\n", b"gamma = "]),
                               st.binary(max_size=20)).map(b"".join)))
def test_random_bytes_as_config(raw, scratch):
    path = scratch / "bytes.toml"
    path.write_bytes(raw)
    try:
        _load_and_validate(path)
    except ParameterError as e:
        assert one_line(e), str(e)


@FAST
@given(data=st.dictionaries(st.sampled_from(names() + ["run", "zz"]),
                            st.one_of(st.integers(), st.floats(), st.text(max_size=3),
                                      st.none(), st.dictionaries(st.text(max_size=3),
                                                                 st.integers(), max_size=2)),
                            max_size=5))
def test_split_config_of_any_mapping(data):
    assume(not (isinstance(data.get("run"), dict)
                and any(not one_line(k) for k in data["run"])))
    try:
        model, _run = split_config(data)
        Params.from_dict(model)
    except ParameterError as e:
        assert one_line(e), str(e)


@pytest.mark.parametrize("value", ["5", "['a']", "{a = 1}", "1979-05-27"])
def test_bug_non_string_out_in_config(tmp_path, value):
    path = tmp_path / "c.toml"
    path.write_text(f"L = 8\n[run]\nout = {value}\n")
    with pytest.raises(UserError):
        _cli_options(path)


def test_bug_non_bool_quiet_in_config(tmp_path):
    path = tmp_path / "c.toml"
    path.write_text('L = 8\n[run]\nquiet = "false"\n')
    with pytest.raises(UserError):
        _cli_options(path)


# ---- checkpoints handed to resume ---------------------------------------------------------

def _npz(path: Path, **arrays) -> None:
    with path.open("wb") as f:
        np.savez(f, **arrays)


def _zip_without_keys(path: Path) -> None:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("readme.txt", "not a checkpoint")


def _crafted(path: Path, ptoml: str) -> None:
    nq = np.zeros((8, 8), np.int32)
    _npz(path, nq=nq, k=np.int64(0), params_toml=ptoml, version="0", arch="cpu",
         format=np.int64(ckpt.FORMAT), sha256=ckpt._digest(nq, 0, ptoml, "0", "cpu"))


@pytest.mark.parametrize("make,needle", [
    (lambda p: p.write_bytes(b""), "truncated or corrupt"),
    (lambda p: p.write_bytes(BINARY), "truncated or corrupt"),
    (_zip_without_keys, "truncated or corrupt"),
    (lambda p: _npz(p, format=np.int64(ckpt.FORMAT), nq=np.array([None], dtype=object)),
     "truncated or corrupt"),
    (lambda p: _npz(p, format=np.int64(99)), "format 99"),
    (lambda p: p.mkdir(), "truncated or corrupt"),
    (lambda p: _crafted(p, "L = 3\n"), "L must be"),
    pytest.param(lambda p: _crafted(p, "L = [\n"), "not valid TOML"),
], ids=["empty", "binary", "zip-without-keys", "object-array", "wrong-format", "directory",
        "invalid-params", "invalid-toml"])
def test_bad_checkpoint_file(tmp_path, make, needle):
    path = tmp_path / "ckpt-0000000.npz"
    make(path)
    with pytest.raises(ckpt.CheckpointError if needle != "L must be" else UserError) as e:
        ckpt.load(path)
    assert one_line(e.value) and needle in str(e.value), str(e.value)


# ---- the command line: one subprocess per case, all at once ------------------------------

def _env(**extra: str) -> dict:
    return dict(os.environ, PYTHONPATH=str(ROOT), **extra)


def _tiheap(args: list[str], cwd: Path, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "tiheap", *args], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen)


# (id, args, needle in the one stderr line); files named with @NAME are made in setup.
CLI_BAD = [
    ("dt-0", ["--dt", "0"], "dt (flight time step"),
    ("dt-too-big", ["--dt", "0.1"], "dt must be <="),
    ("nu-negative", ["--nu", "-1"], "nu (lateral coupling)"),
    ("nu-dt-unstable", ["--nu", "20"], "nu*dt"),
    ("eta-unstable", ["--eta", "3"], "eta*avalanche_dt"),
    ("avalanche-dt-0", ["--avalanche-dt", "0"], "eta*avalanche_dt"),
    ("theta-c-2", ["--theta-c", "2"], "theta_c"),
    ("theta-c-neg", ["--theta-c", "-0.5"], "theta_c"),
    ("cutoff-2", ["--cutoff", "2"], "cutoff must be <= 1"),
    ("cutoff-tiny", ["--cutoff", "0.0005"], "cutoff must be >= 0.001"),
    ("n0sq-eq-n1sq", ["--n0sq", "1", "--n1sq", "1"], "n0sq must be < n1sq"),
    ("n1sq-negative", ["--n1sq", "-1"], "n1sq"),
    ("max-sweeps-0", ["--max-sweeps", "0"], "max_sweeps"),
    ("max-flight-time-0", ["--max-flight-time", "0"], "max_flight_time"),
    ("L-46341", ["--L", "46341"], "L must be"),
    ("L-huge", ["--L", "9" * 30], "L must be"),
    ("seed-2^32", ["--seed", "4294967296"], "seed"),
    ("nbar-huge", ["--nbar", "1e30"], "nbar is too large"),
    ("gamma-hop-range", ["--gamma", "1e5"], "hop range"),
    ("delta-nan", ["--delta", "nan"], "finite"),
    ("frame-every-neg", ["--frame-every", "-3"], "frame_every"),
    ("checkpoint-every-0", ["--checkpoint-every", "0"], "checkpoint_every"),
    ("threads-neg", ["--threads", "-1"], "threads"),
    ("movie-avi", ["--movie", "avi"], "invalid choice"),
    ("L-float", ["--L", "8.5"], "expected an integer"),
    ("L-exponent", ["--L", "1e3"], "expected an integer"),
    ("gamma-hex", ["--gamma", "0x10"], "expected a number"),
    ("shakes-empty", ["--shakes="], "expected an integer"),
    ("gamma-missing-value", ["--gamma"], "expected one argument"),
    ("unknown-flag", ["--no-such-flag"], "unrecognized arguments"),
    ("grain-diameter-0", ["--grain-diameter", "0"], "grain diameter"),
    ("grain-diameter-neg", ["--grain-diameter", "-1"], "grain diameter"),
    ("grain-diameter-nan", ["--grain-diameter", "nan"], "grain diameter"),
    ("config-directory", ["--config", "@dir"], "is a directory"),
    ("config-duplicate-key", ["--config", "@dup.toml"], "not valid TOML"),
    ("config-binary", ["--config", "@binary.toml"], "not UTF-8"),
    ("config-through-file", ["--config", "@plain/c.toml"], "Not a directory"),
    ("config-movie-int", ["--config", "@movie.toml"], "movie must be gif, mp4 or none"),
    ("config-threads-str", ["--config", "@threads.toml"], "threads must be a positive"),
    ("config-dev-zero", ["--config", "/dev/zero"], "larger than"),  # endless: read is capped
    ("config-huge", ["--config", "@huge.toml"], "larger than"),
    ("out-under-proc", ["--out", "/proc/self/hostile/run"], "is not writable"),
    ("out-under-dev-null", ["--out", "/dev/null/run"], "is not writable"),
    ("resume-bad-params", ["resume", "@badrun"], "not valid TOML"),
    ("resume-no-checkpoint", ["resume", "@okrun"], "no checkpoint"),
    ("resume-shakes-garbage", ["resume", "@okrun", "--shakes", "x"], "expected an integer"),
    pytest.param("gamma-1e308", ["--gamma", "1e308"], "gamma"),
    pytest.param("config-huge-int", ["--config", "@hugeint.toml"], "gamma"),
    pytest.param("config-deep", ["--config", "@deep.toml"], "TOML"),
    pytest.param("config-run-key-newline", ["--config", "@nlkey.toml"], "unknown key"),
    pytest.param("config-out-int", ["--config", "@outint.toml"], "out"),
]
CLI_FILES = {
    "dup.toml": b"L = 8\nL = 9\n", "binary.toml": BINARY, "movie.toml": b"L = 8\nmovie = 5\n",
    "threads.toml": b"L = 8\n[run]\nthreads = 'two'\n", "hugeint.toml": b"gamma = 1" + b"0" * 400,
    "deep.toml": DEEP, "nlkey.toml": b"[run]\n\"bo\\ngus\" = 1\n",
    "outint.toml": b"L = 8\n[run]\nout = 5\n", "plain": b"L = 8\n",
    "badrun/params.toml": b"L = [\n", "okrun/params.toml": b"L = 8\nshakes = 2\n",
    "huge.toml": b"# x\n" * 300_000,
}
CLI_BASE = ["--L", "8", "--shakes", "1", "--quiet"]
# Mid-run write failures: RLIMIT_FSIZE (EFBIG) at two sizes, and a full tmpfs.
FSIZE_PARAMS = 1000  # below params.toml (~1.4 kB): its first write fails
FSIZE_FRAMES = 2500  # above params.toml, series.csv, final.npz; below a PNG frame (~3 kB)
TMPFS_FREE = 16384  # params, series, timing and one snapshot fit, the second does not


def _fsize_limit(n: int):
    def pre() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (n, n))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    return pre


def _private_taichi_cache(dest: Path) -> str:
    """A copy of Taichi's kernel cache: warm, and safe from a child's truncated writes."""
    src = Path(os.environ.get("TI_OFFLINE_CACHE_FILE_PATH")
               or Path.home() / ".cache" / "taichi" / "ticache")
    try:
        shutil.copytree(src, dest)
    except OSError:
        dest.mkdir(parents=True, exist_ok=True)
    return str(dest)


def _mount_tmpfs(where: Path) -> bool:
    where.mkdir()
    try:
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(where)],
                           capture_output=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return False
    if r.returncode != 0:
        return False  # not root, or the sandbox forbids mounts: that case is skipped
    st_ = os.statvfs(where)
    (where / "filler").write_bytes(b"\0" * max(0, st_.f_bavail * st_.f_frsize - TMPFS_FREE))
    return True


@pytest.fixture(scope="module")
def cli_runs(tmp_path_factory):
    """Start every CLI case (and the three mid-run failures) at once; wait for all."""
    base = tmp_path_factory.mktemp("cli")
    (base / "dir").mkdir()
    for name, content in CLI_FILES.items():
        (base / name).parent.mkdir(parents=True, exist_ok=True)
        (base / name).write_bytes(content)
    procs: dict[str, tuple[subprocess.Popen, Path, Path]] = {}
    heavy = base / "heavy"
    heavy.mkdir()
    tiny = ["--L", "8", "--shakes", "3", "--movie", "none"]
    for tag, n in (("efbig-params", FSIZE_PARAMS), ("efbig-frames", FSIZE_FRAMES)):
        env = _env(TI_OFFLINE_CACHE_FILE_PATH=_private_taichi_cache(heavy / f"ti-{tag}"))
        out = heavy / tag
        procs[tag] = (_tiheap([*tiny, "--out", str(out)], heavy, env=env,
                              preexec_fn=_fsize_limit(n)), out, heavy)
    mnt = heavy / "tmpfs"
    mounted = _mount_tmpfs(mnt)
    if mounted:
        out = mnt / "run"
        env = _env(TI_OFFLINE_CACHE_FILE_PATH=_private_taichi_cache(heavy / "ti-tmpfs"))
        procs["tmpfs-full"] = (_tiheap([*tiny, "--out", str(out)], heavy, env=env), out, heavy)

    def snapshot(*dirs: str) -> dict[str, bytes]:
        return {str(f): f.read_bytes() for d in dirs for f in sorted((base / d).rglob("*"))}

    resume_dirs = snapshot("badrun", "okrun")

    def light(case) -> tuple[str, subprocess.CompletedProcess, Path]:
        cid, args, _needle = case.values if hasattr(case, "values") else case
        cwd = base / f"cwd-{cid}"
        cwd.mkdir()
        args = [str(base / a[1:]) if a.startswith("@") else a for a in args]
        if args[0] == "resume":
            full = args
        elif "--out" in args or cid == "config-out-int":  # that one must use the config's out
            full = [*CLI_BASE, *args]
        else:
            full = [*CLI_BASE, "--out", str(cwd / "out"), *args]
        r = subprocess.run([sys.executable, "-m", "tiheap", *full], cwd=cwd, env=_env(),
                           capture_output=True, text=True, timeout=300)
        return cid, r, cwd

    with ThreadPoolExecutor(max_workers=4) as pool:
        results = {cid: (r, cwd, None) for cid, r, cwd in pool.map(light, CLI_BAD)}
    for tag, (p, out, cwd) in procs.items():
        try:
            so, se = p.communicate(timeout=300)
        except subprocess.TimeoutExpired:
            p.kill()
            so, se = p.communicate()
        results[tag] = (subprocess.CompletedProcess(p.args, p.returncode, so, se), cwd, out)
    results["resume dirs"] = (resume_dirs == snapshot("badrun", "okrun"), None, None)
    yield results
    if mounted:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def _check_one_line_exit_2(r: subprocess.CompletedProcess, needle: str) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr[-2000:]
    assert needle in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("cid,args,needle", CLI_BAD,
                         ids=[c.values[0] if hasattr(c, "values") else c[0] for c in CLI_BAD])
def test_cli_bad_input(cli_runs, cid, args, needle):
    r, cwd, _ = cli_runs[cid]
    _check_one_line_exit_2(r, needle)
    assert list(cwd.iterdir()) == [], "a run that refused to start must write nothing"
    for a in args:
        if a.startswith(("/proc/", "/dev/null/")):
            assert not Path(a).exists()


def test_cli_resume_refusal_changes_nothing(cli_runs):
    assert cli_runs["resume dirs"][0], "a refused resume modified the run directory"


def _no_tmp_leftovers(out: Path) -> None:
    left = [p.name for p in out.rglob("*") if ".tmp" in p.name]
    assert not left, f"temporary files left behind: {left}"


def test_efbig_on_params_toml_is_one_line(cli_runs):
    r, _cwd, _out = cli_runs["efbig-params"]
    _check_one_line_exit_2(r, "cannot write outputs")


def test_efbig_on_params_toml_leaves_no_truncated_file(cli_runs):
    _r, _cwd, out = cli_runs["efbig-params"]
    if (out / "params.toml").exists():
        try:
            data = tomllib.loads((out / "params.toml").read_text())
        except tomllib.TOMLDecodeError as e:
            raise AssertionError(f"params.toml left truncated: {e}") from None
        assert "run" in data, "params.toml left truncated"


def test_efbig_on_a_frame_is_one_line(cli_runs):
    r, _cwd, out = cli_runs["efbig-frames"]
    _check_one_line_exit_2(r, "cannot write outputs")
    for png in (out / "frames").glob("*.png"):
        assert png.read_bytes()[-8:-4] == b"IEND", f"truncated frame {png.name}"


def test_full_disk_mid_run_is_one_line(cli_runs):
    if "tmpfs-full" not in cli_runs:
        pytest.skip("cannot mount a tmpfs here")
    r, _cwd, out = cli_runs["tmpfs-full"]
    _check_one_line_exit_2(r, "cannot write outputs")
    _no_tmp_leftovers(out)
