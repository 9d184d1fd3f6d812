"""The bench's bitwise check against the NumPy reference lives here (#20
item 5): the reference is the tests' oracle and an installed tiheap has no
tests/, so the bench no longer loads it by file path; this test gives it the
reference and checks that the bench's run gives the reference's bits."""

import inspect

import reference as ref

from tiheap import bench


def test_the_bench_run_gives_the_references_bits():
    rr = bench.reference_ratio(8, 2, ref)
    assert rr["same_result"] is True, rr
    assert rr["L"] == 8 and rr["shakes"] == 2
    assert rr["tiheap_s_per_shake"] > 0 and rr["reference_s_per_shake"] > 0


def test_the_bench_loads_nothing_from_tests():
    src = inspect.getsource(bench)
    assert "spec_from_file_location" not in src and '"tests"' not in src
