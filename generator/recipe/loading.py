"""From a file to a `Recipe`. `load_recipe` reads a recipe file of at most `MAX_RECIPE_BYTES` as
UTF-8 and parses it with YAML's safe loader, but measures the node graph before any object is
built (at most `MAX_YAML_NODES` values with aliases expanded, no recursive alias) and refuses what
safe_load would take without a word (a key given twice, any tag but the plain ones);
`recipe_from_dict` takes a mapping already in memory. Both hand the data to `_validate` of
generator.recipe.model, which checks the fields and their combinations.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from generator.recipe.base import RecipeError
from generator.recipe.model import Recipe, _validate

MAX_RECIPE_BYTES = 1 << 20  # a recipe is a page of settings; more is a mistake or an attack
MAX_YAML_NODES = 100_000  # values after alias expansion (an alias bomb expands to billions)


def load_recipe(path: str | Path) -> Recipe:
    """Load and validate a YAML recipe (safe loader: no object construction)."""
    path = Path(path)
    if not path.is_file():
        raise RecipeError(str(path), [("<file>", str(path), "an existing recipe file")])
    data = _parse_yaml(_read_text(path), str(path))
    return _validate({} if data is None else data, str(path), base_dir=path.parent)


def _read_text(path: Path) -> str:
    try:
        size = path.stat().st_size
        if size > MAX_RECIPE_BYTES:
            raise RecipeError(str(path), [("<file>", f"{size} bytes", f"a recipe of at most {MAX_RECIPE_BYTES} bytes")])
        raw = path.read_bytes()
    except OSError as err:
        raise RecipeError(str(path), [("<file>", str(path), f"a readable file ({err.strerror})")]) from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise RecipeError(str(path), [("<file>", f"byte {raw[err.start]:#04x} on line {line}", "UTF-8 text")]) from None


def _parse_yaml(text: str, source: str) -> Any:
    """yaml.safe_load, but the node graph is measured (aliases expanded) before any object is built."""
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expanded_size(node, source)
        _check_plain(loader, node, source)
        return loader.construct_document(node)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None) or getattr(err, "context_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark else "<yaml>"
        what = " ".join(str(x) for x in (getattr(err, "context", None), getattr(err, "problem", None)) if x)
        raise RecipeError(source, [("<yaml>", where, f"valid YAML ({what or str(err).splitlines()[0]})")]) from None
    except RecursionError:
        raise RecipeError(source, [("<yaml>", "nesting", "values nested at most a few hundred levels deep")]) from None
    finally:
        loader.dispose()


def _check_expanded_size(root: yaml.Node, source: str) -> None:
    """Reject a document whose values, aliases expanded, exceed MAX_YAML_NODES (or that refers to
    itself). Sizes are memoized per node, so a bomb is measured without expanding it."""
    sizes: dict[int, int] = {}
    open_nodes: set[int] = set()

    def size(node: yaml.Node) -> int:
        if id(node) in sizes:
            return sizes[id(node)]
        if id(node) in open_nodes:
            raise RecipeError(source, [("<yaml>", _where(node), "no recursive alias (a value containing itself)")])
        open_nodes.add(id(node))
        children = (
            node.value
            if isinstance(node, yaml.SequenceNode)
            else ([n for pair in node.value for n in pair] if isinstance(node, yaml.MappingNode) else [])
        )
        total = 1
        for child in children:
            total += size(child)
            if total > MAX_YAML_NODES:
                raise RecipeError(
                    source,
                    [
                        (
                            "<yaml>",
                            _where(node),
                            f"at most {MAX_YAML_NODES} values with aliases expanded (an alias bomb?)",
                        )
                    ],
                )
        open_nodes.discard(id(node))
        sizes[id(node)] = total
        return total

    size(root)


_YAML_TAG = "tag:yaml.org,2002:"
_PLAIN_TAGS = frozenset(_YAML_TAG + t for t in ("str", "int", "float", "bool", "null", "seq", "map"))
_PLAIN = "a string, number, boolean, null, list or mapping"


def _check_plain(loader: yaml.SafeLoader, root: yaml.Node, source: str) -> None:
    """Refuse what safe_load reads without a word: a key given twice in one mapping (the later one
    silently wins) and any tag but the plain ones (`!!binary` becomes bytes a string field takes,
    `!!set`, `!!omap`, a timestamp). Explicit plain tags must fit their text (`!!int abc`)."""
    seen: set[int] = set()

    def walk(node: yaml.Node, path: tuple) -> None:
        if id(node) in seen:  # an alias: checked where it was defined
            return
        seen.add(id(node))
        where = " at ".join(filter(None, (".".join(map(str, path)), _where(node))))  # the field, if any
        if node.tag not in _PLAIN_TAGS:
            tag = "!!" + node.tag.removeprefix(_YAML_TAG) if node.tag.startswith(_YAML_TAG) else node.tag
            what = f"the date {node.value}: quote it for a string" if tag == "!!timestamp" else f"a {tag} tag"
            raise RecipeError(source, [("<yaml>", where, f"{_PLAIN}, not {what}")])
        if isinstance(node, yaml.ScalarNode):
            try:
                loader.construct_object(node)  # memoized: construct_document reuses it
            except (ValueError, KeyError, IndexError):
                tag = "!!" + node.tag.removeprefix(_YAML_TAG)
                raise RecipeError(
                    source, [("<yaml>", where, f"text that reads as {tag}, not {node.value!r}")]
                ) from None
        elif isinstance(node, yaml.SequenceNode):
            for i, child in enumerate(node.value):
                walk(child, (*path, i))
        else:
            keys: dict[Any, yaml.Node] = {}
            for key, value in node.value:
                if key.tag == _YAML_TAG + "merge":  # `<<: *base`: its keys may be overridden, as YAML says
                    walk(value, path)
                    continue
                walk(key, path)
                name = "<key>"  # a list or mapping as a key: refused when the mapping is built
                if isinstance(key, yaml.ScalarNode):
                    name = loader.construct_object(key)
                    if name in keys:
                        both = f"{_where(keys[name])} and {_where(key)}"
                        allowed = "a key given once per mapping (the second would silently replace the first)"
                        raise RecipeError(source, [(".".join(map(str, (*path, name))), both, allowed)])
                    keys[name] = key
                walk(value, (*path, name))

    walk(root, ())


def _where(node: yaml.Node) -> str:
    return f"line {node.start_mark.line + 1}, column {node.start_mark.column + 1}"


def recipe_from_dict(data: dict, base_dir: Path | None = None) -> Recipe:
    return _validate(data, "<dict>", base_dir)
