"""Refiner options from the command line: ``REFINER.KEY=VALUE`` typed by the options dataclass's fields.

``KEY`` may be dotted for a nested options group (``sparseplanes-exact.sift.ratio=0.7``); several values
are separated by commas (``oneplane-soft.temperature=0.5,1,2``, for sweeps); tuple values are written
in parentheses (``closed-form.upright_axis=(0,-1,0)``); ``none`` is None for optional fields; booleans
are ``true`` / ``false``. Used by ``planegeom sweep`` and ``planegeom reproduce``.
"""

from __future__ import annotations

import dataclasses
import types
import typing

import planegeom as pg

__all__ = ["split_values", "parse_value", "value_text", "type_name", "parse_refiner_option", "build_options",
           "option_type"]


def value_text(value) -> str:
    if isinstance(value, tuple):
        return "(" + ",".join(map(value_text, value)) + ")"
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


def split_values(text: str, where: str) -> list[str]:
    """Split ``text`` at the commas outside parentheses; empty items are an error."""
    items, depth, current = [], 0, []
    for ch in text:
        if ch == "(":
            depth += 1
        elif ch == ")":
            depth -= 1
            if depth < 0:
                raise ValueError(f"{where}: unbalanced ')' in {text!r}")
        if ch == "," and depth == 0:
            items.append("".join(current).strip())
            current = []
        else:
            current.append(ch)
    if depth:
        raise ValueError(f"{where}: unbalanced '(' in {text!r}")
    items.append("".join(current).strip())
    if any(not item for item in items):
        raise ValueError(f"{where}: empty value in {text!r}")
    return items


def type_name(tp) -> str:
    return tp.__name__ if isinstance(tp, type) else str(tp).replace("typing.", "")


def parse_value(text: str, tp, where: str):
    """``text`` as a value of the annotation ``tp`` (bool, int, float, str, tuple[...], Literal, X | None)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and text.lower() == "none":
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            try:
                return parse_value(text, rest[0], where)
            except ValueError as exc:
                raise ValueError(f"{exc} (or none)" if type(None) in args else str(exc)) from None
        for arg in rest:
            try:
                return parse_value(text, arg, where)
            except ValueError:
                continue
        raise ValueError(f"{where}: expected {type_name(tp)}, got {text!r}")
    if origin is typing.Literal:
        for choice in args:
            if str(choice) == text:
                return choice
        raise ValueError(f"{where}: expected one of {', '.join(map(str, args))}, got {text!r}")
    if tp is bool:
        lowered = text.lower()
        if lowered in ("true", "false"):
            return lowered == "true"
        raise ValueError(f"{where}: expected true or false, got {text!r}")
    if tp is int:
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"{where}: expected an integer, got {text!r}") from None
    if tp is float:
        try:
            return float(text)
        except ValueError:
            raise ValueError(f"{where}: expected a number, got {text!r}") from None
    if tp is str:
        return text
    if origin is tuple:
        if not (text.startswith("(") and text.endswith(")")):
            raise ValueError(f"{where}: expected a tuple in parentheses, e.g. (0,-1,0), got {text!r}")
        items = split_values(text[1:-1], where)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(parse_value(item, args[0], where) for item in items)
        if len(items) != len(args):
            raise ValueError(f"{where}: expected {len(args)} values in parentheses, got {len(items)} in {text!r}")
        return tuple(parse_value(item, arg, where) for item, arg in zip(items, args))
    raise ValueError(f"{where}: options of type {type_name(tp)} cannot be set from the command line")


def option_type(options_cls, path: tuple[str, ...], method: str, where: str):
    """The annotation of the (nested) field ``path`` of the options dataclass ``options_cls``."""
    names = [f.name for f in dataclasses.fields(options_cls)]
    head = path[0]
    if head not in names:
        raise ValueError(f"{where}: refiner {method!r} has no option {head!r}; its options are "
                         f"{', '.join(names) if names else 'none'}")
    tp = typing.get_type_hints(options_cls)[head]
    if len(path) == 1:
        if dataclasses.is_dataclass(tp):
            subs = ", ".join(f.name for f in dataclasses.fields(tp))
            raise ValueError(f"{where}: {head!r} is a group of options; set one of its fields ({subs}) "
                             f"as {method}.{head}.FIELD=...")
        return tp
    if not dataclasses.is_dataclass(tp):
        raise ValueError(f"{where}: the option {head!r} of {method!r} has no fields (it is {type_name(tp)})")
    return option_type(tp, path[1:], method, where)


def build_options(options_cls, overrides):
    """An instance of ``options_cls`` (a frozen options dataclass) with ``overrides`` ((dotted key, value),
    ...) applied, nested groups included; the dataclass's own checks run."""
    top, groups = {}, {}
    for key, value in overrides:
        head, _, rest = key.partition(".")
        if rest:
            groups.setdefault(head, []).append((rest, value))
        else:
            top[head] = value
    base = options_cls()
    for head, sub in groups.items():
        top[head] = build_options(type(getattr(base, head)), sub)
    return dataclasses.replace(base, **top)


def parse_refiner_option(text: str, methods=None) -> tuple[str, str, tuple]:
    """``REFINER.KEY=V1,V2,...`` as (refiner, key, parsed values), typed by the refiner's options dataclass;
    with ``methods``, the refiner must be one of them."""
    where = f"option {text!r}"
    left, eq, right = text.partition("=")
    method, dot, key = left.strip().partition(".")
    if not eq or not dot or not key or not method:
        raise ValueError(f"{where}: expected REFINER.KEY=VALUE (e.g. oneplane-soft.temperature=0.5)")
    if methods is not None and method not in methods:
        raise ValueError(f"{where}: the method {method!r} is not swept; add it to the methods ({', '.join(methods)})")
    where = f"option {method}.{key}"
    cls = pg.refiners.refiner_class(method)     # ValueError naming the known refiners
    tp = option_type(cls.Options, tuple(key.split(".")), method, where)
    values = tuple(parse_value(item, tp, where) for item in split_values(right, where))
    if len(set(map(repr, values))) != len(values):
        raise ValueError(f"{where}: the same value is given twice in {right!r}")
    return method, key, values
