"""Named simulator options written as one string: `NAME` or `NAME,key=value,key=value`.

A section (`trapezoid,floor_share=0.3`), an intensity transfer (`logarithmic,decades=3`)
or a range mixing (`phasor,wavelength_mm=500`) is picked by name and tuned by numeric
parameters, the same way on the command line, in scene TOML and in the Python API.
`parse_spec` splits such a string; `build` makes the option's dataclass from it, refusing
unknown names and parameters with a message that lists the known ones. The dataclasses
validate their own values.

This module knows no option; it only parses and dispatches.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, TypeVar

from crackwatch.drivers.errors import InputError

T = TypeVar("T")


def parse_spec(text: str, what: str) -> tuple[str, dict[str, float]]:
    """`NAME,key=value,...` as the name and its numeric parameters."""
    if not isinstance(text, str) or not text.strip():
        raise InputError(f"{what}: expected NAME or NAME,key=value,..., got {text!r}")
    name, *items = (part.strip() for part in text.split(","))
    params: dict[str, float] = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"{what} {name!r}: parameter {item!r} is not key=value")
        if key in params:
            raise InputError(f"{what} {name!r}: parameter {key!r} given twice")
        try:
            number = float(value)
        except ValueError:
            raise InputError(
                f"{what} {name!r}: parameter {key} must be a number, got {value.strip()!r}"
            ) from None
        if not math.isfinite(number):
            raise InputError(f"{what} {name!r}: parameter {key} must be finite, got {number}")
        params[key] = number
    return name, params


def build(
    cls: type[T],
    text: str,
    what: str,
    kinds: Sequence[str],
    parameters: Mapping[str, Sequence[str]],
) -> T:
    """An instance of the frozen dataclass `cls` (fields `kind` plus numeric parameters)
    from a spec string; `parameters` lists, per kind, the parameters it accepts."""
    name, params = parse_spec(text, what)
    if name not in kinds:
        raise InputError(f"{what} {name!r} is not supported; known: {', '.join(kinds)}")
    allowed = parameters.get(name, ())
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        known = ", ".join(allowed) if allowed else "none"
        raise InputError(
            f"{what} {name!r}: unknown parameter(s) {', '.join(unknown)}; known: {known}"
        )
    types = {f.name: f.type for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    values: dict[str, Any] = {}
    for key, number in params.items():
        if types.get(key) in ("int", int):
            if number != int(number):
                raise InputError(f"{what} {name!r}: parameter {key} must be an integer")
            values[key] = int(number)
        else:
            values[key] = number
    return cls(kind=name, **values)  # type: ignore[call-arg]


def format_spec(kind: str, params: Mapping[str, float]) -> str:
    """The spec string of a kind and its parameters (the inverse of `parse_spec`)."""
    return ",".join([kind, *(f"{k}={v:g}" for k, v in params.items())])
