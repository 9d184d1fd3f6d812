"""The model options (Params.hop_rounding, Params.launch_hops): readings that
MODEL.md leaves open, today's reading the default.

* At their defaults nothing a run writes or hashes changes: params.toml, the
  run-id hash of a sweep store, checkpoints (a store or run made before the
  options existed stays resumable). The hashes below were measured with the
  code of git c5b43de, before the options existed.
* With a non-default value the Taichi kernels equal tests/reference.py bit for
  bit (scatter, the launch, every RK4 step in each schedule, whole shakes) and
  conserve mass exactly. The default is covered by tests/test_reference.py.
"""

import numpy as np
import pytest
import reference as ref
import taichi as ti
from conftest import (
    SCHEDULES,
    assert_same_fields,
    put,
    reference_fields,
    scatter_all,
    set_replica,
    small_params,
    state_fields,
)

from tiheap import cli
from tiheap.errors import ParameterError, UserError
from tiheap.kernels import flight, hop, observe
from tiheap.params import OPTION_DEFAULTS, Params, load_config, to_toml
from tiheap.simulation import Simulation
from tiheap.sweep.spec import params_hash, parse_spec, run_id

# params_hash(...) as tiheap at git c5b43de (before the options) computed it:
#   .venv/bin/python -c "from tiheap.params import Params;
#     from tiheap.sweep.spec import params_hash; print(params_hash(Params()))"
HASH_DEFAULT_AT_C5B43DE = "e145bbde91"
#   ... params_hash(Params(L=64, gamma=10.0, seed=3, shakes=60))
HASH_SMALL_AT_C5B43DE = "12cc829f7c"
#: c5b43de's default avalanche step (issue #26 halved it; the hash of the new
#: default rightly differs, so that stores of the two numerics never mix).
AT_C5B43DE = dict(avalanche_dt=0.1)

NON_DEFAULT = [dict(hop_rounding="nearest"), dict(launch_hops=False),
               dict(hop_rounding="nearest", launch_hops=False)]


# ---- parameters: the default reads and hashes as before ---------------------------------


def test_default_hash_and_params_toml_unchanged():
    assert params_hash(Params(**AT_C5B43DE)) == HASH_DEFAULT_AT_C5B43DE
    assert params_hash(Params()) != HASH_DEFAULT_AT_C5B43DE
    p = Params(L=64, gamma=10.0, seed=3, shakes=60, **AT_C5B43DE)
    assert params_hash(p) == HASH_SMALL_AT_C5B43DE
    assert run_id(p, {"gamma": 10.0, "seed": 3}) == f"gamma=10_seed=3-{HASH_SMALL_AT_C5B43DE}"
    # Written explicitly at their defaults, the options change nothing either.
    assert params_hash(p.replace(**OPTION_DEFAULTS)) == HASH_SMALL_AT_C5B43DE
    d = Params().to_dict()
    assert not set(OPTION_DEFAULTS) & set(d)
    assert not any(name in to_toml(Params()) for name in OPTION_DEFAULTS)
    # A dict or params.toml of before the options loads as the default model.
    assert Params.from_dict(d) == Params()
    assert Params().to_dict(full=True) == {**d, **OPTION_DEFAULTS}


@pytest.mark.parametrize("kw", NON_DEFAULT)
def test_non_default_option_is_hashed_and_written(kw, tmp_path):
    p = Params(**kw)
    assert params_hash(p) != HASH_DEFAULT_AT_C5B43DE
    assert {k: p.to_dict()[k] for k in kw} == kw
    path = tmp_path / "params.toml"
    path.write_text(to_toml(p))
    model, _ = load_config(path)
    assert Params.from_dict(model) == p
    assert params_hash(Params.from_dict(model)) == params_hash(p)


def test_hash_of_each_option_differs():
    hashes = {params_hash(Params(**kw, **AT_C5B43DE)) for kw in NON_DEFAULT}
    assert len(hashes) == len(NON_DEFAULT) and HASH_DEFAULT_AT_C5B43DE not in hashes


@pytest.mark.parametrize("kw,needle", [
    (dict(hop_rounding="round"), "hop_rounding"), (dict(hop_rounding=1), "hop_rounding"),
    (dict(hop_rounding=None), "truncate"), (dict(launch_hops=1), "true or false"),
    (dict(launch_hops="false"), "launch_hops"), (dict(launch_hops=None), "launch_hops"),
])
def test_bad_option_is_one_line(kw, needle):
    with pytest.raises(ParameterError, match=needle) as e:
        Params(**kw)
    assert len(str(e.value).splitlines()) == 1


def test_hop_rounding_is_normalised():
    assert Params(hop_rounding=" Nearest") == Params(hop_rounding="nearest")
    assert params_hash(Params(hop_rounding="TRUNCATE", **AT_C5B43DE)) == HASH_DEFAULT_AT_C5B43DE


def test_cli_flags():
    def params_of(*argv):
        return cli._params_and_options(cli.build_parser().parse_args(["run", *argv]))[0]

    assert params_of() == Params()
    assert params_of("--hop-rounding", "nearest").hop_rounding == "nearest"
    assert params_of("--no-launch-hops").launch_hops is False
    assert params_of("--launch-hops") == Params()
    with pytest.raises(SystemExit):
        cli.build_parser().parse_args(["run", "--hop-rounding", "round"])


def test_sweep_takes_options_in_base_not_as_axes():
    spec = parse_spec({"base": {"L": 8, "hop_rounding": "nearest", "launch_hops": False},
                       "axes": {"seeds": 2}})
    runs = spec.runs()
    assert all(r.params.hop_rounding == "nearest" and not r.params.launch_hops for r in runs)
    default = parse_spec({"base": {"L": 8}, "axes": {"seeds": 2}}).runs()
    assert {r.run_id for r in runs}.isdisjoint(r.run_id for r in default)
    with pytest.raises(UserError, match=r"\[base\]"):
        parse_spec({"axes": {"hop_rounding": ["truncate", "nearest"]}})


# ---- kernels against the reference ------------------------------------------------------


@ti.kernel
def _nearest_kernel(x: ti.types.ndarray(dtype=ti.f32, ndim=1),
                    out: ti.types.ndarray(dtype=ti.i32, ndim=1)):
    for t in range(x.shape[0]):
        out[t] = hop._nearest(x[t], ti.cast(x[t], ti.i32))


def test_nearest_rounding_bitwise():
    f = np.float32
    edge = [0.0, -0.0, 0.5, -0.5, 1.5, -1.5, 2.5, -2.5, np.nextafter(f(0.5), f(0)),
            np.nextafter(f(0.5), f(1)), np.nextafter(f(-0.5), f(0)), 0.49999997, 0.99999994,
            -0.99999994, 1e-30, 8388607.5, -8388607.5, 16777216.0, 3e7, -3e7]
    gen = np.random.default_rng(7)
    x = np.concatenate([np.array(edge, f), gen.uniform(-50, 50, 20000).astype(f),
                        (gen.integers(-200, 200, 2000) + 0.5).astype(f)])
    out = np.zeros(x.size, np.int32)
    _nearest_kernel(x, out)
    want = np.array([ref.round_nearest(v) for v in x], np.int32)
    np.testing.assert_array_equal(out, want)
    # The nearest integer (float64 arithmetic is exact here), halves away from zero.
    exact = np.where(x >= 0, np.floor(x.astype(np.float64) + 0.5),
                     -np.floor(-x.astype(np.float64) + 0.5)).astype(np.int64)
    np.testing.assert_array_equal(want, exact)


def test_scatter_nearest_bitwise(pooled_state):
    """As test_reference's scatter test, with hop_rounding = "nearest": ranges
    from below half a site to many times L."""
    L, seed, shake = 12, 99, 5
    s = pooled_state(L)
    s.set_options(hop_nearest=True)
    gen = np.random.default_rng(4)
    nq0 = gen.integers(0, 3 * ref.Q, (L, L))
    pend = gen.integers(0, 4 * ref.Q, (L, L))
    pend[gen.random((L, L)) < 0.3] = 0
    pend[0, 0] = 2 * ref.Q
    rmax = np.exp(gen.uniform(np.log(0.3), np.log(500.0), (L, L))).astype(np.float32)
    rmax[1, :] = np.float32(0.9)  # truncation keeps every packet; rounding moves some
    pend[1, :] = 3 * ref.Q + 5
    nb = gen.integers(1, 6, (L, L))
    put(s.nq, nq0.astype(np.int32))
    put(s.row_hops, np.zeros(L, np.int32))
    scatter_all(s, seed, shake, pend, rmax, nb - 1)

    want = nq0.copy()
    trunc = nq0.copy()
    hops = hops_trunc = 0
    for i in range(L):
        for j in range(L):
            if pend[i, j] > 0:
                K = ref.hop_key(seed, shake, i * L + j, int(nb[i, j]) - 1)
                hops += ref.scatter_site(want, i, j, int(pend[i, j]), rmax[i, j], K, True)
                hops_trunc += ref.scatter_site(trunc, i, j, int(pend[i, j]), rmax[i, j], K)
    np.testing.assert_array_equal(s.nq.to_numpy()[0], want)
    assert int(s.row_hops.to_numpy()[0].sum()) == hops
    assert want.sum() == nq0.sum() + pend.sum()
    assert hops > hops_trunc and not np.array_equal(want, trunc)
    row1 = np.zeros_like(nq0)
    for j in range(L):
        K = ref.hop_key(seed, shake, L + j, int(nb[1, j]) - 1)
        assert ref.scatter_site(row1, 1, j, int(pend[1, j]), rmax[1, j], K) == 0


def f32_bits(x) -> int:
    return int(np.float32(x).view(np.uint32))


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("kw", NON_DEFAULT)
def test_flight_trajectory_bitwise(kw, schedule, pooled_state):
    """Launch and every RK4 step of each schedule equal the reference with the option."""
    p = small_params(L=12, gamma=11.0, delta=0.4, seed=5, **kw)
    s = pooled_state(p.L, schedule)
    kernel = {"rows": flight.steps_rows, "replicas": flight.steps_replicas,
              "sites": flight.steps_sites}[schedule]
    k = 1
    set_replica(s, p)
    observe.init_layer(s)
    s.set_options(p.hop_rounding == "nearest", p.launch_hops)
    layer = ref.Layer(s.nq.to_numpy()[0], p)
    nq0 = layer.nq.copy()
    flight.launch(s, k, p.xi, p.n0sq, p.n1sq)
    layer.launch(k)
    assert_same_fields(state_fields(s), reference_fields(layer), "after launch")
    if not p.launch_hops:  # the launch moved nothing and counted no bounce
        np.testing.assert_array_equal(layer.nq, nq0)
        assert layer.stats.bounces == layer.stats.hops == 0 and layer.flying.any()
        assert int(s.row_bounces.to_numpy().sum()) == 0 and s.rmax_max[0] == 0
    step = ended = 0
    while s.flying_count[0] > 0:
        assert step < 20000
        kernel(s, 2, step, *ref.step_args(p))
        for _ in range(4):
            if layer.flying.any():
                layer.step(step, k)
                ended = step + 1
            step += 1
        assert_same_fields(state_fields(s), reference_fields(layer), f"after step {step}")
        assert state_fields(s)["nq"].sum() == nq0.sum()
    st = layer.stats
    assert s.steps_needed[0] == ended
    assert int(s.row_bounces.to_numpy()[0].sum()) == st.bounces
    assert int(s.row_hops.to_numpy()[0].sum()) == st.hops
    assert f32_bits(s.t_settle[0]) == f32_bits(st.t_settle)
    assert f32_bits(s.rmax_max[0]) == f32_bits(st.rmax_max)
    assert st.hops > 0 and layer.nbounce.max() >= 2


@pytest.mark.parametrize("kw", NON_DEFAULT)
def test_shakes_bitwise_and_mass_exact(kw):
    """Whole shakes through Simulation equal the reference, mass exactly conserved,
    and differ from the default model's."""
    p = small_params(L=12, gamma=11.0, delta=0.4, seed=8, **kw)
    nq = ref.init_layer(p)
    nq_default = nq.copy()
    with Simulation(p) as sim:
        mass0 = int(sim.quanta().sum())
        for k in range(1, 4):
            sim.shake()
            nq, stats = ref.shake(nq, p, k)
            nq_default, _ = ref.shake(nq_default, p.replace(**OPTION_DEFAULTS), k)
            rec = sim.record
            np.testing.assert_array_equal(sim.quanta(), nq, err_msg=f"shake {k}")
            assert (rec.bounces, rec.hops, rec.sweeps, rec.flight_steps) == (
                stats.bounces, stats.hops, stats.sweeps, stats.steps)
            assert f32_bits(rec.flight_time) == f32_bits(stats.t_settle)
            assert f32_bits(rec.rmax_max) == f32_bits(stats.rmax_max)
            assert rec.mass_drift == 0 and int(sim.quanta().sum()) == mass0 == nq.sum()
    assert not np.array_equal(nq, nq_default)
    # The next user of the pooled State gets the default model again.
    q = small_params(L=12, gamma=11.0, delta=0.4, seed=8)
    with Simulation(q) as sim:
        sim.shake()
        np.testing.assert_array_equal(sim.quanta(), ref.shake(ref.init_layer(q), q, 1)[0])


def test_no_launch_hops_delays_depinning():
    """A uniform layer just above the mean-field threshold: with launch hops the
    launch moves mass; without them nothing moves, since the second rebound
    (alpha^2 gamma) is below Rmax = 1."""
    base = small_params(L=8, delta=0.0, nu=0.0)
    gamma = 1.05 * base.gamma_0()
    p = base.replace(gamma=gamma)
    _, on = ref.shake(ref.init_layer(p), p, 1)
    q = p.replace(launch_hops=False)
    nq0 = ref.init_layer(q)
    nq1, off = ref.shake(nq0, q, 1)
    assert on.hops > 0 and on.bounces == p.L**2
    assert off.hops == 0 and off.bounces == 0 and np.array_equal(nq1, nq0)
    assert p.xi * (p.alpha(1.0) ** 2 * gamma) ** 2 < 1.0 <= p.xi * (p.alpha(1.0) * gamma) ** 2
    # The threshold without launch hops is gamma_0 / alpha(nbar) (docs/model.md): above it
    # the second impact moves mass.
    r = q.replace(gamma=1.05 * base.gamma_0() / base.alpha(1.0))
    _, late = ref.shake(ref.init_layer(r), r, 1)
    assert late.hops > 0 and late.bounces == r.L**2
