"""Reading config files: YAML 1.2 scalars, no duplicate keys, a bound on size; validation
errors phrased as 'FILE: KEY: what was expected' (one line, the offending value clipped)."""

from __future__ import annotations

import difflib
import re
import reprlib
import typing
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

from ehs_bench.core.errors import ConfigError

__all__ = [
    "ConfigError",
    "YAML12Loader",
    "clip",
    "describe",
    "got",
    "one_line",
    "read_yaml",
    "validate",
]


# -- YAML: scalars as the YAML 1.2 core schema reads them, no duplicate keys -------------------
# PyYAML implements YAML 1.1: it reads 2.1e7 and -.5 as strings, 010 as 8, `no` as False and
# 2024-01-01 as a date. The rig and experiment files are YAML 1.2: true/false only, decimal,
# 0x and 0o integers, floats with or without a dot, .inf and .nan; anything else is a string.
class YAML12Loader(yaml.SafeLoader):
    pass


_YAML11_ONLY = {
    "tag:yaml.org,2002:bool",
    "tag:yaml.org,2002:int",
    "tag:yaml.org,2002:float",
    "tag:yaml.org,2002:timestamp",
    "tag:yaml.org,2002:value",
}
YAML12Loader.yaml_implicit_resolvers = {
    k: [r for r in v if r[0] not in _YAML11_ONLY]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
YAML12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)
# int before float: the float pattern also matches 123
YAML12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:int",
    re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$"),
    list("-+0123456789"),
)
YAML12Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _construct_int(loader: YAML12Loader, node: yaml.ScalarNode) -> int:
    text = str(loader.construct_scalar(node))
    digits = text.lstrip("+-")
    sign = -1 if text.startswith("-") else 1
    try:
        if digits[:2] in ("0x", "0X"):
            return sign * int(digits[2:], 16)
        if digits[:2] in ("0o", "0O"):
            return sign * int(digits[2:], 8)
        return sign * int(digits, 10)
    except ValueError:
        raise yaml.constructor.ConstructorError(
            None, None, f"not an integer: {text!r}", node.start_mark
        ) from None


def _no_duplicates(loader: YAML12Loader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *anchor`; construct_mapping merges
            continue
        key = loader.construct_object(key_node, deep=deep)
        try:
            duplicate = key in seen
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None, None, "a mapping key must be a scalar", key_node.start_mark
            ) from None
        if duplicate:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


YAML12Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)
YAML12Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)

# Aliases let a few hundred bytes of YAML stand for billions of nodes (a "billion laughs"
# bomb); a config is a few hundred nodes, so a document that expands past this many is refused
# before anything is built from it.
MAX_YAML_NODES = 100_000


def _expanded_size(root: yaml.Node) -> int:
    """Nodes in the document once every alias is expanded (the node graph is shared, so this
    is computed per distinct node, iteratively: deep nesting needs no recursion)."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        elif isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        else:
            size[key] = 1
            continue
        if done:
            on_path.discard(key)
            total = 1 + sum(size[id(c)] for c in children)
            if total > MAX_YAML_NODES:
                raise yaml.composer.ComposerError(
                    None,
                    None,
                    f"aliases expand this to more than {MAX_YAML_NODES} nodes (refused: a "
                    "config needs far fewer)",
                    node.start_mark,
                )
            size[key] = total
            continue
        if key in size:
            continue
        if key in on_path:
            raise yaml.composer.ComposerError(
                None, None, "an alias refers to a node that contains it", node.start_mark
            )
        on_path.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in size)
    return size[id(root)]


def _bounded_single_data(self: YAML12Loader) -> Any:
    """yaml.load's document, refused before construction if its aliases expand too far."""
    node = self.get_single_node()
    if node is None:
        return None
    _expanded_size(node)
    return self.construct_document(node)


YAML12Loader.get_single_data = _bounded_single_data  # type: ignore[method-assign,assignment]


def clip(text: str, limit: int = 200) -> str:
    """`text` cut to `limit` characters for an error message (a value can be huge)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def one_line(text: object) -> str:
    return " ".join(str(text).split())


def read_yaml(path: Path) -> dict[str, Any]:
    """A YAML file's top-level mapping, or a ConfigError naming the file (and line)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a YAML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.load(text, Loader=YAML12Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.reader.ReaderError as exc:
        raise ConfigError(
            f"{path}: invalid YAML: {exc.reason}: character #x{exc.character:04x} "
            f"at offset {exc.position}"
        ) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = exc.problem or exc.context or "cannot parse"
        raise ConfigError(f"{path}: {where}invalid YAML: {one_line(problem)}") from None
    except (yaml.YAMLError, ValueError, TypeError) as exc:  # e.g. `!!float abc`
        raise ConfigError(f"{path}: invalid YAML: {one_line(exc)}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys at the top level")
    return data


# -- pydantic errors as 'key.path: message' ------------------------------------------------
_NO_DATA = object()
_MAPPING_TYPES = {"model_type", "model_attributes_type", "dict_type"}
_KEY_IN_MESSAGE = re.compile(r"^([A-Za-z_][\w.]*): (.+)$", re.S)


def _user_path(loc: tuple[Any, ...], data: Any, missing: bool) -> list[str]:
    """The keys the user wrote, from a pydantic error location.

    pydantic puts a union member's tag (`sine`, `str`, `function-after[...]`) into the location;
    walking the data along it tells a key the user wrote from such a tag. A `missing` error's
    last element is a key the user did not write, so it is kept.
    """
    out: list[str] = []
    cur = data
    for i, part in enumerate(loc):
        if isinstance(cur, dict) and part in cur:
            out.append(str(part))
            cur = cur[part]
        elif isinstance(cur, list) and isinstance(part, int) and -len(cur) <= part < len(cur):
            out.append(str(part))
            cur = cur[part]
        elif missing and i == len(loc) - 1:
            out.append(str(part))
    return out


def models_in(annotation: Any) -> list[type[BaseModel]]:
    """The config models an annotation can hold (a model, or the members of a union)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    out: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        out += models_in(arg)
    return out


def _model_at(model: type[BaseModel], keys: list[str], data: Any) -> type[BaseModel] | None:
    """The config model that validates the block at `keys`, if there is exactly one."""
    for key in keys:
        field = model.model_fields.get(key)
        data = data.get(key) if isinstance(data, dict) else None
        if field is None:
            return None
        members = models_in(field.annotation)
        if len(members) > 1 and isinstance(data, dict):  # a discriminated union: by its tag
            members = [
                m
                for m in members
                if "kind" in m.model_fields
                and data.get("kind") in typing.get_args(m.model_fields["kind"].annotation)
            ]
        if len(members) != 1:
            return None
        model = members[0]
    return model


def _unknown_key(model: type[BaseModel] | None, keys: list[str], data: Any) -> str:
    parent = _model_at(model, keys[:-1], data) if model is not None and keys else None
    if parent is None:
        return "unknown key"
    known = list(parent.model_fields)
    close = difflib.get_close_matches(keys[-1], known, n=1)
    if close:
        return f"unknown key; did you mean {close[0]!r}?"
    return f"unknown key; expected one of: {', '.join(known)}"


_SHORT_REPR = reprlib.Repr()
_SHORT_REPR.maxlevel, _SHORT_REPR.maxstring, _SHORT_REPR.maxother = 3, 60, 60
_SHORT_REPR.maxlist = _SHORT_REPR.maxtuple = _SHORT_REPR.maxdict = 6


def got(value: Any) -> str:
    """The offending value, short: its repr is built only to a bounded depth and length."""
    return f" (got {clip(_SHORT_REPR.repr(value), 60)})"


def describe(
    exc: ValidationError,
    prefix: str = "",
    *,
    model: type[BaseModel] | None = None,
    data: Any = _NO_DATA,
) -> str:
    """The first problem as 'key.path: message', with a count of the others.

    Give `data` (what was validated) so union tags are told from keys, and `model` so an
    unknown key is answered with the known ones. A model validator names a key by starting its
    message with it: ValueError("range_max: must be greater than range_min").
    """
    problems: dict[str, list[ErrorDetails]] = {}
    for err in exc.errors():
        if data is _NO_DATA:
            loc = [str(p) for p in err["loc"] if not str(p).startswith("function-")]
        else:
            loc = _user_path(err["loc"], data, err["type"] == "missing")
        problems.setdefault(".".join(loc), []).append(err)
    path, errs = next(iter(problems.items()))
    keys = path.split(".") if path else []
    first = errs[0]
    kind = first["type"]
    msg = first["msg"].removeprefix("Value error, ")
    if kind == "extra_forbidden":
        msg = _unknown_key(model, keys, data)
    elif kind == "missing":
        msg = "required key is missing"
    elif kind in _MAPPING_TYPES:
        msg = "expected a mapping of keys" + got(first.get("input"))
    elif kind == "union_tag_invalid":
        ctx = first["ctx"]
        disc = ctx["discriminator"].strip("'")
        keys.append(disc)
        msg = f"unknown {disc} {ctx['tag']!r}; expected one of {ctx['expected_tags']}"
    elif kind == "union_tag_not_found":
        if isinstance(first.get("input"), dict):
            keys.append(first["ctx"]["discriminator"].strip("'"))
            msg = "required key is missing"
        else:
            msg = "expected a mapping of keys" + got(first.get("input"))
    elif kind == "value_error":
        named = _KEY_IN_MESSAGE.match(msg)
        if named:
            keys += named.group(1).split(".")
            msg = named.group(2)
    else:
        if len(errs) > 1:  # one value against each member of a union: what would have done
            wants = [e["msg"].removeprefix("Input should be ") for e in errs]
            msg = "Input should be " + ", ".join(wants[:-1]) + " or " + wants[-1]
        if "input" in first:
            msg += got(first["input"])
    key = ".".join(filter(None, [prefix, *keys])) or "(top level)"
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return one_line(f"{key}: {msg}{more}")


def validate(model: type[BaseModel], data: Any, path: Path | str, prefix: str = "") -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{path}: {describe(exc, prefix, model=model, data=data)}") from None
