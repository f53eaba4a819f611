"""Command-line access to config dataclasses: ``KEY=VALUE`` options and configs built from parsed args."""

from __future__ import annotations

import json
from dataclasses import fields
from typing import Any


def option_names(config_cls, exclude: tuple[str, ...] = ()) -> list[str]:
    """The fields of ``config_cls`` that ``KEY=VALUE`` options may set (not those in ``exclude``,
    nor torch dtypes)."""
    return [f.name for f in fields(config_cls) if f.name not in exclude and f.type != "torch.dtype"]


def parse_options(config_cls, pairs: list[str], flag: str, exclude: tuple[str, ...] = ()) -> dict[str, Any]:
    """``["key=value", ...]`` -> ``{key: value}`` for fields of ``config_cls``; values read as JSON
    (numbers, true/false, null) or else kept as strings. ``flag`` (e.g. ``--planner-option``)
    names the option in errors; unknown keys list the known ones."""
    known = option_names(config_cls, exclude)
    options = {}
    for pair in pairs:
        key, sep, text = pair.partition("=")
        if not sep or not key or not text:
            raise ValueError(f"{flag} takes KEY=VALUE, got {pair!r}")
        if key not in known:
            raise ValueError(f"unknown {flag} {key!r} of {config_cls.__name__}; known: {', '.join(known)}")
        try:
            options[key] = json.loads(text)
        except json.JSONDecodeError:
            options[key] = text
    return options


def config_from_args(config_cls, args, **given):
    """A ``config_cls`` from the parsed ``args`` whose names are its fields, with ``given`` on top."""
    values = {f.name: getattr(args, f.name) for f in fields(config_cls) if hasattr(args, f.name)}
    return config_cls(**{**values, **given})
