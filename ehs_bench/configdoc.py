"""The README's config reference, generated from the config models' own field descriptions.

`python -m ehs_bench.configdoc` prints it, `--write-readme` puts it into README.md; a test
checks the README carries it unchanged.
"""

from __future__ import annotations

import types
import typing
from typing import Any

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from ehs_bench.config import ExperimentConfig, RigConfig
from ehs_bench.controllers import REGISTRY
from ehs_bench.core.loading import models_in
from sim_target.config import SimulationConfig
from sim_target.faults import FAULT_MODELS


def _type_name(annotation: Any) -> str:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return "mapping"
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        return _type_name(typing.get_args(annotation)[0])
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        name = " or ".join(dict.fromkeys(_type_name(a) for a in args))
        return name + (" or null" if len(args) < len(typing.get_args(annotation)) else "")
    if origin is typing.Literal:
        return " \\| ".join(f"`{a}`" for a in typing.get_args(annotation))
    if origin in (list, tuple):
        return f"list of {_type_name(typing.get_args(annotation)[0])}"
    if origin is dict:
        return "mapping"
    return getattr(annotation, "__name__", str(annotation))


def _default(field: Any) -> str:
    if field.is_required():
        return "required"
    if field.default_factory is not None:
        value = field.default_factory()
        return "(see below)" if isinstance(value, BaseModel) else f"`{value!r}`"
    if field.default is PydanticUndefined:
        return ""
    if isinstance(field.default, bool):
        return f"`{str(field.default).lower()}`"
    if field.default is None:
        return "`null`"
    return f"`{field.default!r}`" if not isinstance(field.default, str) else f'`"{field.default}"`'


def model_tables(model: type[BaseModel], prefix: str) -> list[str]:
    """Markdown tables for `model` and, after it, every model nested in it."""
    rows = ["| key | type | default | meaning |", "|---|---|---|---|"]
    nested: list[tuple[str, type[BaseModel]]] = []
    for name, field in model.model_fields.items():
        desc = (field.description or "").replace("|", "\\|")
        rows.append(f"| `{name}` | {_type_name(field.annotation)} | {_default(field)} | {desc} |")
        for sub in models_in(field.annotation):
            nested.append((f"{prefix}.{name}" if prefix else name, sub))
    title = f"`{prefix}`" if prefix else "top level"
    doc = (model.__doc__ or "").strip().splitlines()[0] if model.__doc__ else ""
    out = [f"#### {title}", "", doc, "", *rows, ""] if doc else [f"#### {title}", "", *rows, ""]
    done: set[type[BaseModel]] = set()
    for p, sub in nested:
        if sub in done:
            continue
        done.add(sub)
        keys = [q for q, m in nested if m is sub]
        kind = sub.model_fields.get("kind")
        if kind is not None and sum(q == p for q, _ in nested) > 1:  # alternatives by `kind`
            label = f"{p}` with `kind: {typing.get_args(kind.annotation)[0]}"
        else:
            label = "`, `".join(keys)  # one shape shared by several keys
        out += model_tables(sub, label)
    return out


def reference() -> str:
    parts = ["### Experiment file (`configs/experiments/*.yaml`)", ""]
    parts += model_tables(ExperimentConfig, "")
    parts += ["### Controller gains (`controller.gains`)", ""]
    for name, cls in sorted(REGISTRY.items()):
        parts += model_tables(cls.Gains, f"controller.gains` for `{name}")
    parts += ["### Rig file (`configs/rigs/*.yaml`)", ""]
    parts += model_tables(RigConfig, "")
    parts += ["### Simulated rig (`simulation` in a rig file)", ""]
    parts += model_tables(SimulationConfig, "simulation")
    parts += ["### Fault injection (`faults` in an experiment file, or `--inject`)", ""]
    for model in FAULT_MODELS:
        kind = typing.get_args(model.model_fields["kind"].annotation)[0]
        parts += model_tables(model, f"faults` with `kind: {kind}")
    return "\n".join(parts).rstrip() + "\n"


START, END = "<!-- config-reference:start -->", "<!-- config-reference:end -->"


def splice(readme: str) -> str:
    """The README text with its config reference section regenerated."""
    head, rest = readme.split(START, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{START}\n{reference()}{END}{tail}"


if __name__ == "__main__":
    import sys
    from pathlib import Path

    if sys.argv[1:] == ["--write-readme"]:
        path = Path(__file__).resolve().parent.parent / "README.md"
        path.write_text(splice(path.read_text()))
    else:
        print(reference(), end="")
