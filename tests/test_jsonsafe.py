import json
import math

import numpy as np
import pytest

from pipebolt.jsonsafe import json_safe


@pytest.mark.parametrize(
    "bad", [math.nan, math.inf, -math.inf, np.float64("nan"), np.float32("inf")]
)
def test_non_finite_floats_become_null(bad) -> None:
    assert json_safe(bad) is None
    assert json_safe({"a": [1.0, bad, (bad, 2)]}) == {"a": [1.0, None, [None, 2]]}


def test_numpy_becomes_python() -> None:
    out = json_safe(
        {
            "i": np.int64(3),
            "f": np.float64(0.25),
            "b": np.bool_(True),
            "a": np.array([[1.0, np.nan], [np.inf, 2.0]]),
        }
    )
    assert out == {"i": 3, "f": 0.25, "b": True, "a": [[1.0, None], [None, 2.0]]}
    assert type(out["i"]) is int and type(out["f"]) is float and type(out["b"]) is bool
    assert json.dumps(out, allow_nan=False) == (
        '{"i": 3, "f": 0.25, "b": true, "a": [[1.0, null], [null, 2.0]]}'
    )


def test_other_values_unchanged() -> None:
    x = {"s": "nan", "n": None, "i": 7, "f": -1.5, "t": True}
    assert json_safe(x) == x
    assert json_safe("inf") == "inf"
