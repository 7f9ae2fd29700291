"""Strict YAML loading into frozen dataclasses.

Every unknown or missing key is a :class:`~qafttc_mav.errors.ConfigError` naming the key (with its
dotted path) and the file, so a typo never silently falls back to a default.

Input is bounded before it is used: a config file is at most MAX_CONFIG_BYTES, YAML aliases
(``*name``, which can expand a small file into billions of nodes) are refused, and an error
message quotes at most a short prefix of a value (:func:`short`).
"""

from __future__ import annotations

import dataclasses
import math
import reprlib
import re
import typing
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError

REPO_CONFIGS = Path(__file__).resolve().parents[2] / "configs"
MAX_CONFIG_BYTES = 1 << 20       # ours are a few kB; a scenario at its limits (1000 steps) ~100 kB
SHORT_REPR = 60                  # characters of a value quoted in an error message


def short(value: Any) -> str:
    """``repr(value)`` cut to SHORT_REPR characters, without building more of it than that."""
    r = reprlib.Repr()
    r.maxstring = r.maxother = r.maxlong = SHORT_REPR
    r.maxlist = r.maxtuple = r.maxdict = r.maxset = 8
    r.maxlevel = 3
    text = r.repr(value)
    return text if len(text) <= SHORT_REPR else text[:SHORT_REPR - 3] + "..."


class ConfigLoader(yaml.SafeLoader):
    """PyYAML's safe loader with YAML 1.2's floats: PyYAML resolves by YAML 1.1, where ``1e9``,
    ``1.0e9`` and ``1E-3`` (no dot, or no exponent sign) are strings; here they are numbers too.
    Everything YAML 1.1 already reads as a float or an int is unchanged."""


def _no_alias(loader: ConfigLoader, parent, index):
    """Compose a node, refusing an alias (``*name``): aliases are how a few bytes of YAML
    become a document of billions of nodes, and no config of ours needs one."""
    if loader.check_event(yaml.events.AliasEvent):
        event = loader.peek_event()
        raise yaml.composer.ComposerError(None, None, f"alias *{event.anchor} not allowed "
                                          "(write the value out)", event.start_mark)
    return yaml.SafeLoader.compose_node(loader, parent, index)


ConfigLoader.compose_node = _no_alias
ConfigLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


def resolve_named(name_or_path: str | Path, directory: Path, what: str) -> Path:
    """A config file by path or by name, from any working directory: a path that exists as
    given; a relative path that exists under the repository ("configs/campaigns/smoke.yaml");
    a bare name in ``directory`` ("scenario2"). A name that is not there is a ConfigError that
    lists the ones there are; a path that is nowhere is returned as given (load_yaml says it
    cannot be read)."""
    p = Path(name_or_path)
    if p.exists():
        return p
    if p.suffix in (".yaml", ".yml") or len(p.parts) > 1:
        in_repo = REPO_CONFIGS.parent / p
        return in_repo if not p.is_absolute() and in_repo.exists() else p
    q = directory / f"{p.name}.yaml"
    if not q.exists():
        names = sorted(f.stem for f in directory.glob("*.yaml"))
        raise ConfigError(q, "<file>", f"no {what} named {p.name!r} in {directory}; there are: "
                                       f"{', '.join(names)}")
    return q


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; a missing file or a non-mapping top level is a ConfigError."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_CONFIG_BYTES + 1)
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror}") from exc
    if len(raw) > MAX_CONFIG_BYTES:
        raise ConfigError(path, "<file>", f"larger than {MAX_CONFIG_BYTES} bytes: not a config "
                          "file of ours")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(path, "<file>", f"not UTF-8 text (byte {exc.start})") from exc
    try:
        data = yaml.load(text, Loader=ConfigLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = " ".join(str(getattr(exc, "problem", None) or exc).split())
        raise ConfigError(path, "<file>", f"not valid YAML{where}: {problem}") from exc
    if not isinstance(data, dict):
        raise ConfigError(path, "<top>", "must be a mapping")
    return data


def _convert(value: Any, hint: Any, path: Path, key: str) -> Any:
    origin = typing.get_origin(hint)
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise ConfigError(path, key, f"must be a mapping, got {type(value).__name__}")
        return from_mapping(hint, value, path, prefix=key + ".")
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, key, "must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], path, f"{key}[{i}]") for i, v in enumerate(value))
        if len(args) != len(value):
            raise ConfigError(path, key, f"must have {len(args)} entries, got {len(value)}")
        return tuple(_convert(v, a, path, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if origin is typing.Union or str(origin) == "<class 'types.UnionType'>":
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if value is None:
            return None
        # a list goes to the union's tuple member (``float | tuple[float, ...]``)
        seq = [a for a in args if typing.get_origin(a) is tuple]
        if isinstance(value, (list, tuple)) and seq:
            return _convert(value, seq[0], path, key)
        scalar = [a for a in args if typing.get_origin(a) is not tuple]
        return _convert(value, (scalar or args)[0], path, key)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(path, key, f"must be a number, got {short(value)}")
        if not math.isfinite(float(value)):
            raise ConfigError(path, key, f"must be finite, got {short(value)}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(path, key, f"must be an integer, got {short(value)}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, key, f"must be true or false, got {short(value)}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(path, key, f"must be a string, got {short(value)}")
        return value
    return value


def from_mapping(cls, data: dict, path: str | Path, prefix: str = ""):
    """Build dataclass ``cls`` from ``data``; unknown, missing or mistyped keys raise ConfigError.

    Fields with a default may be omitted. After construction, ``cls.validate()`` (if present) may
    raise ``ValueError(key, problem)`` which is turned into a ConfigError naming the key.
    """
    path = Path(path)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in data:
        if key not in fields:
            raise ConfigError(path, prefix + str(key), f"unknown key (expected one of: {', '.join(fields)})")
    kwargs = {}
    for name, f in fields.items():
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(path, prefix + name, "missing")
            continue
        kwargs[name] = _convert(data[name], hints[name], path, prefix + name)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if validate is not None:
        try:
            validate()
        except ValueError as exc:
            key, problem = exc.args if len(exc.args) == 2 else ("<value>", str(exc))
            raise ConfigError(path, prefix + key, problem) from exc
    return obj


def require_positive(obj, *names: str) -> None:
    """Raise ValueError(name, ...) for the first listed field that is not > 0."""
    for n in names:
        v = getattr(obj, n)
        if not v > 0:
            raise ValueError(n, f"must be > 0, got {v}")


def require_within(obj, name: str, lo: float, hi: float) -> None:
    """Raise ValueError(name, ...) when the field is not within [lo, hi] (NaN is not)."""
    v = getattr(obj, name)
    if not lo <= v <= hi:
        raise ValueError(name, f"must be within [{lo:g}, {hi:g}], got {v}")
