"""Strict JSON for every result file: undefined numbers are null, never NaN.

Other tools (jq, JavaScript, most JSON parsers) reject NaN and Infinity, so
`to_jsonable` turns every non-finite float into None, dataclasses into
dicts, tuples into lists and NumPy values into Python ones (and rounds
floats to a number of significant digits when asked), and
`dumps` and `write_json` write with `allow_nan=False` (a value that slipped
through is an error, not a silent NaN), `write_json` atomically; `loads`
reads JSON the same strict way (NaN or Infinity in the text is an error);
`as_json` is a value as strict JSON reads it back.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, is_dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .files import atomic_write

__all__ = ["as_json", "dumps", "loads", "to_jsonable", "write_json"]


def to_jsonable(obj: Any, digits: int | None = None) -> Any:
    """A structure of dict/list/str/int/float/bool/None with no NaN or
    infinity; with `digits`, every float rounded to that many significant
    digits (``float(f"{v:.{digits}g}")``)."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return to_jsonable(asdict(obj), digits)
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v, digits) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v, digits) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist(), digits)
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        if not math.isfinite(obj):
            return None
        return obj if digits is None else float(f"{obj:.{digits}g}")
    if isinstance(obj, Path):
        return str(obj)
    return obj


def dumps(obj: Any, indent: int | None = 1, **kw: Any) -> str:
    """`obj` as strict JSON text: non-finite numbers are null (`to_jsonable`)."""
    return json.dumps(to_jsonable(obj), indent=indent, allow_nan=False, **kw)


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"not strict JSON: {name}")


def loads(text: str | bytes) -> Any:
    """Parse JSON text, refusing NaN, Infinity and -Infinity (ValueError)."""
    return json.loads(text, parse_constant=_refuse_constant)


def as_json(obj: Any) -> Any:
    """`obj` as strict JSON reads it back (NaN and infinity null, tuples
    lists, keys strings): what a store's attributes hold once written."""
    return loads(dumps(obj, indent=None))


def write_json(obj: Any, path: str | Path, indent: int | None = 1) -> Path:
    """Write `obj` as strict JSON (see the module docstring); returns the path."""
    path = Path(path)
    if path.parent != Path(""):
        path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write(path, (dumps(obj, indent=indent) + "\n").encode())
