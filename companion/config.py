"""One TOML file for everything: ``paddypilot.toml``.

Each section is one frozen dataclass of the package that owns it::

    [detector]   vision.DetectorConfig
    [camera]     guidance.CameraConfig     (mounting height and pitch are required)
    [guidance]   guidance.GuidanceConfig
    [run]        companion.run.RunConfig
    [coverage]   guidance.CoverageConfig   (a pass over the field, lane after lane)
    [run.link]   companion.link.LinkConfig  (the autopilot's link, held by RunConfig)

Keys are the dataclass fields, with their units in their names. Unknown keys, wrong
types and impossible values are rejected at start with the section, key, value and what
is allowed (:class:`ConfigError`).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from paddypilot.companion.run import RunConfig
from paddypilot.guidance.config import CameraConfig, CoverageConfig, GuidanceConfig
from paddypilot.vision import DetectorConfig


class ConfigError(ValueError):
    """A configuration value that cannot be used; the message names key and value."""


def _check_type(section: str, key: str, value: Any, hint: Any) -> Any:
    """Return ``value`` converted to ``hint`` where that is lossless, else raise."""
    where = f"[{section}] {key} = {value!r}"
    origin = get_origin(hint)
    if origin is Literal:
        if value not in get_args(hint):
            raise ConfigError(f"{where}: must be one of {list(get_args(hint))}")
        return value
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(hint) if a is not type(None)]
        if value is None:
            return None
        for a in args:
            try:
                return _check_type(section, key, value, a)
            except ConfigError:
                continue
        raise ConfigError(f"{where}: expected {hint}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list")
        args = get_args(hint)
        item = args[0] if args else Any
        try:
            return tuple(_check_type(section, key, v, item) for v in value)
        except ConfigError as e:  # name the whole list the user wrote, then the item
            raise ConfigError(f"{where}: {str(e).split(': ', 1)[-1]} in every item") from None
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected a whole number")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number")
        if not math.isfinite(value):  # TOML spells nan and inf; no setting means them
            raise ConfigError(f"{where}: expected a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string")
        return value
    return value


def _table(section: str, key: str, value: Any, cls: type) -> Any:
    """A field that is itself a section (``[run.link]``), from its TOML table."""
    if not isinstance(value, dict):
        raise ConfigError(f"[{section}] {key} = {value!r}: must be a table "
                          f"([{section}.{key}])")
    return build_section(cls, f"{section}.{key}", value)


def _hints(unknown: list[str], known: Any) -> str:
    """What each unknown name was probably meant to be: a near spelling of a known one,
    or a key of another section (a key written outside its section, or in the wrong
    one). ``""`` when nothing is near."""
    homes: dict[str, list[str]] = {}
    for section, cls in tables().items():
        for f in dataclasses.fields(cls):
            homes.setdefault(f.name, []).append(f"[{section}]")
    said = []
    for name in unknown:
        if near := difflib.get_close_matches(name, list(known), n=1, cutoff=0.8):
            said.append(f"{name!r}: did you mean {near[0]!r}?")
        elif name in homes:
            said.append(f"{name!r} is a key of {' and '.join(homes[name])}")
    return f" ({'; '.join(said)})" if said else ""


def build_section(cls: type, section: str, values: dict[str, Any]) -> Any:
    """Construct dataclass ``cls`` from a TOML table, validating every key (and the
    tables of fields that are dataclasses themselves)."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(values) - set(fields))
    if unknown:
        raise ConfigError(f"[{section}]: unknown key(s) {unknown}{_hints(unknown, fields)}; "
                          f"known keys: {sorted(fields)}")
    kwargs = {k: _table(section, k, v, hints[k]) if dataclasses.is_dataclass(hints[k])
              else _check_type(section, k, v, hints[k]) for k, v in values.items()}
    missing = [n for n, f in fields.items() if n not in kwargs
               and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(f"[{section}]: required key(s) missing: {missing}")
    try:
        return cls(**kwargs)
    except ValueError as e:
        # The dataclass names the rule; add the values it was given for the keys the
        # rule names (all given values when it names none), so the message says both.
        named = {k: v for k, v in values.items() if k in str(e)} or values
        given = ", ".join(f"{k} = {v!r}" for k, v in named.items())
        raise ConfigError(f"[{section}] {given}: {e}") from None


@dataclass(frozen=True)
class Config:
    """The whole configuration; sections not in the file keep their defaults (the
    camera has none: it is None until configured)."""

    detector: DetectorConfig
    camera: CameraConfig | None
    guidance: GuidanceConfig
    run: RunConfig
    coverage: CoverageConfig = field(default_factory=CoverageConfig)
    source: Path | None = None


#: The sections of paddypilot.toml and the dataclass each is.
SECTIONS: dict[str, type] = {"detector": DetectorConfig, "camera": CameraConfig,
                             "guidance": GuidanceConfig, "run": RunConfig,
                             "coverage": CoverageConfig}


def tables() -> dict[str, type]:
    """Every table of paddypilot.toml by its dotted name (``run.link``) and the
    dataclass it builds: the sections and the sections within them."""
    found: dict[str, type] = {}

    def walk(name: str, cls: type) -> None:
        found[name] = cls
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if f.init and dataclasses.is_dataclass(hints[f.name]):
                walk(f"{name}.{f.name}", hints[f.name])

    for name, cls in SECTIONS.items():
        walk(name, cls)
    return found


def parse_config(data: dict[str, Any], source: Path | None = None) -> Config:
    """Config from a parsed TOML document."""
    sections = SECTIONS
    unknown = sorted(set(data) - set(sections))
    if unknown:
        raise ConfigError(f"unknown section(s) {unknown}{_hints(unknown, sections)}; "
                          f"known sections: {sorted(sections)}")
    built: dict[str, Any] = {}
    for name, cls in sections.items():
        table = data.get(name)
        if table is None:
            built[name] = None if name == "camera" else cls()
            continue
        if not isinstance(table, dict):
            raise ConfigError(f"[{name}] must be a table")
        built[name] = build_section(cls, name, table)
    return Config(source=source, **built)


def load_config(path: str | Path) -> Config:
    """Read and validate a TOML configuration file."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as e:
        raise ConfigError(f"{path}: cannot read ({e.strerror})") from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    try:
        return parse_config(data, path)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None
