"""Command-line access to config dataclasses: ``KEY=VALUE`` options and configs built from parsed args."""

from __future__ import annotations

import json
from dataclasses import fields
from typing import Any

_KINDS = {"int": (int,), "float": (int, float), "str": (str,)}  # annotations whose values check_kinds checks


def check_kinds(config, values: dict[str, Any] | None = None) -> None:
    """Raise a TypeError naming the field where a dataclass ``config``'s value (or, given
    ``values``, the value meant for it) is not of its annotated kind (``int``, ``float``, ``str``,
    each maybe ``| None``, as a string or a type; an int passes for a float, a bool for neither):
    e.g. a word where ``--planner-option`` wanted a number. Other annotations are not checked."""
    for field in fields(config):
        if values is not None and field.name not in values:
            continue
        annotation = field.type if isinstance(field.type, str) else getattr(field.type, "__name__", str(field.type))
        kinds = [kind.strip() for kind in annotation.split("|")]
        allowed = tuple(t for kind in kinds for t in _KINDS.get(kind, ()))
        value = getattr(config, field.name) if values is None else values[field.name]
        if allowed and not (value is None and "None" in kinds):
            if isinstance(value, bool) or not isinstance(value, allowed):
                raise TypeError(f"{field.name} must be {' or '.join(kinds)}, got {value!r}")


def option_names(config_cls, exclude: tuple[str, ...] = ()) -> list[str]:
    """The fields of ``config_cls`` that ``KEY=VALUE`` options may set (not those in ``exclude``,
    nor torch dtypes)."""
    return [f.name for f in fields(config_cls) if f.name not in exclude and f.type != "torch.dtype"]


def parse_pairs(pairs: list[str], flag: str) -> dict[str, Any]:
    """``["key=value", ...]`` -> ``{key: value}``, values read as JSON (numbers, true/false, null)
    or else kept as strings; ``flag`` (e.g. ``--planner-option``) names the option in errors."""
    options = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key or not text:
            raise ValueError(f"{flag} takes KEY=VALUE, got {pair!r}")
        try:
            options[key] = json.loads(text)
        except json.JSONDecodeError:
            options[key] = text
    return options


def parse_options(config_cls, pairs: list[str], flag: str, exclude: tuple[str, ...] = ()) -> dict[str, Any]:
    """:func:`parse_pairs` for fields of ``config_cls``; unknown keys list the known ones."""
    known = option_names(config_cls, exclude)
    options = parse_pairs(pairs, flag)
    for key in options:
        if key not in known:
            raise ValueError(f"unknown {flag} {key!r} of {config_cls.__name__}; known: {', '.join(known)}")
    return options


def config_from_args(config_cls, args, **given):
    """A ``config_cls`` from the parsed ``args`` whose names are its fields, with ``given`` on top."""
    values = {f.name: getattr(args, f.name) for f in fields(config_cls) if hasattr(args, f.name)}
    return config_cls(**{**values, **given})
