"""The matplotlib the figure modules share: pyplot on the Agg backend, and saving.

matplotlib is imported on first use (it takes about half a second), so
importing a figure module costs nothing until a figure is drawn.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["DPI", "pyplot", "save_figure"]

#: Resolution of every saved figure.
DPI = 110


def pyplot() -> Any:
    """matplotlib.pyplot, on the non-interactive Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig: Any, path: str | Path) -> Path:
    """Save `fig` as `path` (parent folders made; tight layout unless the
    figure has a layout engine already), close it and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fig.get_layout_engine() is None:
        fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    pyplot().close(fig)
    return path
