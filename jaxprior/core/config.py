"""Typed, documented, frozen configuration dataclasses.

Every component of jaxprior (PPO, the VQ codebook, DART's world model, STRIDE's skill prior, ...) is
configured by a ``@dataclasses.dataclass(frozen=True)`` whose fields are declared with :func:`field`.
Each field carries a one-line doc string and, where it applies, the allowed choices or inclusive
numeric bounds, so that the command line can print a help table (:func:`describe`), override any
nested value from ``dotted.key=value`` strings (:func:`override`), and reject a bad value with a
message that says what was expected (:func:`validate`). This follows the documented-``Args``
dataclass habit of CleanRL (Huang et al. 2022), kept dependency-free.

Example::

    @dataclasses.dataclass(frozen=True)
    class PPOConfig:
        learning_rate: float = field(2.5e-4, doc="Adam step size.", low=0.0)
        clip_eps: float = field(0.2, doc="PPO ratio clip (Schulman et al. 2017).", low=0, high=1)

        def __post_init__(self):
            validate(self)

    @dataclasses.dataclass(frozen=True)
    class TrainConfig:
        env: Literal["hopper", "humanoid"] = field("hopper", doc="Brax environment name.")
        hidden: tuple[int, ...] = field((64, 64), doc="MLP widths.", low=1)
        ppo: PPOConfig = field(factory=PPOConfig, doc="PPO hyper-parameters.")

    cfg = override(TrainConfig(), ["ppo.learning_rate=3e-4", "hidden=128,128"])

Supported field types: ``int``, ``float``, ``bool``, ``str``, ``Optional[T]`` (also ``T | None``),
``tuple[T, ...]`` and fixed-length ``tuple[T1, T2]``, ``Literal[...]`` and nested config dataclasses
(also ``Optional`` ones). Values are checked strictly: an ``int`` field does not take ``3.5`` nor
``True``; a ``float`` field takes an ``int`` (converted to float when parsed); tuples must be tuples
(lists are rejected at construction because a config must stay hashable, e.g. to be a static
argument of ``jax.jit``; :func:`from_dict` turns JSON lists into tuples).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import numbers
import os
import types
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal, Union

__all__ = [
    "ConfigError",
    "field",
    "to_dict",
    "from_dict",
    "override",
    "validate",
    "describe",
    "fields_without_doc",
    "save_json",
    "load_json",
    "ConfigMismatchError",
    "as_dict",
    "flatten",
    "resume_rules",
    "differences",
    "compatible",
]

_META_KEY = "jaxprior"
_NONE_WORDS = ("none", "null")
_TRUE_WORDS = ("true", "1", "yes", "on")
_FALSE_WORDS = ("false", "0", "no", "off")
_REQUIRED = object()  # marker for fields without a default in describe()


class ConfigError(ValueError):
    """A config key is unknown, a value has the wrong type, or a value breaks a choice/bound."""


# --------------------------------------------------------------------------------------------------
# Field declaration
# --------------------------------------------------------------------------------------------------


def field(
    default: Any = dataclasses.MISSING,
    *,
    doc: str,
    choices: Sequence[Any] | None = None,
    low: float | None = None,
    high: float | None = None,
    factory: Any = dataclasses.MISSING,
    inert: bool = False,
) -> Any:
    """Declare a documented config field (a ``dataclasses.field`` with metadata).

    Args:
      default: the default value (omit it, and ``factory``, for a required field).
      doc: one-line description shown by :func:`describe`; required and non-empty.
      choices: allowed values (for string enums); a ``Literal[...]`` annotation gives them too.
      low, high: inclusive numeric bounds; for a tuple field they bound every element.
      factory: zero-argument callable building the default, e.g. a nested config class.
      inert: the field never changes what a run trains (a logging or checkpoint cadence, how many checkpoints
        are kept, a cache setting, the device count the same arrays are split over), so a resumed run may set
        it differently (:func:`compatible`).

    Raises:
      TypeError: if ``doc`` is empty or both ``default`` and ``factory`` are given.
    """
    if not isinstance(doc, str) or not doc.strip():
        raise TypeError("field: doc must be a non-empty string describing the field")
    if default is not dataclasses.MISSING and factory is not dataclasses.MISSING:
        raise TypeError("field: give either default or factory, not both")
    if low is not None and high is not None and low > high:
        raise TypeError(f"field: low={low} is greater than high={high}")
    meta = {
        _META_KEY: {
            "doc": doc.strip(),
            "choices": tuple(choices) if choices is not None else None,
            "low": low,
            "high": high,
            "inert": bool(inert),
        }
    }
    if factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _meta(f: dataclasses.Field) -> dict:
    return f.metadata.get(_META_KEY, {}) if f.metadata else {}


# --------------------------------------------------------------------------------------------------
# Type introspection
# --------------------------------------------------------------------------------------------------


def _is_config_class(obj: Any) -> bool:
    return isinstance(obj, type) and dataclasses.is_dataclass(obj)


def _is_config_instance(obj: Any) -> bool:
    return dataclasses.is_dataclass(obj) and not isinstance(obj, type)


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    """Resolved annotations of a config class (handles ``from __future__ import annotations``)."""
    try:
        return typing.get_type_hints(cls)
    except Exception as e:  # a name used in an annotation is not importable from the module
        resolved = {}
        for f in dataclasses.fields(cls):
            if isinstance(f.type, str):
                raise ConfigError(
                    f"{cls.__name__}: cannot resolve the type annotation {f.type!r} of field "
                    f"{f.name!r} ({e}); define nested config classes at module level"
                ) from e
            resolved[f.name] = f.type
        return resolved


def _split_optional(tp: Any) -> tuple[Any, bool]:
    """``Optional[T]`` / ``T | None`` -> (T, True); any other type -> (tp, False)."""
    origin = typing.get_origin(tp)
    if origin is Union or origin is types.UnionType:
        args = typing.get_args(tp)
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1 and len(args) == 2:
            return rest[0], True
        raise ConfigError(f"unsupported config type {_type_name(tp)}: only Optional[T] unions are allowed")
    return tp, False


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin is Union or origin is types.UnionType:
        return " | ".join(_type_name(a) for a in typing.get_args(tp))
    if tp is type(None):
        return "None"
    if origin is Literal:
        return "{" + "|".join(str(a) for a in typing.get_args(tp)) + "}"
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"tuple[{_type_name(args[0])}, ...]"
        return "tuple[" + ", ".join(_type_name(a) for a in args) + "]"
    if isinstance(tp, type):
        return tp.__name__
    return str(tp)


def _choices_of(tp: Any, f: dataclasses.Field | None) -> tuple | None:
    """Allowed values: the field's explicit ``choices`` else the ``Literal`` arguments."""
    if f is not None and _meta(f).get("choices") is not None:
        return _meta(f)["choices"]
    inner, _ = _split_optional(tp)
    if typing.get_origin(inner) is Literal:
        return typing.get_args(inner)
    return None


# --------------------------------------------------------------------------------------------------
# Formatting helpers for messages
# --------------------------------------------------------------------------------------------------


def _fmt(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, tuple):
        inner = ", ".join(_fmt(v) for v in value)
        return f"({inner},)" if len(value) == 1 else f"({inner})"
    if _is_config_instance(value):
        return type(value).__name__ + "(...)"
    return repr(value) if isinstance(value, float) else str(value)


def _fmt_bound(b: float | None, sign: str) -> str:
    return f"{sign}inf" if b is None else str(b)


def _join(path: str, name: str) -> str:
    return f"{path}.{name}" if path else name


def _suggest(word: str, candidates: Sequence[str]) -> str:
    close = difflib.get_close_matches(word, list(candidates), n=1, cutoff=0.6)
    return f"; did you mean {close[0]!r}?" if close else ""


def _all_keys(cls: type, prefix: str = "") -> list[str]:
    """Every dotted key of a config class, nested ones included."""
    out = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        key = _join(prefix, f.name)
        out.append(key)
        inner, _ = _split_optional(hints[f.name])
        if _is_config_class(inner):
            out.extend(_all_keys(inner, key))
    return out


_LISTED_KEYS = 8  # keys of one level an unknown-key message lists before "... and N more"


def _nearest_keys(name: str, path: str, root_cls: type) -> list[str]:
    """The full dotted keys the unknown ``name`` (given at ``path``) most likely meant: the keys anywhere in the
    config whose last component is ``name`` (``num_envs`` -> ``ppo.num_envs``; at most 3), else the one key whose
    last component is the closest to it (``difflib`` ratio >= 0.6; a key next to ``path`` wins a tie, then the
    shorter one)."""
    keys = _all_keys(root_cls)
    exact = sorted((k for k in keys if k.rsplit(".", 1)[-1] == name), key=lambda k: (len(k), k))
    if exact:
        return exact[:3]
    scored = []
    for k in keys:
        parent, _, leaf = k.rpartition(".")
        ratio = difflib.SequenceMatcher(None, name, leaf).ratio()
        if ratio >= 0.6:
            scored.append((-ratio, parent != path, len(k), k))
    return [min(scored)[3]] if scored else []


def _unknown_key_error(cls: type, name: str, path: str, root_cls: type) -> ConfigError:
    """ConfigError for ``name`` not being a field of ``cls``: the nearest full key paths first, then (at most
    :data:`_LISTED_KEYS` of) the keys allowed at that level."""
    allowed = [f.name for f in dataclasses.fields(cls)]
    near = [repr(k) for k in _nearest_keys(name, path, root_cls)]
    hint = ""
    if near:
        hint = "; did you mean " + (near[0] if len(near) == 1 else ", ".join(near[:-1]) + " or " + near[-1]) + "?"
    shown = ", ".join(allowed[:_LISTED_KEYS])
    if len(allowed) > _LISTED_KEYS:
        shown += f", ... and {len(allowed) - _LISTED_KEYS} more: --help-config lists every key"
    return ConfigError(f"unknown config key {name!r} at {_join(path, name)!r} in {cls.__name__}{hint} "
                       f"(allowed there: {shown})")


# --------------------------------------------------------------------------------------------------
# Value checking (types, choices, bounds)
# --------------------------------------------------------------------------------------------------


def _check_scalar_type(value: Any, tp: Any, path: str) -> None:
    expected = None
    if tp is bool:
        ok = isinstance(value, bool)
        expected = "bool"
    elif tp is int:
        ok = isinstance(value, numbers.Integral) and not isinstance(value, bool)
        expected = "int"
    elif tp is float:
        ok = isinstance(value, numbers.Real) and not isinstance(value, bool)
        expected = "float"
    elif tp is str:
        ok = isinstance(value, str)
        expected = "str"
    else:
        raise ConfigError(f"{path}: unsupported config type {_type_name(tp)}")
    if not ok:
        raise ConfigError(f"{path}={_fmt(value)} has type {type(value).__name__}, expected {expected}")


def _check_bounds(value: Any, low: float | None, high: float | None, label: str) -> None:
    if low is None and high is None:
        return
    if not isinstance(value, numbers.Real) or isinstance(value, bool):
        return
    if (low is not None and not value >= low) or (high is not None and not value <= high):
        raise ConfigError(
            f"{label}={_fmt(value)} is out of range [{_fmt_bound(low, '-')}, {_fmt_bound(high, '')}]"
        )


def _check_value(value: Any, tp: Any, f: dataclasses.Field | None, path: str) -> None:
    """Check one field value against its annotation and its field metadata (recursively)."""
    inner, optional = _split_optional(tp)
    if value is None:
        if optional:
            return
        raise ConfigError(f"{path}=None but the field has type {_type_name(tp)} (not Optional)")
    meta = _meta(f) if f is not None else {}
    origin = typing.get_origin(inner)
    if _is_config_class(inner):
        if not isinstance(value, inner):
            raise ConfigError(
                f"{path} must be a {inner.__name__} config, got {type(value).__name__}"
            )
        _validate(value, path)
        return
    if origin is tuple:
        if not isinstance(value, tuple):
            raise ConfigError(
                f"{path}={_fmt(value) if not isinstance(value, list) else value!r} has type "
                f"{type(value).__name__}, expected {_type_name(inner)} (a tuple keeps configs hashable)"
            )
        args = typing.get_args(inner)
        if len(args) == 2 and args[1] is Ellipsis:
            elem_types = [args[0]] * len(value)
        else:
            if len(value) != len(args):
                raise ConfigError(
                    f"{path}={_fmt(value)} has {len(value)} elements, expected {len(args)} "
                    f"({_type_name(inner)})"
                )
            elem_types = list(args)
        for i, (v, et) in enumerate(zip(value, elem_types)):
            _check_value(v, et, None, f"{path}[{i}]")
            _check_bounds(v, meta.get("low"), meta.get("high"), f"{path}[{i}]")
        return
    if origin is Literal:
        allowed = typing.get_args(inner)
        if not any(value == a and type(value) is type(a) for a in allowed):
            raise ConfigError(
                f"{path}={_fmt(value)} is not one of {', '.join(_fmt(a) for a in allowed)}"
                f"{_suggest(str(value), [str(a) for a in allowed])}"
            )
    else:
        _check_scalar_type(value, inner, path)
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(
            f"{path}={_fmt(value)} is not one of {', '.join(_fmt(c) for c in choices)}"
            f"{_suggest(str(value), [str(c) for c in choices])}"
        )
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        _check_bounds(value, meta.get("low"), meta.get("high"), path)


def _validate(cfg: Any, prefix: str) -> None:
    cls = type(cfg)
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        _check_value(getattr(cfg, f.name), hints[f.name], f, _join(prefix, f.name))


def validate(cfg: Any) -> Any:
    """Check every field of ``cfg`` (recursively) against its type, choices and bounds.

    Usable in a config's ``__post_init__`` (``validate(self)``); :func:`from_dict` and
    :func:`override` call it too. Returns ``cfg`` unchanged so it can be chained.

    Raises:
      ConfigError: e.g. ``"ppo.clip_eps=1.5 is out of range [0, 1]"`` or
        ``"env='hoper' is not one of 'hopper', 'humanoid'; did you mean 'hopper'?"``.
    """
    if not _is_config_instance(cfg):
        raise ConfigError(f"validate: expected a config dataclass instance, got {type(cfg).__name__}")
    _validate(cfg, "")
    return cfg


# --------------------------------------------------------------------------------------------------
# Dictionaries and JSON
# --------------------------------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    if _is_config_instance(value):
        return to_dict(value)
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return value
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    raise ConfigError(f"to_dict: cannot serialise value {value!r} of type {type(value).__name__}")


def to_dict(cfg: Any) -> dict[str, Any]:
    """Nested, JSON-serialisable dict of a config (tuples become lists, nested configs dicts)."""
    if not _is_config_instance(cfg):
        raise ConfigError(f"to_dict: expected a config dataclass instance, got {type(cfg).__name__}")
    return {f.name: _plain(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}


def _coerce(value: Any, tp: Any, path: str, root_cls: type) -> Any:
    """Turn a JSON-like value into the field's Python type (lists -> tuples, dicts -> configs).

    Only lossless conversions are made: int -> float, integral float -> int (JSON writes 1e6 as a
    float). Anything else is left for :func:`_check_value` to reject with a message.
    """
    inner, _ = _split_optional(tp)
    if value is None:
        return None
    origin = typing.get_origin(inner)
    if _is_config_class(inner):
        if isinstance(value, inner):
            return value
        if isinstance(value, Mapping):
            return _from_dict(inner, value, path, root_cls)
        raise ConfigError(
            f"{path} must be a mapping of {inner.__name__} fields, got {type(value).__name__} {value!r}"
        )
    if origin is tuple and isinstance(value, (list, tuple)):
        args = typing.get_args(inner)
        if len(args) == 2 and args[1] is Ellipsis:
            elem_types = [args[0]] * len(value)
        elif len(args) == len(value):
            elem_types = list(args)
        else:
            return tuple(value)  # wrong length: reported by _check_value
        return tuple(_coerce(v, et, f"{path}[{i}]", root_cls) for i, (v, et) in enumerate(zip(value, elem_types)))
    if inner is float and isinstance(value, numbers.Real) and not isinstance(value, bool):
        return float(value)
    if inner is int and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


def _from_dict(cls: type, d: Mapping[str, Any], prefix: str, root_cls: type) -> Any:
    if not isinstance(d, Mapping):
        raise ConfigError(f"from_dict: {prefix or cls.__name__} must be a mapping, got {type(d).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    for key in d:
        if key not in names:
            raise _unknown_key_error(cls, str(key), prefix, root_cls)
    hints = _hints(cls)
    kwargs = {}
    for f in dataclasses.fields(cls):
        path = _join(prefix, f.name)
        if f.name in d:
            value = _coerce(d[f.name], hints[f.name], path, root_cls)
            _check_value(value, hints[f.name], f, path)
            kwargs[f.name] = value
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"from_dict: required key {path!r} of {cls.__name__} is missing")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        raise ConfigError(f"from_dict: cannot build {cls.__name__} at {prefix or '<root>'!r}: {e}") from e


def from_dict(cls: type, d: Mapping[str, Any]) -> Any:
    """Build a config of class ``cls`` from a (nested) dict such as :func:`to_dict` returns.

    Strict on keys: an unknown key raises :class:`ConfigError` naming the key, its dotted path, the
    allowed keys and a ``difflib`` "did you mean" suggestion. Missing keys take their defaults, so a
    partial dict (e.g. a preset that changes a few values) is fine. The result is validated.
    """
    if not _is_config_class(cls):
        raise ConfigError(f"from_dict: expected a config dataclass class, got {cls!r}")
    return validate(_from_dict(cls, d, "", cls))


def save_json(cfg: Any, path: str | os.PathLike) -> Path:
    """Write ``to_dict(cfg)`` as indented JSON to ``path`` (parents created); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(to_dict(cfg), indent=2) + "\n")
    return path


def load_json(cls: type, path: str | os.PathLike) -> Any:
    """Read a config of class ``cls`` saved by :func:`save_json` (strict, see :func:`from_dict`)."""
    with open(path) as fh:
        return from_dict(cls, json.load(fh))


# --------------------------------------------------------------------------------------------------
# Command-line overrides
# --------------------------------------------------------------------------------------------------


def _strip_quotes(text: str) -> str:
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    return text


def _parse_text(text: str, tp: Any, f: dataclasses.Field | None, path: str) -> Any:
    """Parse the right-hand side of ``key=value`` according to the field type ``tp``."""
    raw = text.strip()
    inner, optional = _split_optional(tp)
    if optional and raw.lower() in _NONE_WORDS:
        return None
    origin = typing.get_origin(inner)

    def bad(expected: str) -> ConfigError:
        return ConfigError(f"bad value for {path!r}: {text!r} is not {expected}")

    if _is_config_class(inner):
        raise ConfigError(
            f"bad value for {path!r}: {text!r}; {path} is a nested {inner.__name__} config, set its "
            f"fields instead (e.g. {path}.{dataclasses.fields(inner)[0].name}=...)"
            + (" or use 'none'" if optional else "")
        )
    if origin is tuple:
        body = raw
        if len(body) >= 2 and body[0] + body[-1] in ("()", "[]"):
            body = body[1:-1]
        parts = [p.strip() for p in body.split(",")]
        if parts and parts[-1] == "":
            parts = parts[:-1]  # "(64,)" or "64," -> one element
        if parts == [""]:
            parts = []
        args = typing.get_args(inner)
        if len(args) == 2 and args[1] is Ellipsis:
            elem_types = [args[0]] * len(parts)
        elif len(args) == len(parts):
            elem_types = list(args)
        else:
            raise bad(f"a {_type_name(inner)} (expected {len(args)} comma-separated values, got {len(parts)})")
        return tuple(_parse_text(p, et, None, f"{path}[{i}]") for i, (p, et) in enumerate(zip(parts, elem_types)))
    if origin is Literal:
        allowed = typing.get_args(inner)
        word = _strip_quotes(raw)
        for a in allowed:
            if isinstance(a, bool):
                if word.lower() in (_TRUE_WORDS if a else _FALSE_WORDS):
                    return a
            elif str(a) == word:
                return a
        raise ConfigError(
            f"bad value for {path!r}: {text!r} is not one of {', '.join(_fmt(a) for a in allowed)}"
            f"{_suggest(word, [str(a) for a in allowed])}"
        )
    if inner is bool:
        low = raw.lower()
        if low in _TRUE_WORDS:
            return True
        if low in _FALSE_WORDS:
            return False
        raise bad("a bool (use true/false, 1/0, yes/no or on/off)")
    if inner is int:
        try:
            return int(raw)
        except ValueError:
            pass
        try:
            as_float = float(raw)  # allow "1e6" for step counts
        except ValueError:
            raise bad("an int") from None
        if not as_float.is_integer():
            raise bad("an int")
        return int(as_float)
    if inner is float:
        try:
            return float(raw)
        except ValueError:
            raise bad("a float") from None
    if inner is str:
        return _strip_quotes(raw)
    raise ConfigError(f"{path}: unsupported config type {_type_name(inner)}")


class _Changes(dict):
    """Overrides of one nested config, gathered before it is rebuilt: field name -> value or ``_Changes``."""


def _gather(cfg: Any, parts: list[str], text: str, prefix: str, root_cls: type, changes: _Changes) -> None:
    """Parse one ``dotted.key=value`` into ``changes`` (keys checked against ``cfg``'s class, value by type)."""
    cls = type(cfg)
    name = parts[0]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    if name not in fields:
        raise _unknown_key_error(cls, name, prefix, root_cls)
    f = fields[name]
    tp = _hints(cls)[name]
    path = _join(prefix, name)
    if len(parts) == 1:
        value = _parse_text(text, tp, f, path)
        value = _coerce(value, tp, path, root_cls)
        _check_value(value, tp, f, path)
        changes[name] = value
        return
    inner, _ = _split_optional(tp)
    if not _is_config_class(inner):
        raise ConfigError(
            f"config key {'.'.join([path] + parts[1:])!r}: {path} is a {_type_name(tp)}, "
            f"not a nested config"
        )
    child = _nested_child(cfg, name, inner, path)
    sub = changes.get(name)
    if not isinstance(sub, _Changes):
        sub = changes[name] = _Changes()
    _gather(child, parts[1:], text, path, root_cls, sub)


def _nested_child(cfg: Any, name: str, inner: type, path: str) -> Any:
    child = getattr(cfg, name)
    if child is None:
        # Setting a field of an Optional nested config that is None starts from its defaults.
        try:
            child = inner()
        except TypeError as e:
            raise ConfigError(f"{path} is None and {inner.__name__} has required fields: {e}") from e
    return child


def _rebuild(cfg: Any, changes: _Changes, prefix: str, items: dict[str, str]) -> Any:
    """``cfg`` with every gathered change applied in one ``dataclasses.replace`` per nested config, so that its
    checks (``__post_init__``) see all of them at once: ``num_down=3 channel_mult=(1,1,1,1)`` is valid together,
    though neither is valid alone."""
    values = {}
    for name, change in changes.items():
        path = _join(prefix, name)
        if isinstance(change, _Changes):
            inner, _ = _split_optional(_hints(type(cfg))[name])
            change = _rebuild(_nested_child(cfg, name, inner, path), change, path, items)
        values[name] = change
    try:
        return dataclasses.replace(cfg, **values)
    except ConfigError:
        raise
    except (TypeError, ValueError) as e:
        given = " ".join(f"{k}={v!r}" for k, v in items.items() if k == prefix or k.startswith(prefix + ".")
                         or not prefix)
        raise ConfigError(f"override {given}: {e}") from e


def override(cfg: Any, overrides: Sequence[str]) -> Any:
    """Return a copy of ``cfg`` with ``dotted.key=value`` overrides applied (a key given twice: the last wins).

    Each nested config is rebuilt once with all of its overrides, so its checks see them together.

    Values are parsed by the field's type:
      * ``int``: ``64``, ``1_000``, ``1e6`` (an integral float); ``float``: ``3e-4``, ``inf``;
      * ``bool``: ``true/false``, ``1/0``, ``yes/no``, ``on/off`` (case-insensitive);
      * ``str`` / ``Literal``: the text (surrounding quotes stripped), checked against the choices;
      * ``tuple[int, ...]``: ``(64,64)``, ``[64, 64]``, ``64,64``, ``(64,)``, ``()``;
      * ``Optional[T]``: ``none`` or ``null`` gives ``None`` (so an ``Optional[str]`` cannot be set
        to the literal word "none"), anything else parses as ``T``.
    Setting ``a.b=...`` where the ``Optional`` nested config ``a`` is ``None`` first builds ``a``
    from its class defaults. A whole nested config cannot be given as one value.

    Raises:
      ConfigError: unknown key (with allowed keys and a suggestion), a malformed item (no ``=``),
        or a bad value (naming the key, the value and the expected type or choices).
    """
    if isinstance(overrides, str):
        raise ConfigError(f"override: overrides must be a sequence of 'key=value' strings, got the string {overrides!r}")
    if not _is_config_instance(cfg):
        raise ConfigError(f"override: expected a config dataclass instance, got {type(cfg).__name__}")
    root_cls = type(cfg)
    changes = _Changes()
    items: dict[str, str] = {}
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise ConfigError(f"override: expected 'dotted.key=value', got {item!r}")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not p for p in parts):
            raise ConfigError(f"override: malformed key {key!r} in {item!r}")
        _gather(cfg, parts, text, "", root_cls, changes)
        items[key] = text
    if changes:
        cfg = _rebuild(cfg, changes, "", items)
    return validate(cfg)


# --------------------------------------------------------------------------------------------------
# Help text
# --------------------------------------------------------------------------------------------------


def _rows(cls: type, cfg: Any, prefix: str) -> list[tuple[str, str, str, list[str]]]:
    rows = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        key = _join(prefix, f.name)
        tp = hints[f.name]
        if cfg is not None:
            value = getattr(cfg, f.name)
        elif f.default is not dataclasses.MISSING:
            value = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
        else:
            value = _REQUIRED
        inner, _ = _split_optional(tp)
        if _is_config_class(inner) and value is not None and value is not _REQUIRED:
            rows.extend(_rows(type(value), value, key))
            continue
        meta = _meta(f)
        # The doc column is a list of unbreakable units: the doc's words, then the constraints.
        units = (meta.get("doc") or "(undocumented)").split()
        choices = _choices_of(tp, f)
        if choices is not None and typing.get_origin(inner) is not Literal:
            units.append("(choices: " + ", ".join(str(c) for c in choices) + ")")
        if meta.get("low") is not None or meta.get("high") is not None:
            units.append(f"(range [{_fmt_bound(meta.get('low'), '-')}, {_fmt_bound(meta.get('high'), '')}])")
        shown = "<required>" if value is _REQUIRED else _fmt(value)
        rows.append((key, _type_name(tp), shown, units))
    return rows


def _wrap_units(units: Sequence[str], width: int) -> list[str]:
    """Greedy line filling that never breaks inside a unit (so "[0, 1]" stays on one line)."""
    lines: list[str] = []
    cur = ""
    for u in units:
        if cur and len(cur) + 1 + len(u) > width:
            lines.append(cur)
            cur = u
        else:
            cur = f"{cur} {u}" if cur else u
    lines.append(cur)
    return lines


def describe(cls_or_cfg: Any, *, width: int = 100) -> str:
    """A readable table of every (nested) field, ``width`` columns wide: dotted key, type, default or current
    value on one line, the key's meaning (doc and constraints) wrapped below it, indented.

    Given a class, the value column shows defaults (a factory default is built to show its
    fields); given an instance, it shows the instance's values. Used by
    ``jaxprior <prior> <verb> --help-config``. A value too long for its line is wrapped in its column; no
    line is wider than ``width`` unless a single word is (a doc never breaks inside a unit such as "[0, 1]").
    """
    if _is_config_instance(cls_or_cfg):
        cls, cfg, value_head = type(cls_or_cfg), cls_or_cfg, "value"
    elif _is_config_class(cls_or_cfg):
        cls, cfg, value_head = cls_or_cfg, None, "default"
    else:
        raise ConfigError(f"describe: expected a config dataclass or instance, got {cls_or_cfg!r}")
    rows = _rows(cls, cfg, "")
    head = ("key", "type", value_head, ["meaning"])
    key_w = max(len(head[0]), *(len(r[0]) for r in rows)) if rows else len(head[0])
    type_w = min(max(len(head[1]), *(len(r[1]) for r in rows)) if rows else len(head[1]), 26)
    value_w = max(width - key_w - type_w - 4, 12)
    doc_indent = 4

    def line(cols: Sequence[Any]) -> str:
        values = _wrap_units(str(cols[2]).replace(", ", ",\0").split("\0"), value_w)
        values = [v.replace(",", ", ").replace(",  ", ", ").rstrip() for v in values]
        first = f"{cols[0].ljust(key_w)}  {cols[1].ljust(type_w)}  {values[0]}".rstrip()
        out = [first] + [" " * (key_w + type_w + 4) + v for v in values[1:]]
        units = [part for u in cols[3] for part in (u.split() if len(u) > width - doc_indent else [u])]
        out += [" " * doc_indent + w for w in _wrap_units(units, width - doc_indent)]
        return "\n".join(out)

    rule = "  ".join("-" * w for w in (key_w, type_w, min(value_w, 20)))
    lines = [f"{cls.__name__}", line(head), rule]
    lines += [line(r) for r in rows]
    return "\n".join(lines)


def fields_without_doc(cls: type) -> list[str]:
    """Dotted keys of fields (nested included) declared without a :func:`field` doc string."""
    if _is_config_instance(cls):
        cls = type(cls)
    if not _is_config_class(cls):
        raise ConfigError(f"fields_without_doc: expected a config dataclass, got {cls!r}")
    missing = []

    def walk(c: type, prefix: str, seen: tuple) -> None:
        hints = _hints(c)
        for f in dataclasses.fields(c):
            key = _join(prefix, f.name)
            if not _meta(f).get("doc"):
                missing.append(key)
            inner, _ = _split_optional(hints[f.name])
            if _is_config_class(inner) and inner not in seen:
                walk(inner, key, seen + (inner,))

    walk(cls, "", (cls,))
    return missing



# --------------------------------------------------------------------------------------------------
# Resuming: which saved configs a run may continue under
# --------------------------------------------------------------------------------------------------
#
# One rule, declared on the config classes themselves: a resumed run must have the saved config, except in
#   * its *inert* fields (``field(..., inert=True)``: cadences, kept checkpoints, cache settings, the device
#     count), which never change what is trained, and
#   * its *budget* keys, the run's length, listed by the class that is a whole run in a class attribute
#     ``RESUME_BUDGET = {"dotted.key": "counter"}``: the key may grow (a finished run is extended), and the
#     run driver refuses it below the checkpoint metadata's ``counter`` (what was done).
# Every chapter's resume (``jaxprior.core.driver.check_run``, the reward experiment's ``config.json``) asks
# :func:`compatible`.


class ConfigMismatchError(ConfigError):
    """A saved config differs from the requested one outside the keys a resume may change; ``lines`` names each
    differing key (``key: saved X, requested Y``)."""

    def __init__(self, message: str, lines: Sequence[str] = ()):
        super().__init__(message)
        self.lines = list(lines)


def as_dict(obj: Any) -> dict[str, Any]:
    """A config instance, or a mapping whose values may be config instances, as a plain JSON-ready dict."""
    if _is_config_instance(obj):
        return to_dict(obj)
    if not isinstance(obj, Mapping):
        raise ConfigError(f"as_dict: expected a config instance or a mapping, got {type(obj).__name__}")
    return {str(k): as_dict(v) if (_is_config_instance(v) or isinstance(v, Mapping)) else _plain(v)
            for k, v in obj.items()}


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested dict as ``{dotted.key: value}`` (an empty dict stays a value)."""
    flat: dict[str, Any] = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


def resume_rules(obj: Any) -> tuple[frozenset[str], dict[str, str]]:
    """``(inert keys, {budget key: counter})`` of a config instance or class, or of a mapping whose values may be
    config instances (its plain values have no rule), as dotted keys of :func:`as_dict`'s dict."""
    inert: set[str] = set()
    budget: dict[str, str] = {}

    def walk(value: Any, prefix: str) -> None:
        if isinstance(value, Mapping):
            for k, v in value.items():
                walk(v, _join(prefix, str(k)))
            return
        cls = value if _is_config_class(value) else type(value) if _is_config_instance(value) else None
        if cls is None:
            return
        for key, counter in dict(getattr(cls, "RESUME_BUDGET", {}) or {}).items():
            budget[_join(prefix, key)] = counter
        hints = _hints(cls)
        for f in dataclasses.fields(cls):
            key = _join(prefix, f.name)
            inner, _ = _split_optional(hints[f.name])
            if _meta(f).get("inert"):
                inert.add(key)
            elif _is_config_class(inner):
                child = getattr(value, f.name) if _is_config_instance(value) else inner
                walk(child if child is not None else inner, key)

    walk(obj, "")
    return frozenset(inert), budget


_ABSENT = object()


def _json_form(value: Any) -> Any:
    return json.loads(json.dumps(value))


def differences(saved: Mapping[str, Any], requested: Any) -> list[str]:
    """``key: saved X, requested Y`` for every dotted key in which ``requested`` (a config instance, or a mapping
    of them) differs from the ``saved`` dict, outside its inert and budget keys (:func:`resume_rules`). Values
    compare as they read back from JSON (a tuple equals a list, ``3`` equals ``3.0``, ``True`` is not ``1``)."""
    inert, budget = resume_rules(requested)
    old = flatten(_json_form(dict(saved)))
    new = flatten(_json_form(as_dict(requested)))
    lines = []
    for key in sorted(set(old) | set(new)):
        if key in inert or key in budget or any(key.startswith(k + ".") for k in inert):
            continue
        a, b = old.get(key, _ABSENT), new.get(key, _ABSENT)
        if a == b and isinstance(a, bool) == isinstance(b, bool):
            continue
        shown = ["<absent>" if v is _ABSENT else repr(v) for v in (a, b)]
        lines.append(f"{key}: saved {shown[0]}, requested {shown[1]}")
    return lines


def compatible(saved: Mapping[str, Any], requested: Any, *, where: str = "the saved config") -> None:
    """Refuse (:class:`ConfigMismatchError`, listing at most 10 keys) a ``requested`` config that a run saved
    with ``saved`` may not continue under (:func:`differences`)."""
    lines = differences(saved, requested)
    if lines:
        shown = "; ".join(lines[:10]) + (f"; ... and {len(lines) - 10} more" if len(lines) > 10 else "")
        raise ConfigMismatchError(f"{where} differs in {len(lines)} key(s): {shown}", lines)
