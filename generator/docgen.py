"""Generate docs/recipe-reference.md from the pydantic models of the generator/recipe package.

    python -m generator.docgen > docs/recipe-reference.md     (what `make docs` runs)

Pure (no bpy) and deterministic: the output depends only on the recipe models' source. It walks
`Recipe`'s fields depth first, so the reference follows the recipe's field order, whichever module of
the package declares a section.
"""

from __future__ import annotations

import ast
import inspect
import json
import sys
import textwrap
import types
import typing
from pathlib import Path
from typing import Any, Literal

import annotated_types as at
import yaml
from pydantic import BaseModel, BeforeValidator
from pydantic.fields import FieldInfo

from generator import recipe as recipe_module
from generator.recipe import Recipe

RANGE_TEXT = "[min, max] (a bare number = fixed value)"


# -- types ------------------------------------------------------------------------------------
def _is_range(field: FieldInfo) -> bool:
    return any(isinstance(m, BeforeValidator) and m.func is recipe_module._as_range for m in field.metadata)


def _bounds(metadata) -> list[str]:
    out = []
    for m in metadata:
        for cls, attr, op in ((at.Ge, "ge", ">="), (at.Gt, "gt", ">"), (at.Le, "le", "<="), (at.Lt, "lt", "<")):
            if isinstance(m, cls):
                out.append(f"{op} {_num(getattr(m, attr))}")
        limits = getattr(getattr(m, "func", None), "limits", None)  # recipe._bounded ranges
        if limits is not None:
            lo, hi = limits
            low = "(" if getattr(m.func, "exclusive_low", False) else "["
            out.append(
                f"within {low}{_num(lo) if lo is not None else '-inf'}, {_num(hi) if hi is not None else 'inf'}]"
            )
        pattern = getattr(m, "pattern", None)
        if isinstance(pattern, str):
            out.append(f"matches `{pattern}`")
    return out


def _num(x: Any) -> str:
    if isinstance(x, int) and not isinstance(x, bool) and x >= 2**32 and (x & (x - 1)) == 0:
        return f"2^{x.bit_length() - 1}"
    return json.dumps(x)


def _type_text(tp: Any) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Annotated:
        inner, *meta = args
        bounds = [b for m in meta for b in _bounds([m] if not isinstance(m, FieldInfo) else m.metadata)]
        return _type_text(inner) + (f" ({', '.join(bounds)})" if bounds else "")
    if origin is Literal:
        return "one of " + ", ".join(f"`{a}`" for a in args)
    if origin in (list, tuple, dict) or origin is types.UnionType or origin is typing.Union:
        if origin is list:
            return f"list of {_type_text(args[0])}"
        if origin is dict:
            return f"mapping {_type_text(args[0])} -> {_type_text(args[1])}"
        if origin is tuple:
            return "[" + ", ".join(_type_text(a) for a in args) + "]"
        return " or ".join(_type_text(a) for a in args)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return f"section `{tp.__name__}`"
    if tp is Path:
        return "path"
    return getattr(tp, "__name__", str(tp))


def _field_type(field: FieldInfo) -> str:
    if _is_range(field):
        kind = "int" if typing.get_args(field.annotation)[0] is int else "float"
        return f"{kind} range {RANGE_TEXT}"
    origin, args = typing.get_origin(field.annotation), typing.get_args(field.annotation)
    if origin is tuple and len(args) == 3 and all(typing.get_origin(a) is typing.Annotated for a in args):
        return "[r, g, b]" + _type_text(args[0]).removeprefix("float")  # RGB: each component's bounds
    return _type_text(field.annotation)


# -- validators: the plain-string messages of their `raise ValueError(...)` ----------------------
def _messages(func) -> list[str]:
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(func)))
    except (OSError, TypeError):
        return []
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call) and node.exc.args:
            args = node.exc.args
            if getattr(node.exc.func, "id", None) == "FieldProblem" and len(args) == 3:  # (field, value, message)
                field, arg = args[0], args[2]
                prefix = f"`{field.value}`: " if isinstance(field, ast.Constant) else ""
            else:
                arg, prefix = args[0], ""
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                out.append(prefix + arg.value)
    return out


def _field_checks(model: type[BaseModel]) -> dict[str, list[str]]:
    checks: dict[str, list[str]] = {}
    for dec in model.__pydantic_decorators__.field_validators.values():
        for name in dec.info.fields:
            checks.setdefault(name, []).extend(_messages(dec.func))
    return checks


def _model_checks(model: type[BaseModel]) -> list[str]:
    return [m for dec in model.__pydantic_decorators__.model_validators.values() for m in _messages(dec.func)]


# -- defaults ---------------------------------------------------------------------------------
def _plain(value: Any) -> Any:
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, Path):
        return str(value)
    return value


def _default(field: FieldInfo) -> Any:
    return field.default_factory() if field.default_factory is not None else field.default


def _default_text(field: FieldInfo) -> str:
    value = _plain(_default(field))
    if isinstance(value, dict) and all(isinstance(v, dict) for v in value.values()):
        return "see below"
    return f"`{json.dumps(value)}`"


class _Dumper(yaml.SafeDumper):
    """Block mappings, flow lists: the layout a person writes a recipe in."""


_Dumper.add_representer(list, lambda d, v: d.represent_sequence("tag:yaml.org,2002:seq", v, flow_style=True))


def _yaml(data: Any) -> str:
    return yaml.dump(data, Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=100).rstrip()


# -- walk -------------------------------------------------------------------------------------
def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _section(model: type[BaseModel], prefix: str, title: str, lines: list[str]) -> None:
    nested: list[tuple[str, type[BaseModel], str]] = []
    rows = []
    checks = _field_checks(model)
    for name, field in model.model_fields.items():
        path = f"{prefix}{name}"
        tp = field.annotation
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            nested.append((path, tp, f"`{path}`"))
            continue
        if (
            typing.get_origin(tp) is dict
            and isinstance(typing.get_args(tp)[1], type)
            and issubclass(typing.get_args(tp)[1], BaseModel)
        ):
            nested.append((f"{path}.<name>", typing.get_args(tp)[1], f"`{path}.<name>`"))
        allowed = _bounds(field.metadata) + checks.get(name, [])
        rows.append(
            f"| `{path}` | {_cell(_field_type(field))} | {_cell(_default_text(field))} | "
            f"{_cell('; '.join(allowed))} | {_cell(field.description or '')} |"
        )
    lines += [f"## {title}", ""]
    doc = inspect.cleandoc(model.__doc__ or "")
    if doc and model is not Recipe and not doc.startswith("A dataset recipe"):
        lines += [doc, ""]
    if rows:
        lines += ["| field | type | default | allowed | description |", "| --- | --- | --- | --- | --- |", *rows, ""]
    for check in _model_checks(model):
        lines += [f"Checked across fields: {check}.", ""]
    for name, field in model.model_fields.items():
        tp = field.annotation
        if typing.get_origin(tp) is dict and _default_text(field) == "see below":
            lines += [f"Default of `{prefix}{name}`:", "", "```yaml", _yaml({name: _plain(_default(field))}), "```", ""]
    for path, sub, sub_title in nested:
        _section(sub, path + ".", sub_title, lines)


HEADER = """\
# Recipe reference

<!-- Generated by `python -m generator.docgen` from the generator/recipe package; do not edit by hand.
     Regenerate with `make docs`. -->

This file is generated from the pydantic models in `generator/recipe/`; regenerate it with
`make docs` (which runs `python -m generator.docgen > docs/recipe-reference.md`).

A recipe is a YAML mapping. Every field is optional (missing fields take the default below);
unknown fields are rejected with the list of allowed ones. Check a recipe with
`opacify validate RECIPE`.

- A **range** is written `[min, max]` with min <= max; a bare number `v` means the fixed value
  `[v, v]`. Float ranges are drawn uniformly in [min, max]; int ranges uniformly from the integers
  min..max inclusive.
- Folders (`transparent.mesh_folders`, `environment.folders`) are relative to the recipe file
  and must exist.
- Every number must be finite: `.nan` and `.inf` are rejected in every field, range and list.
- A recipe file is UTF-8 text of at most 1 MiB, with at most 100000 values once YAML aliases are
  expanded (no alias bombs, no recursive aliases).
- Every random choice depends only on (`seed`, sample index): sample i is the same on any machine.
- `opacify run --samples N --seed S` override `samples` / `seed`. A dataset folder can only be
  resumed with a recipe equal to the one that started it in every field except `samples`.
"""


def generate() -> str:
    lines = [HEADER]
    _section(Recipe, "", "Top level", lines)
    example = _yaml(Recipe().model_dump(mode="json"))
    lines += [
        "## Full example",
        "",
        "Every field at its default (a valid recipe as it stands; "
        "`recipes/tabletop.yaml` is a commented research recipe):",
        "",
        "```yaml",
        example,
        "```",
        "",
    ]
    return "\n".join(lines)


def main() -> int:
    sys.stdout.write(generate())
    return 0


if __name__ == "__main__":
    sys.exit(main())
