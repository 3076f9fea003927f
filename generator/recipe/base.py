"""What every recipe section is built from. `Strict` is the base model of all sections: frozen,
unknown fields refused, every float finite, no boolean read as a number. `RecipeError` lists an
invalid recipe's problems as (field path, value, what is allowed); `FieldProblem` is what a
section's model validator raises about one of its own fields, so that the path names the field.
The range types (`Range`, `IntRange`, `UnitRange`, `_bounded`, `_positive_up_to`, ...) let a recipe
write `[min, max]` or a bare number. Every other module of the package builds on this one, which
imports none of them; generator/docgen.py reads `_as_range` and the `_bounded` limits to print them.
"""

from __future__ import annotations

import types
import typing
from typing import Annotated, Any

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field, model_validator


class RecipeError(ValueError):
    """An invalid recipe. `problems` lists (field path, value, what is allowed)."""

    def __init__(self, source: str, problems: list[tuple[str, Any, str]]):
        self.source = source
        self.problems = problems
        lines = [f"invalid recipe {source}:"]
        lines += [f"  {path}: {_short_repr(value)}: {allowed}" for path, value, allowed in problems]
        super().__init__("\n".join(lines))


def _short_repr(value: Any, limit: int = 200) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _as_range(value: Any) -> Any:
    """A range is `[min, max]`; a bare number means the fixed value `[v, v]`."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (value, value)
    return value


def _check_range(value: tuple[float, float]) -> tuple[float, float]:
    lo, hi = value
    if lo > hi:
        raise ValueError(f"min must be <= max, got [{lo}, {hi}]")
    return value


def _bounded(lo: float | None, hi: float | None, exclusive_low: bool = False):
    def check(value):
        low_ok = lo is None or (value[0] > lo if exclusive_low else value[0] >= lo)
        if not low_ok or (hi is not None and value[1] > hi):
            raise ValueError(
                f"must lie in {'(' if exclusive_low else '['}{lo if lo is not None else '-inf'}, "
                f"{hi if hi is not None else 'inf'}]"
            )
        return value

    check.limits, check.exclusive_low = (lo, hi), exclusive_low  # read by docgen
    return AfterValidator(check)


Range = Annotated[tuple[float, float], BeforeValidator(_as_range), AfterValidator(_check_range)]
IntRange = Annotated[tuple[int, int], BeforeValidator(_as_range), AfterValidator(_check_range)]
NonNegRange = Annotated[Range, _bounded(0.0, None)]
UnitRange = Annotated[Range, _bounded(0.0, 1.0)]
CountRange = Annotated[IntRange, _bounded(0, 32)]


def _positive_up_to(hi: float):
    """A range in (0, hi]: every float range has an upper limit, so no product of recipe numbers
    (K, poses, light power) can overflow to inf."""
    return Annotated[Range, _bounded(0.0, hi, exclusive_low=True)]


RGB = tuple[
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
    Annotated[float, Field(ge=0, le=1)],
]


class Strict(BaseModel):
    # allow_inf_nan=False: every float (in tuples, lists and mappings too) must be finite
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @model_validator(mode="before")
    @classmethod
    def _no_boolean_numbers(cls, data: Any) -> Any:
        """pydantic reads `true` as 1 in an int or float field, so `seed: true` would be seed 1: a
        boolean is refused wherever a number is meant, in every model, tuple, list and mapping."""
        for name, value in data.items() if isinstance(data, dict) else ():
            field = cls.model_fields.get(name) if isinstance(name, str) else None
            found = _boolean_as_number(field.annotation, value, (name,)) if field else None
            if found:
                path, boolean, meant = found
                raise FieldProblem(".".join(map(str, path)), boolean, f"{meant}, not a boolean")
        return data


def _boolean_as_number(annotation: Any, value: Any, path: tuple) -> tuple[tuple, bool, str] | None:
    """(path, boolean, what is meant) of the first boolean in `value` that `annotation` would read
    as a number; nested models are left to their own check."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is Annotated:
        return _boolean_as_number(args[0], value, path)
    if origin in (typing.Union, types.UnionType):
        if isinstance(value, bool) and bool in args:
            return None
        return next((f for f in (_boolean_as_number(a, value, path) for a in args) if f), None)
    if isinstance(value, bool):
        meant = "an integer" if annotation is int else "a number" if annotation is float else None
        return (path, value, meant) if meant else None
    if origin in (tuple, list) and isinstance(value, (list, tuple)):
        members = args[:1] * len(value) if origin is list or args[-1:] == (Ellipsis,) else args
        found = (_boolean_as_number(a, v, (*path, i)) for i, (a, v) in enumerate(zip(members, value, strict=False)))
        return next((f for f in found if f), None)
    if origin is dict and isinstance(value, dict) and len(args) == 2:
        found = (_boolean_as_number(args[1], v, (*path, k)) for k, v in value.items())
        return next((f for f in found if f), None)
    return None


class FieldProblem(ValueError):
    """Raised by a model validator about one of its fields, so the error path names that field."""

    def __init__(self, field: str, value: Any, message: str):
        super().__init__(message)
        self.field, self.value = field, value
