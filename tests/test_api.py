"""The top-level names of the package: what `import tiheap` promises."""

import subprocess
import sys

import tiheap


def test_open_sweep_at_top_level_needs_no_taichi():
    """`tiheap.open_sweep` is the sweep reader, and getting it imports neither
    Taichi nor the kernels (a fresh interpreter: this one already has Taichi)."""
    code = ("import sys, tiheap; f = tiheap.open_sweep; "
            "print(f.__module__, 'taichi' in sys.modules, 'tiheap.kernels' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["tiheap.sweep.dataset", "False", "False"]


def test_lazy_names_are_the_classes_and_unknown_names_raise():
    from tiheap.batch import Batch
    from tiheap.simulation import Simulation
    from tiheap.sweep import open_sweep

    assert tiheap.Batch is Batch and tiheap.Simulation is Simulation
    assert tiheap.open_sweep is open_sweep
    assert set(tiheap.__all__) >= {"Batch", "Params", "Simulation", "init", "open_sweep"}
    try:
        tiheap.no_such_name  # noqa: B018
    except AttributeError as e:
        assert "no_such_name" in str(e)
    else:
        raise AssertionError("an unknown name did not raise AttributeError")


def test_old_names_warn_and_say_what_replaces_them():
    """PooledLattices (the loop's base before it owned the loop) still answers,
    with a DeprecationWarning naming ShakeLoop; other unknown names still raise."""
    import pytest

    from tiheap import simulation

    with pytest.warns(DeprecationWarning, match="use tiheap.simulation.ShakeLoop"):
        assert simulation.PooledLattices is simulation.ShakeLoop
    assert "PooledLattices" not in simulation.__all__
    with pytest.raises(AttributeError, match="no_such_name"):
        simulation.no_such_name  # noqa: B018


def test_bench_reference_L_warns_that_it_does_nothing(monkeypatch):
    """run_bench's reference_L (bench --reference-L) is deprecated: set, it warns
    and names where the reference check is now, before any bench work."""
    import pytest

    from tiheap import backend, bench

    class Stop(Exception):
        pass

    def stop(*args, **kwargs):
        raise Stop

    monkeypatch.setattr(backend, "init", stop)
    with pytest.warns(DeprecationWarning, match="tests/test_bench_reference.py"):
        with pytest.raises(Stop):
            bench.run_bench([8], 1, 1, "cpu", None, 32, None)
