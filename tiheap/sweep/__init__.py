"""Parameter sweeps: many runs on Dask distributed into one zarr store.

`load_spec` reads a sweep TOML, `run_sweep` runs it (resumably), and
`open_sweep` opens the store (or one run's directory) as an xarray Dataset.
The names are imported lazily so that `import tiheap.sweep` stays cheap and
reading results never pulls in Dask's scheduler or Taichi.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .dataset import open_sweep
    from .runner import SweepResult, run_sweep
    from .spec import SweepSpec, load_spec

__all__ = ["SweepResult", "SweepSpec", "load_spec", "open_sweep", "run_sweep"]

_HOME = {"load_spec": "spec", "SweepSpec": "spec", "open_sweep": "dataset",
         "run_sweep": "runner", "SweepResult": "runner"}


def __getattr__(name: str) -> Any:
    if name in _HOME:
        import importlib

        return getattr(importlib.import_module(f".{_HOME[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
