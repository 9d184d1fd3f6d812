"""tests/reference.py derives the kernels' scalars itself (#19 item 8), from
docs/model.md ("Parameters as the kernels see them"): they must equal
`KernelArgs.of`'s bit for bit, and the reference must not lean on it, so
that a wrong derivation in tiheap fails the reference tests instead of
passing them bit for bit."""

import dataclasses
import math

import numpy as np
import pytest
import reference as ref

from tiheap.kernels import args as kargs
from tiheap.kernels.args import KernelArgs
from tiheap.params import Params

#: Parameter sets whose derived numbers differ: angle, cutoff, avalanche rate
#: and step, time step and flight limit (ceil of a division that is not
#: exact), restitution, coupling, the model options.
CASES = [
    Params(L=8),
    Params(L=16, theta_c=math.pi / 5, cutoff=0.03, gamma=9.5, nbar=1.7, delta=0.3),
    Params(L=12, theta_c=0.41, eta=0.7, avalanche_dt=0.13, seed=7),
    Params(L=10, dt=0.03, max_flight_time=77.7, nu=0.9, xi=4.2, n0sq=0.3, n1sq=0.71),
    Params(L=8, theta_c=math.radians(33.7), cutoff=0.002, max_sweeps=1234,
           hop_rounding="nearest", launch_hops=False),
    Params(L=8, dt=0.0137, max_flight_time=1.0, theta_c=0.2, eta=2.5, avalanche_dt=0.05),
]


def _bits(v):
    return v.tobytes() if isinstance(v, np.floating) else v


@pytest.mark.parametrize("p", CASES, ids=range(len(CASES)))
def test_reference_scalars_equal_kernel_args_bit_for_bit(p: Params) -> None:
    mine = dataclasses.asdict(ref.kernel_args(p))
    theirs = dataclasses.asdict(KernelArgs.of(p))
    assert mine.keys() == theirs.keys()
    for name, v in theirs.items():
        assert type(mine[name]) is type(v), name
        assert _bits(mine[name]) == _bits(v), (name, mine[name], v)


def test_a_wrong_derivation_in_tiheap_is_caught(monkeypatch) -> None:
    """beta one float32 ulp off in KernelArgs.of: the comparison above fails,
    and the reference, which never calls KernelArgs.of, keeps its own."""
    p = CASES[1]
    right = KernelArgs.of(p)
    wrong = dataclasses.replace(right, beta=np.nextafter(right.beta, np.float32(np.inf)))
    monkeypatch.setattr(kargs.KernelArgs, "of", classmethod(lambda cls, q: wrong))
    assert ref.kernel_args(p).beta == right.beta != KernelArgs.of(p).beta


def test_the_reference_model_runs_without_kernel_args(monkeypatch) -> None:
    """A shake of the reference model on Params never consults KernelArgs.of."""
    def refuse(cls, q):
        raise AssertionError("tests/reference.py used KernelArgs.of")

    monkeypatch.setattr(kargs.KernelArgs, "of", classmethod(refuse))
    p = Params(L=8, gamma=6.0)
    nq = ref.init_layer(p)
    out, stats = ref.shake(nq, p, 1)
    assert out.sum() == nq.sum() and stats.steps > 0
