"""The State pool is bounded (#19 item 7): released States beyond POOL_BYTES
are evicted, least recently released first, and eviction gives their Taichi
memory back (a State's fields live in SNode trees of its own).

Each test runs in a fresh interpreter: eviction destroys SNode trees, which
makes Taichi recompile every kernel, and the resident-memory reading needs a
process of its own."""

import subprocess
import sys
import textwrap

import pytest


def _run(code: str) -> str:
    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_pool_evicts_oldest_beyond_its_budget_and_keeps_the_last():
    out = _run("""
        from tiheap import backend
        backend.init("cpu", threads=1)
        from tiheap import state as S

        a, b, c = S.acquire(16), S.acquire(24), S.acquire(32)
        S.POOL_BYTES = S.nbytes(b) + S.nbytes(c)  # room for the two newest
        for s in (a, b, c):
            S.release(s)
        assert S._pool == [b, c], S._pool
        assert a._trees == [] and all(not t.destroyed for t in b._trees + c._trees)
        assert S.acquire(24) is b and S.acquire(16) is not a  # b reused, a rebuilt
        S.POOL_BYTES = 0  # the one just released always stays
        S.release(b)
        assert S._pool == [b] and c._trees == []
        print("ok")
        """)
    assert out.split()[-1] == "ok"


@pytest.mark.slow  # six lattices built and evicted (~25 s); the order and reuse tests stay
def test_evicted_memory_is_given_back_and_runs_after_eviction_keep_their_bits():
    """Six States of ~50 MB each, released with no budget: resident memory
    grows by about one or two of them, not six (without trees of their own Taichi
    never frees them). A run before and after the evictions (which clear every
    compiled kernel) gives the same records."""
    out = _run("""
        from tiheap import backend
        backend.init("cpu", threads=1)
        from tiheap import state as S
        from tiheap.params import Params
        from tiheap.simulation import Simulation

        def rss_mb():
            return int(open("/proc/self/statm").read().split()[1]) * 4096 / 2**20

        def records():
            with Simulation(Params(L=16, gamma=3.0, nbar=1.0, seed=5, shakes=3)) as sim:
                return [r.as_dict() | {"wall_s": 0} for r in sim.run()]

        before = records()
        S.POOL_BYTES = 0
        one = None
        base = rss_mb()
        for L in (520, 528, 536, 544, 552, 560):
            s = S.acquire(L, R=4)
            s.nq.fill(1)  # touch the memory
            one = one or S.nbytes(s) / 2**20
            S.release(s)
        grown = rss_mb() - base
        assert len(S._pool) == 1
        after = records()
        print(round(one), round(grown), before == after)
        """)
    one, grown, same = out.split()[-3:]
    assert same == "True"
    assert int(one) > 40
    assert int(grown) < 3 * int(one), (one, grown)
