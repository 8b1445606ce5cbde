"""The control frame's axes, and the per-axis bounds of the gains (pydantic metadata).

Every 6-vector in the control frame (gains, wrenches, corrections) is ordered as AXES. A
``Bound`` in a field's type (controller.config.GainsConfig) is the one place a gain's range
is written; the admittance rule, the REST API and the dashboard read it from there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from pydantic_core import core_schema

from controller.errors import ConfigError

AXES = ("x", "y", "z", "rx", "ry", "rz")


@dataclass(frozen=True)
class Bound:
    """What a gain must be, as pydantic metadata: a float, or a 6-vector in the control frame
    with the bound on each element, finite and > gt (or >= ge) when given.

    units: one unit for a float ``("Hz",)``, or that of x, y, z and that of rx, ry, rz for a
    6-vector ``("kg", "kg*m^2")``. A value out of bounds raises ConfigError (``field`` = the
    field's name) naming the element, its axis, the value, the unit and the range:
    ``mass[2] (z) = -1.0 kg: must be finite and > 0``.
    """

    units: tuple[str, ...]
    gt: float | None = None
    ge: float | None = None

    @property
    def size(self) -> int:
        return 6 if len(self.units) == 2 else 1

    @property
    def allowed(self) -> str:
        """The range in words: 'finite', 'finite and > 0', 'finite and >= 0'."""
        if self.gt is not None:
            return f"finite and > {self.gt:g}"
        if self.ge is not None:
            return f"finite and >= {self.ge:g}"
        return "finite"

    def allows(self, v: float) -> bool:
        if not math.isfinite(v):
            return False
        return (self.gt is None or v > self.gt) and (self.ge is None or v >= self.ge)

    def check(self, name: str, value: float | Sequence[float]) -> None:
        """Raise ConfigError naming the first value out of bounds (a float or 6 elements)."""
        if self.size == 1:
            v = float(value)  # type: ignore[arg-type]
            if not self.allows(v):
                raise ConfigError(f"{name} = {v} {self.units[0]}: must be {self.allowed}", name)
            return
        for i, v in enumerate(value):  # type: ignore[arg-type]
            if not self.allows(float(v)):
                unit = self.units[i >= 3]
                raise ConfigError(
                    f"{name}[{i}] ({AXES[i]}) = {float(v)} {unit}: must be {self.allowed}", name
                )

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready: size, units, gt / ge (null when not bounded), the range in words."""
        return {
            "size": self.size,
            "units": list(self.units),
            "gt": self.gt,
            "ge": self.ge,
            "allowed": self.allowed,
        }

    # ---- pydantic: validate with check(), document the bound in the JSON schema ----------
    def __get_pydantic_core_schema__(self, source: Any, handler: Any) -> core_schema.CoreSchema:
        inner: core_schema.CoreSchema = core_schema.float_schema()
        if self.size == 6:
            inner = core_schema.list_schema(inner, min_length=6, max_length=6)
        return core_schema.with_info_after_validator_function(self._validate, inner)

    def __get_pydantic_json_schema__(self, schema: Any, handler: Any) -> dict[str, Any]:
        js = handler(schema)
        target = js["items"] if self.size == 6 else js
        if self.gt is not None:
            target["exclusiveMinimum"] = self.gt
        if self.ge is not None:
            target["minimum"] = self.ge
        return js

    def _validate(self, value: Any, info: core_schema.ValidationInfo) -> Any:
        self.check(info.field_name or "value", value)
        return value
