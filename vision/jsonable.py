"""Plain JSON values from results that hold NumPy arrays and scalars, and JSON files read with errors that name
them.

Every JSON the project writes is strict (``allow_nan=False``): a non-finite float becomes null.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np


def jsonable(value: Any) -> Any:
    """``value`` with arrays as lists, NumPy scalars as Python numbers, dict keys as strings and every
    non-finite float (NaN, inf) as None, recursively."""
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    return value


def read_json(path: str | Path, what: str) -> Any:
    """The JSON value in file ``path``; ValueError naming the file and ``what`` it should hold when it cannot
    be read, and the line when it is not JSON."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ValueError(f"{p}: cannot read {what} ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        line = f", line {exc.lineno}" if isinstance(exc, json.JSONDecodeError) else ""
        raise ValueError(f"{p}: {what} is not JSON ({getattr(exc, 'msg', exc)}{line})") from None
