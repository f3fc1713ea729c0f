"""Solver parameters on the command line, read from solver.config.parameter_schema().

The schema maps a key (a name, or a dotted path such as "model.code_size") to
{type, default, description, public} and optionally choices, minimum and
maximum; type is one of "int", "float", "bool", "str", "list[int]",
"list[float]". Each public entry gets a flag of its own named after the key's
last component; every entry can be set with `--set KEY=VALUE`. Values are
parsed by the entry's type here, so a bad one is a usage error (exit 2) naming
the parameter; ranges and choices are the configuration's, checked when it is
made (solver.config), which the command reports with the same exit code.
"""

from __future__ import annotations

import difflib
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import click

from cli.base import Option

Spec = Mapping[str, Any]

TRUE = ("true", "1", "yes", "on")
FALSE = ("false", "0", "no", "off")
LIST_ITEM = {"list[int]": int, "list[float]": float}
METAVAR = {"int": "INT", "float": "FLOAT", "bool": "BOOL", "str": "TEXT",
           "list[int]": "INT...", "list[float]": "FLOAT..."}
SET_DEST = "set_parameters"
EXPECTED = {"bool": "true/false, 1/0, yes/no or on/off", "int": "an integer",
            "float": "a finite number", "list[int]": "integers (comma- or space-separated)",
            "list[float]": "finite numbers (comma- or space-separated)"}


def _number(kind: type, text: str) -> int | float:
    value = kind(text)
    if not math.isfinite(value):
        raise ValueError(text)
    return value


def _parse(kind: str, text: str) -> Any:
    if kind == "bool":
        word = text.strip().lower()
        if word not in TRUE + FALSE:
            raise ValueError(text)
        return word in TRUE
    if kind in ("int", "float"):
        return _number(int if kind == "int" else float, text)
    if kind in LIST_ITEM:
        return [_number(LIST_ITEM[kind], part) for part in re.split(r"[,\s]+", text.strip())
                if part]
    return text


def parse_value(key: str, spec: Spec, text: str) -> Any:
    """`text` as the type of schema entry `key`; ValueError naming the parameter.

    Booleans are true/false/1/0/yes/no/on/off (any case); lists are separated by
    commas or spaces.
    """
    kind = spec["type"]
    if kind not in METAVAR:
        raise ValueError(f"parameter {key!r}: unknown type {kind!r} in the schema")
    try:
        value = _parse(kind, text)
    except (ValueError, OverflowError):
        raise ValueError(f"parameter {key!r}: expected {EXPECTED[kind]}, got {text!r}") from None
    return value


def is_public(spec: Spec) -> bool:
    """Whether an entry gets a flag of its own (the schema marks the public set)."""
    return bool(spec.get("public"))


def flag_name(key: str) -> str:
    """`--` + the key's last dotted component, underscores as dashes."""
    return "--" + key.rsplit(".", 1)[-1].replace("_", "-")


def _help(spec: Spec) -> str:
    return f"{spec.get('description', '')} (default {spec.get('default')})".lstrip()


def _metavar(spec: Spec) -> str:
    if spec.get("choices") is not None:
        return "[" + "|".join(map(str, spec["choices"])) + "]"
    return METAVAR.get(spec["type"], "VALUE")


class SchemaValue(click.ParamType):
    """A flag's value, parsed as its schema entry's type."""

    name = "value"

    def __init__(self, key: str, spec: Spec) -> None:
        self.key, self.spec = key, spec

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None
                ) -> Any:
        if not isinstance(value, str):
            return value
        try:
            return parse_value(self.key, self.spec, value)
        except ValueError as exc:
            self.fail(str(exc), param, ctx)


class SchemaAssignment(click.ParamType):
    """`KEY=VALUE` for any schema entry: (key, parsed value)."""

    name = "KEY=VALUE"

    def __init__(self, schema: Mapping[str, Spec]) -> None:
        self.schema = schema

    def convert(self, value: Any, param: click.Parameter | None, ctx: click.Context | None
                ) -> Any:
        if not isinstance(value, str):
            return value
        key, sep, text = value.partition("=")
        key = key.strip()
        if not sep or not key:
            self.fail(f"{value!r}: expected KEY=VALUE", param, ctx)
        if key not in self.schema:
            near = difflib.get_close_matches(key, list(self.schema), n=3)
            self.fail(f"unknown parameter {key!r}"
                      + (f" (did you mean {', '.join(near)}?)" if near else ""), param, ctx)
        try:
            return key, parse_value(key, self.schema[key], text)
        except ValueError as exc:
            self.fail(str(exc), param, ctx)


@dataclass(frozen=True)
class ParameterOptions:
    """The click options for a schema and how their values become overrides."""

    params: list[click.Option]
    flags: dict[str, str]  # option dest -> schema key

    def overrides(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """Schema key -> value for make_config(method, preset, **overrides): the flags
        given, then every --set in order (a later one wins)."""
        out = {key: values[dest] for dest, key in self.flags.items()
               if values.get(dest) is not None}
        out.update(values.get(SET_DEST) or ())
        return out


def parameter_options(schema: Mapping[str, Spec], *, section: str,
                      skip: tuple[str, ...] = ("method", "preset"),
                      taken: tuple[str, ...] = ()) -> ParameterOptions:
    """A flag for each public entry of `schema` and a repeatable `--set KEY=VALUE`
    for all of them, listed under `section` of the help.

    skip: keys the command takes as options of its own (make_config's positional
    arguments). taken: flags the command already has; a public entry whose flag
    is taken, or two entries with the same flag, raise ValueError.
    """
    schema = {k: v for k, v in schema.items() if k not in skip}
    params: list[click.Option] = []
    flags: dict[str, str] = {}
    seen: dict[str, str] = {flag: "the command" for flag in (*taken, "--set")}
    for key, spec in schema.items():
        if not is_public(spec):
            continue
        flag = flag_name(key)
        if flag in seen:
            raise ValueError(f"parameter {key!r}: flag {flag} is also {seen[flag]}'s")
        seen[flag] = repr(key)
        dest = "param_" + re.sub(r"\W", "_", key)
        flags[dest] = key
        params.append(Option([flag, dest], type=SchemaValue(key, spec), default=None,
                             metavar=_metavar(spec), help=_help(spec), section=section,
                             variadic=spec["type"] in LIST_ITEM))
    advanced = [(f"{key}={_metavar(spec)}", _help(spec)) for key, spec in schema.items()
                if not is_public(spec)]
    first, first_spec = next(iter(schema.items()), ("KEY", {"default": "VALUE"}))
    default = first_spec.get("default")
    example = f"{first}=" + (",".join(map(str, default)) if isinstance(default, list)
                           else str(default).lower() if isinstance(default, bool) else str(default))
    params.append(Option(
        ["--set", SET_DEST], type=SchemaAssignment(schema), multiple=True, metavar="KEY=VALUE",
        help=f"any solver parameter by its key (repeatable), e.g. --set {example}; "
             "lists comma- or space-separated; applied after the flags",
        section=section, extra_rows=("advanced solver parameters (only with --set)", advanced)))
    return ParameterOptions(params, flags)
