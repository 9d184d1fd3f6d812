"""scripts/import_graph.py: the package's imports point one way (no Taichi; fast)."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "import_graph.py"


def _load():
    spec = importlib.util.spec_from_file_location("import_graph", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _package(root: Path, files: dict[str, str]) -> Path:
    pkg = root / "tiheap"
    for name, text in files.items():
        path = pkg / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return pkg


def test_finds_cycles_and_upward_and_sideways_arrows(tmp_path):
    g = _load()
    pkg = _package(tmp_path, {
        "__init__.py": "from .params import Params\n",
        "errors.py": "",
        "params.py": "from .errors import E\n"
                     "def f():\n    from .simulation import Simulation  # lazy: still counts\n",
        "simulation.py": "from typing import TYPE_CHECKING\nfrom . import params\n"
                         "if TYPE_CHECKING:\n    from .job import X  # annotations count too\n",
        "job.py": "",
        "output/__init__.py": "",
        "output/a.py": "from ..baselines import b\nfrom . import c\n",
        "output/c.py": "from .a import x\n",
        "baselines/__init__.py": "",
        "baselines/b.py": "import tiheap.errors\n",
    })
    mods = g.module_graph(pkg)
    assert mods["tiheap.params"] == {"tiheap.errors", "tiheap.simulation"}
    assert mods["tiheap.simulation"] == {"tiheap.job", "tiheap.params"}  # TYPE_CHECKING counts
    assert mods["tiheap.output.a"] == {"tiheap.baselines.b", "tiheap.output.c"}
    assert mods["tiheap.baselines.b"] == {"tiheap.errors"}
    assert g.cycles(mods) == [["tiheap.output.a", "tiheap.output.c"],
                              ["tiheap.params", "tiheap.simulation"]]
    up, side, unplaced = g.arrows(mods)
    assert up == ["params (floor 2) -> simulation (floor 5): tiheap.params imports "
                  "tiheap.simulation",
                  "simulation (floor 5) -> job (floor 9): tiheap.simulation imports tiheap.job"]
    assert side == ["output -> baselines (both floor 7): tiheap.output.a imports "
                    "tiheap.baselines.b"]
    assert unplaced == []
    text, ok = g.report(pkg)
    assert not ok and "NOT OK" in text and "upward arrows: 2" in text


def test_a_new_unit_must_be_given_a_floor(tmp_path):
    g = _load()
    pkg = _package(tmp_path, {"__init__.py": "", "gadget.py": "from . import errors\n",
                              "errors.py": ""})
    assert g.arrows(g.module_graph(pkg))[2] == ["gadget"]


def test_the_package_graph():
    """The script runs on the repository in well under a second and finds no
    cycle and no upward or sideways arrow anywhere in the package."""
    r = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "floors, low to high" in r.stdout and "unit cycles: none" in r.stdout
    g = _load()
    mods = g.module_graph(REPO / "tiheap")
    up, side, unplaced = g.arrows(mods)
    assert up == [] and side == [] and unplaced == []
    # The callback protocol names the loop by a Protocol, not by importing it
    # (it did under TYPE_CHECKING: a cycle with simulation, which imports it).
    assert "tiheap.simulation" not in mods["tiheap.callbacks"]
    assert g.cycles(mods) == []


def test_a_type_checking_import_can_make_a_cycle(tmp_path):
    g = _load()
    pkg = _package(tmp_path, {
        "__init__.py": "", "errors.py": "",
        "callbacks.py": "from typing import TYPE_CHECKING\n"
                        "if TYPE_CHECKING:\n    from .simulation import Simulation\n",
        "simulation.py": "from .callbacks import Callback\n",
    })
    mods = g.module_graph(pkg)
    assert g.cycles(mods) == [["tiheap.callbacks", "tiheap.simulation"]]
