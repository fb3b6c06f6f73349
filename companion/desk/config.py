"""``paddypilot config``: write a commented paddypilot.toml, or check one."""

from __future__ import annotations

import argparse
import dataclasses
import re
import textwrap
import types
import typing
from pathlib import Path
from typing import Any


def add_parser(sub: argparse._SubParsersAction) -> None:
    from paddypilot.companion.desk.cli import SUBCOMMANDS

    p = sub.add_parser("config", help=SUBCOMMANDS["config"],
                       description="--init writes every option with its default and a "
                       "comment; --check validates a file (unknown keys, wrong types, "
                       "impossible values) and says what is wrong.",
                       epilog="examples: paddypilot config --init paddypilot.toml; "
                       "paddypilot config --check paddypilot.toml")
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--init", type=Path, metavar="FILE", help="write the template ('-': print)")
    g.add_argument("--check", type=Path, metavar="FILE", help="validate a configuration file")
    p.add_argument("--force", action="store_true", help="overwrite an existing file")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from paddypilot.companion.config import load_config

    if args.init is not None:
        if str(args.init) == "-":
            print(template(), end="")
            return 0
        if args.init.exists() and not args.force:
            raise SystemExit(f"config: {args.init} exists; use --force to overwrite it")
        args.init.write_text(template())
        print(f"wrote {args.init}: set [camera] height_m and pitch_deg before a real run")
        return 0
    cfg = load_config(args.check)  # raises ConfigError with the key and the value
    note = "" if cfg.camera is not None else " (no [camera] yet: needed for 'run' on a vehicle)"
    print(f"{args.check}: valid{note}")
    return 0


# -- the template ----------------------------------------------------------------------
def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _field_docs(cls: type) -> dict[str, str]:
    """Each attribute's whole description in a NumPy-style docstring (its lines joined)."""
    docs: dict[str, str] = {}
    lines = (cls.__doc__ or "").splitlines()
    for i, line in enumerate(lines):
        m = re.match(r"\s{4}([a-z_0-9, ]+) : (.+)$", line)
        if not m:
            continue
        desc = []
        for more in lines[i + 1:]:
            if not more.startswith(" " * 8) or not more.strip():
                break
            desc.append(more.strip())
        for name in m.group(1).split(","):
            docs[name.strip()] = " ".join(desc) or m.group(2)
    return docs


def _choices(hint: Any) -> tuple[Any, ...]:
    """The values a ``Literal`` type (or an optional one) allows; () for other types."""
    if typing.get_origin(hint) is typing.Literal:
        return typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return next((c for a in typing.get_args(hint) if (c := _choices(a))), ())
    return ()


#: A key's comment goes above it, wrapped, when it would not fit beside it.
COMMENT_WIDTH = 88


def section_text(name: str, cls: type, required_note: str = "") -> str:
    hints = typing.get_type_hints(cls)
    docs = _field_docs(cls)
    out = [f"[{name}]"]
    if required_note:
        out.append(f"# {required_note}")
    last_doc = None
    for f in dataclasses.fields(cls):
        if not f.init or dataclasses.is_dataclass(hints[f.name]):
            continue  # a table of its own
        doc = docs.get(f.name) or \
            getattr(hints[f.name], "__name__", str(hints[f.name])).replace("typing.", "")
        # Keys described together (``fx_px, fy_px : float``) share one comment.
        shared, last_doc = doc == last_doc, doc
        choices = _choices(hints[f.name])
        if choices and not all(f'"{c}"' in doc for c in choices):
            doc += " Choices: " + ", ".join(f'"{c}"' for c in choices) + "."
        if f.default is dataclasses.MISSING:
            line, doc = f"{f.name} = ...", f"required: {doc}"
        elif f.default is None:
            line, doc = f"# {f.name} =", f"{doc} (unset by default)"
        else:
            line = f"{f.name} = {_toml_value(f.default)}"
        if shared and f.default is not dataclasses.MISSING:
            out.append(line)
            continue
        if len(line) + 4 + len(doc) <= COMMENT_WIDTH:
            out.append(f"{line}  # {doc}")
        else:
            out += textwrap.wrap(doc, COMMENT_WIDTH, initial_indent="# ", break_on_hyphens=False,
                                 subsequent_indent="# ")
            out.append(line)
    return "\n".join(out)


def template() -> str:
    from paddypilot.companion.capture import CaptureConfig
    from paddypilot.companion.link import LinkConfig
    from paddypilot.companion.run import RunConfig
    from paddypilot.guidance.config import CameraConfig, CoverageConfig, GuidanceConfig
    from paddypilot.vision import DetectorConfig

    parts = [
        "# paddypilot.toml: every option with its default. Check it with",
        "#   paddypilot config --check paddypilot.toml",
        "",
        section_text("run", RunConfig),
        "",
        section_text("run.link", LinkConfig),
        "",
        section_text("run.capture", CaptureConfig),
        "",
        "# Required on a vehicle: uncomment, measure height_m and pitch_deg, and run",
        "# 'paddypilot calibrate' for the intrinsics (or give hfov_deg).",
        "\n".join("# " + line if not line.startswith("#") else line
                  for line in section_text("camera", CameraConfig).splitlines()),
        "",
        section_text("detector", DetectorConfig),
        "",
        section_text("guidance", GuidanceConfig),
        "",
        section_text("coverage", CoverageConfig),
        "",
    ]
    return "\n".join(parts)
