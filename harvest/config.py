"""YAML config loaded into typed, validated frozen dataclasses.

``load_config(path, Cls)`` checks every key against the dataclass fields (unknown keys are
errors that list the valid ones), coerces ints to floats, and checks types recursively for
nested dataclasses, tuples and dicts.
"""

from __future__ import annotations

import dataclasses
import importlib.resources
import math
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import yaml

from harvest.errors import ConfigError

T = TypeVar("T")

PROJECT_ROOT = Path(__file__).resolve().parent.parent
"""The folder above the package: the project root in a checkout, site-packages when installed."""


def resource_dir(name: str) -> Path:
    """The folder of shipped YAMLs ``name`` ("configs" or "robots").

    A built wheel carries copies of the project's top-level ``configs/`` and ``robots/`` as package
    data under ``harvest/_resources/`` (see setup.py); a checkout (editable install) has no such
    copy and reads the top-level folders, which stay the source of truth.
    """
    packaged = importlib.resources.files("harvest") / "_resources" / name
    if isinstance(packaged, Path) and packaged.is_dir():
        return packaged
    return PROJECT_ROOT / name


CONFIG_DIR = resource_dir("configs")
"""The stage YAMLs (plant, render, geometric, motion, pipeline, train)."""
ROBOTS_DIR = resource_dir("robots")
"""The robot YAMLs, one per ``--robot`` name."""


_SAFE_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
"""libyaml's safe loader where PyYAML has it: the same documents, ~8x faster (a plan reads six YAMLs)."""


def read_yaml(path: str | Path) -> Any:
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError("file not found", source=str(path)) from None
    except OSError as e:
        raise ConfigError(f"cannot read ({e})", source=str(path)) from None
    try:
        return yaml.load(text, Loader=_SAFE_LOADER)
    except yaml.YAMLError as e:
        raise ConfigError(f"invalid YAML ({e})", source=str(path)) from None


_LOADED: dict[tuple[str, int, int, type], Any] = {}


def load_config(path: str | Path, cls: type[T], prepare: Callable[[Any, Path], Any] | None = None) -> T:
    """Read a YAML file into dataclass ``cls``. Memoised on the file's path, size and mtime (the
    dataclasses are frozen): a pick loads its configs without parsing YAML again. ``prepare``
    (data, path) -> data rewrites the parsed YAML first (an older layout, say); it belongs to
    ``cls``, so the memo needs no key for it."""
    try:
        st = Path(path).stat()
        key = (str(Path(path).resolve()), st.st_mtime_ns, st.st_size, cls)
    except OSError:
        key = None  # read_yaml names the problem
    if key is not None and key in _LOADED:
        return _LOADED[key]
    data = read_yaml(path)
    data = data if data is not None else {}
    if prepare is not None:
        data = prepare(data, Path(path))
    obj = from_mapping(cls, data, str(path))
    if key is not None:
        if len(_LOADED) > 64:
            _LOADED.clear()
        _LOADED[key] = obj
    return obj


def from_mapping(cls: type[T], data: Any, source: str, prefix: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, validating keys and types."""
    if not isinstance(data, dict):
        raise ConfigError(f"must be a mapping, got {type(data).__name__}", source=source, field=prefix or None)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key(s) {unknown} (valid: {', '.join(fields)})",
            source=source,
            field=f"{prefix}{unknown[0]}",
        )
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for name, f in fields.items():
        key = f"{prefix}{name}"
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError("missing required key", source=source, field=key)
            continue
        kwargs[name] = _coerce(hints[name], data[name], source, key)
    try:
        obj = cls(**kwargs)
    except ConfigError as e:  # a check across fields in __post_init__
        raise ConfigError(str(e).split(": ", 1)[-1], source=source, field=f"{prefix}{e.field}" if e.field else None) from None
    check = getattr(obj, "validate", None)
    if callable(check):
        try:
            check()
        except ConfigError as e:
            field = f"{prefix}{e.field}" if e.field and not e.field.startswith(prefix) else e.field
            raise ConfigError(str(e).split(": ", 1)[-1], source=source, field=field) from None
        except ValueError as e:
            raise ConfigError(str(e), source=source, field=prefix.rstrip(".") or None) from None
    return obj


def _coerce(tp: Any, value: Any, source: str, key: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, value, source, key)
            except ConfigError as e:
                errors.append(str(e))
        raise ConfigError(f"{value!r} does not match {tp}", source=source, field=key)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, source, f"{key}.")
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"must be a finite number, got {value!r}", source=source, field=key)
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"must be an integer, got {value!r}", source=source, field=key)
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"must be true or false, got {value!r}", source=source, field=key)
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"must be a string, got {value!r}", source=source, field=key)
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"must be a list, got {value!r}", source=source, field=key)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], v, source, f"{key}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"must have {len(args)} entries, got {len(value)}", source=source, field=key)
        return tuple(_coerce(a, v, source, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"must be a mapping, got {value!r}", source=source, field=key)
        if args:
            return {
                _coerce(args[0], k, source, f"{key}"): _coerce(args[1], v, source, f"{key}.{k}")
                for k, v in value.items()
            }
        return dict(value)
    if typing.get_origin(tp) is typing.Literal:
        if value not in args:
            raise ConfigError(f"{value!r} is not valid (valid: {', '.join(map(str, args))})", source=source, field=key)
        return value
    return value
