"""``metrics.json``: written atomically; non-finite numbers become ``null``, numpy scalars and
arrays plain JSON."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from smapkit.core.errors import DataError
from smapkit.io.atomic import atomic_write_text


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(float(x)) else None
    return x


def write_metrics_json(path: str | Path, metrics: dict) -> None:
    """Write ``metrics`` as indented JSON, atomically (:mod:`smapkit.io.atomic`)."""
    text = json.dumps(_jsonable(metrics), indent=2, allow_nan=False)
    atomic_write_text(path, text + "\n")


def read_metrics_json(path: str | Path) -> dict:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise DataError(path, f"cannot read metrics JSON ({e})") from None
