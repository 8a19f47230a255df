"""Writing JSON results: numpy types converted, non-finite numbers as null, parent dirs made,
written to a temporary file and renamed."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def jsonable(x):
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if np.isfinite(v) else None
    if isinstance(x, complex):
        return [x.real, x.imag]
    return x


def write_json(path, data) -> Path:
    """Write ``data`` as JSON to ``path`` through a temporary file and a rename (never half-written)."""
    from .outputs import write_text_atomic

    return write_text_atomic(path, json.dumps(jsonable(data), indent=1) + "\n")
