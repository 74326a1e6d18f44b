"""Command-line options from pydantic ``Params`` models: one ``--field-name`` per field,
``--help`` from the field descriptions, values validated by the model itself."""

from __future__ import annotations

import types
import typing
from typing import Any, Literal

import click
from pydantic import ValidationError
from pydantic.fields import FieldInfo

from .components import Params
from .errors import InputError


def option_name(field: str) -> str:
    return "--" + field.replace("_", "-")


def _unwrap_optional(ann: Any) -> Any:
    origin = typing.get_origin(ann)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(ann) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return ann


def _is_sequence(ann: Any) -> bool:
    return typing.get_origin(_unwrap_optional(ann)) in (tuple, list)


def _help(info: FieldInfo, ann: Any) -> str:
    text = info.description or ""
    base = _unwrap_optional(ann)
    if typing.get_origin(base) is Literal:
        text += f" One of: {', '.join(map(str, typing.get_args(base)))}."
    if _is_sequence(ann):
        text += " Comma-separated."
    if not info.is_required() and info.default is not None and not isinstance(info.default,
                                                                              bool):
        d = info.default
        d = ",".join(map(str, d)) if isinstance(d, (tuple, list)) else d
        text += f" [default: {d}]"
    return text.strip()


def params_options(model: type[Params]) -> list[click.Option]:
    """click options for every field of ``model`` (values kept as strings; see
    :func:`parse_params`)."""
    opts = []
    for fname, info in model.model_fields.items():
        ann = info.annotation
        base = _unwrap_optional(ann)
        name = option_name(fname)
        if base is bool:
            opts.append(click.Option([f"{name}/--no-{name[2:]}", fname], default=None,
                                     help=_help(info, ann)))
        else:
            metavar = fname.upper()
            if typing.get_origin(base) is Literal:
                metavar = "|".join(map(str, typing.get_args(base)))
            opts.append(click.Option([name, fname], default=None, type=str, metavar=metavar,
                                     required=False, help=_help(info, ann)))
    return opts


def parse_params(model: type[Params], values: dict[str, Any], where: str = "") -> Params:
    """Validate raw option values (strings, flags) into ``model``; an invalid value raises
    :class:`InputError` naming the option."""
    data: dict[str, Any] = {}
    for fname, info in model.model_fields.items():
        v = values.get(fname)
        if v is None:
            continue
        if isinstance(v, str) and _is_sequence(info.annotation):
            v = [p.strip() for p in v.split(",") if p.strip()]
        data[fname] = v
    try:
        return model.model_validate(data)
    except ValidationError as err:
        msgs = []
        for e in err.errors()[:3]:
            loc = e["loc"]
            opt = option_name(str(loc[0])) if loc else "(options)"
            given = values.get(str(loc[0])) if loc else None
            shown = f" {given!r}" if given is not None else ""
            msgs.append(f"invalid value for {opt}{shown}: {e['msg']}")
        prefix = f"{where}: " if where else ""
        raise InputError(prefix + "; ".join(msgs)) from None
