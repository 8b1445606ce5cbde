"""Values made writable as strict JSON (RFC 8259 has no NaN or infinity)."""

import math
from typing import Any

import numpy as np


def json_safe(x: Any) -> Any:
    """`x` with every non-finite float replaced by None (JSON null), numpy scalars and arrays
    turned into Python numbers and lists, tuples into lists; dicts and lists are copied
    recursively, anything else is returned as it is. json.dumps(json_safe(x), allow_nan=False)
    then succeeds for any x made of those types and str, int, bool and None."""
    if isinstance(x, np.ndarray):
        return json_safe(x.tolist())
    if isinstance(x, np.generic):
        return json_safe(x.item())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {k: json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x
