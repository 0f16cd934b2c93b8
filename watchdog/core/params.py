"""Typed validation of user input: detector parameters, saved-model files, command-line arguments.

One mechanism, so every bad value gives the same kind of one-line error. The expected fields
and their types are read from the code that consumes them, with ``typing.get_type_hints``:

* a class: the parameters of its ``__init__`` (``--params`` of ``watchdog fit``, the
  ``params`` stored in ``detector.json``); required ones are those without a default;
* a dataclass: its fields (the torch detectors' ``config`` overrides);
* a TypedDict: its keys, the saved files (:class:`ModelHeader`, :class:`CalibrationRecord`,
  :class:`TorchPayload`, :class:`PolicyRecord`, :class:`PolicyStats`); the keys of a
  ``total=False`` part may be absent (``NotRequired`` is not seen under postponed annotations).

Type rules (the values are JSON): an ``int`` is accepted where a ``float`` is expected, a bool
never stands for a number unless annotated ``bool``, floats must be finite, a list stands for a
tuple, ``X | None`` accepts null, ``Literal`` lists the allowed values, ``Any`` accepts anything.
Value ranges (``decay`` in [0, 1), ...) stay with the classes that own them.
"""

from __future__ import annotations

import argparse
import collections.abc
import dataclasses
import inspect
import json
import math
import numbers
import types
import typing
from typing import Any, Literal, NoReturn, TypedDict, Union

import numpy as np

from watchdog.core.errors import ConfigError, WatchdogError

_SHOW = 60  # characters of an offending value quoted in a message


class ModelHeader(TypedDict):
    """``MODEL/detector.json`` of a saved model directory (see :mod:`watchdog.detectors.base`)."""

    name: str
    format_version: int
    task: str
    entity_names: list[str]
    image_size: tuple[int, int]
    params: dict[str, Any]


class CalibrationRecord(TypedDict):
    """``MODEL/calibration.json`` (``ConformalCalibrator.to_dict``); null threshold = +inf."""

    alpha: float
    threshold: float | None
    n: int
    rank: int
    calibration_maxima: list[float]


class _TorchPayloadFields(TypedDict):
    payload_version: int
    detector: str
    config: dict[str, Any]
    entity_names: list[str]
    entity_classes: list[int]
    n_classes: int
    t_max: int


class TorchPayload(_TorchPayloadFields, total=False):
    """``MODEL/model.json`` of a torch detector (:mod:`watchdog.detectors.torch_detector`).

    ``config`` holds the resolved config, checked against the detector's config dataclass.
    """

    normalisation: dict[str, str]
    history: list[dict[str, Any]]


class _PolicyFields(TypedDict):
    schema: str
    config: dict[str, Any]
    stats: dict[str, Any]


class PolicyRecord(_PolicyFields, total=False):
    """``policy.json`` of a behaviour-cloning policy (:mod:`sim_tasks.policies`).

    ``config`` is checked against ``PolicyConfig``, ``stats`` against :class:`PolicyStats`.
    """

    record: dict[str, Any]


class PolicyStats(TypedDict):
    """The normalisation statistics of a policy: feature and action mean and std."""

    x_mean: list[float]
    x_std: list[float]
    y_mean: list[float]
    y_std: list[float]


# ----------------------------------------------------------------------------- schemas
def schema_fields(schema: Any) -> tuple[dict[str, Any], set[str], bool]:
    """``(hints, required names, accepts other names)`` of a class, dataclass or TypedDict.

    A name whose annotation cannot be resolved maps to ``Any`` (checked by name only).
    """
    if typing.is_typeddict(schema):
        return _hints(schema), set(schema.__required_keys__), False
    if dataclasses.is_dataclass(schema):
        fs = [f for f in dataclasses.fields(schema) if f.init]
        hints = _hints(schema)
        required = {
            f.name
            for f in fs
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        }
        return {f.name: hints.get(f.name, Any) for f in fs}, required, False
    init: Any = schema.__init__ if isinstance(schema, type) else schema  # type: ignore[misc]
    sig = inspect.signature(init)
    hints = _hints(init)
    named = {
        k: p
        for k, p in sig.parameters.items()
        if k != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    }
    open_ = any(p.kind is p.VAR_KEYWORD for p in sig.parameters.values())
    required = {k for k, p in named.items() if p.default is p.empty}
    return {k: hints.get(k, Any) for k in named}, required, open_


def _hints(obj: Any) -> dict[str, Any]:
    try:
        return typing.get_type_hints(obj)
    except Exception:  # an annotation naming a TYPE_CHECKING-only import: check names only
        return {}


def validate(
    schema: Any,
    obj: Any,
    where: str,
    *,
    what: str = "parameter",
    allow_extra: bool = False,
    error: type[WatchdogError] = ConfigError,
) -> dict[str, Any]:
    """Check mapping ``obj`` against ``schema``'s fields; return it as a new dict.

    Args:
        schema: A class (its ``__init__``), a dataclass or a TypedDict.
        obj: The values, usually parsed JSON.
        where: Names the input at the start of each message ("--params", a file path).
        what: What one key is called in messages ("parameter", "field", "config key").
        allow_extra: Accept names the schema does not list (newer files), unchecked.
        error: The class raised, ConfigError for arguments, DatasetError for files.

    Raises:
        ``error``: ``obj`` is not an object, misses a required name, has an unknown name or a
        value of the wrong type; the one-line message names the key and what was expected.
    """
    hints, required, open_ = schema_fields(schema)
    if not isinstance(obj, collections.abc.Mapping):
        raise error(f"{where}: expected a JSON object of {what}s, got {_kind(obj)} {_show(obj)}")
    bad_keys = [k for k in obj if not isinstance(k, str)]
    if bad_keys:
        raise error(f"{where}: {what} names must be strings, got {_show(bad_keys[0])}")
    missing = sorted(required - set(obj))
    if missing:
        raise error(f"{where}: missing {what} {missing[0]!r}")
    unknown = sorted(set(obj) - set(hints))
    if unknown and not (open_ or allow_extra):
        known = ", ".join(sorted(hints)) or "none"
        raise error(f"{where}: unknown {what} {unknown[0]!r}; known: {known}")
    for key, value in obj.items():
        if key in hints and not matches(value, hints[key]):
            raise error(
                f"{where}: {what} {key!r} must be {describe(hints[key])}, got {_show(value)}"
            )
    return dict(obj)


# ----------------------------------------------------------------------------- types
def matches(value: Any, hint: Any) -> bool:
    """Whether JSON-like ``value`` is of type ``hint`` (the rules of the module docstring)."""
    if hint is Any or hint is object:
        return True
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Annotated:
        return matches(value, args[0])
    if origin is Union or origin is types.UnionType:
        return any(matches(value, a) for a in args)
    if hint is None or hint is type(None):
        return value is None
    if origin is Literal:
        return any(type(value) is type(a) and value == a for a in args)
    if hint is bool:
        return isinstance(value, bool | np.bool_)
    if hint is int:
        return _is_int(value)
    if hint is float:
        if isinstance(value, bool | np.bool_):
            return False
        return _is_int(value) or (isinstance(value, numbers.Real) and math.isfinite(value))
    if hint is str:
        return isinstance(value, str)
    base = origin or hint
    if base in (list, tuple, collections.abc.Sequence):
        return _matches_sequence(value, base, args)
    if base in (dict, collections.abc.Mapping):
        if not isinstance(value, collections.abc.Mapping):
            return False
        kt, vt = args or (Any, Any)
        return all(matches(k, kt) and matches(v, vt) for k, v in value.items())
    if isinstance(base, type):
        return isinstance(value, base)
    return True  # a typing construct this checker does not model: accept


def _is_int(value: Any) -> bool:
    """An integer that is not a bool and fits int64 (numpy's integer, so no overflow later)."""
    return (
        isinstance(value, numbers.Integral)
        and not isinstance(value, bool | np.bool_)
        and -(2**63) <= int(value) < 2**63
    )


def _matches_sequence(value: Any, base: Any, args: tuple[Any, ...]) -> bool:
    if not isinstance(value, list | tuple):
        return False
    if base is tuple and args and args[-1] is not Ellipsis:
        return len(value) == len(args) and all(map(matches, value, args))
    item = args[0] if args else Any
    return all(matches(v, item) for v in value)


def describe(hint: Any) -> str:
    """``hint`` in words, for messages ("a finite number", "a list of 2 integers", ...)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is typing.Annotated:
        return describe(args[0])
    if origin is Union or origin is types.UnionType:
        return " or ".join(describe(a) for a in args)
    if origin is Literal:
        return "one of " + ", ".join(json.dumps(a) for a in args)
    words = {
        bool: "true or false",
        int: "an integer",
        float: "a finite number",
        str: "a string",
        type(None): "null",
    }
    if hint is None or hint in words:
        return words[type(None) if hint is None else hint]
    base = origin or hint
    if base in (list, tuple, collections.abc.Sequence):
        if base is tuple and args and args[-1] is not Ellipsis:
            if len(set(args)) == 1:
                return f"a list of {len(args)} {_plural(args[0])}"
            return "a list of [" + ", ".join(describe(a) for a in args) + "]"
        return f"a list of {_plural(args[0])}" if args and args[0] is not Any else "a list"
    if base in (dict, collections.abc.Mapping):
        return "an object"
    return getattr(hint, "__name__", str(hint))


def _plural(hint: Any) -> str:
    plural = {int: "integers", float: "finite numbers", str: "strings", bool: "booleans"}
    return plural.get(hint, f"items ({describe(hint)})")


def _kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, numbers.Number):
        return "a number"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list | tuple):
        return "a list"
    return type(value).__name__


def _show(value: Any) -> str:
    try:
        text = json.dumps(value)
    except (TypeError, ValueError):
        text = repr(value)
    return text if len(text) <= _SHOW else text[: _SHOW - 3] + "..."


# ----------------------------------------------------------------------------- arguments
def json_object(text: str) -> dict[str, Any]:
    """Parse a command-line JSON object (``--params``); argparse reports the one-line error."""
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(
            f"not valid JSON ({exc.msg} at character {exc.pos}): {_show(text)}"
        ) from None
    if not isinstance(obj, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object {{...}}, got {_kind(obj)}")
    return obj


class ArgumentParser(argparse.ArgumentParser):
    """argparse whose errors are one line, ``PROG: error: MESSAGE (see 'PROG --help')``.

    argparse prints the usage text before the message; this parser prints the message alone
    and exits 2 as argparse does, so ``parse_args`` keeps its contract (SystemExit on error).
    """

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _checked(kind: type, test: Any, expect: str, name: str) -> Any:
    """An argparse ``type=`` converter: ``kind(text)`` that must pass ``test``."""

    def convert(text: str) -> Any:
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expect}, got {text!r}") from None
        if not test(value):
            raise argparse.ArgumentTypeError(f"expected {expect}, got {text!r}")
        return value

    convert.__name__ = name
    return convert


#: ``type=`` converters of the command line: each refuses a bad value in one argparse line.
count = _checked(int, lambda v: v >= 0, "an integer >= 0", "count")
positive_int = _checked(int, lambda v: v >= 1, "an integer >= 1", "positive_int")
finite_float = _checked(float, math.isfinite, "a finite number", "finite_float")
probability = _checked(float, lambda v: 0.0 < v < 1.0, "a number in (0, 1)", "probability")


def int_list(text: str) -> str:
    """A comma-separated list of integers >= 1 (``--train-sizes 5,10,25``), returned as given."""
    items = [x.strip() for x in text.split(",") if x.strip()]
    if not items or not all(x.isascii() and x.isdigit() and int(x) >= 1 for x in items):
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers >= 1 such as 5,10,25, got {text!r}"
        )
    return text
