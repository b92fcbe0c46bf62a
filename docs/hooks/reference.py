"""The documentation's reference pages, generated from the code at every ``mkdocs build``.

A MkDocs hook (``mkdocs.yml``: ``hooks``): before the build it adds these pages to the site
as generated files, so they cannot drift from the code and nothing is written into docs/:

- ``reference/cli.md``: every verb's ``--help``, from ``doraemon_replay.cli.main.build_parser``;
- ``reference/config.md``: every configuration key, its default under each preset and its
  range, from ``doraemon_replay.config`` and ``doraemon_replay.config.ranges``;
- ``reference/log-format.md``: every topic with its schema, every JSON record with its
  fields and its JSON Schema, from ``doraemon_replay.log.schema`` and ``.records``;
- ``reference/exit-codes.md``: the exit codes and the error classes that carry each, from
  ``doraemon_replay.errors`` (and the CLI's internal-error code).

Example (the pages on standard output, without a build):

    python docs/hooks/reference.py cli
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import re
import sys
from collections.abc import Callable, Iterator
from typing import Any

HELP_WIDTH = "100"  # argparse wraps to $COLUMNS: one width, whatever terminal builds the docs


@contextlib.contextmanager
def _columns() -> Iterator[None]:
    before = os.environ.get("COLUMNS")
    os.environ["COLUMNS"] = HELP_WIDTH
    try:
        yield
    finally:
        if before is None:
            os.environ.pop("COLUMNS", None)
        else:
            os.environ["COLUMNS"] = before


def _subparsers(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return dict(action.choices)
    return {}


def _help_sections(name: str, parser: argparse.ArgumentParser, level: int) -> list[str]:
    out = [f"{'#' * level} `{name}`", "", "```text", parser.format_help().rstrip(), "```", ""]
    for sub, p in _subparsers(parser).items():
        out += _help_sections(f"{name} {sub}", p, level + 1)
    return out


def cli_page() -> str:
    from doraemon_replay.cli.main import build_parser

    with _columns():
        parser = build_parser()
        lines = ["# CLI reference", "",
                 "Every verb's `--help`, generated from the CLI's argparse parsers "
                 "(`doraemon_replay/cli/`) at each `make docs`. The exit codes are on "
                 "[their own page](exit-codes.md).", "",
                 "```text", parser.format_help().rstrip(), "```", ""]
        for verb, p in _subparsers(parser).items():
            lines += _help_sections(f"doraemon {verb}", p, 2)
    return "\n".join(lines)


def _cell(value: Any) -> str:
    text = json.dumps(value) if not isinstance(value, str) else value
    return f"`{text}`".replace("|", "\\|")


def config_page() -> str:
    from doraemon_replay.config import PRESETS, get_value, preset
    from doraemon_replay.config.ranges import RANGES

    presets = {name: preset(name) for name in PRESETS}
    head = " | ".join(f"`{n}`" for n in presets)
    lines = ["# Configuration reference", "",
             "Every key of the nested configuration (`doraemon_replay/config/__init__.py`), its value "
             "under each preset and the values it accepts (`doraemon_replay/config/ranges.py`), "
             "generated at each `make docs`. Override any of them with "
             "`--set section.key=value`; a value outside its range is a usage error (exit 2) "
             "naming the key and the range.", "",
             f"| key | {head} | range | meaning |", "|---|" + "---|" * len(presets) + "---|---|"]
    for key, rule in RANGES.items():
        values = " | ".join(_cell(get_value(cfg, key)) for cfg in presets.values())
        lines.append(f"| `{key}` | {values} | {rule.describe()} | {rule.why} |")
    return "\n".join(lines) + "\n"


def _type_of(schema: dict[str, Any]) -> str:
    if "anyOf" in schema:
        return " or ".join(_type_of(s) for s in schema["anyOf"])
    if "$ref" in schema:
        return f"object {schema['$ref'].rsplit('/', 1)[1]}"
    if "enum" in schema:
        return "one of " + ", ".join(json.dumps(v) for v in schema["enum"])
    kind = str(schema.get("type", "any"))
    if kind == "array" and isinstance(schema.get("items"), dict):
        return f"array of {_type_of(schema['items'])}"
    lo, hi = schema.get("minimum"), schema.get("maximum")
    return f"{kind} [{lo:g}, {hi:g}]" if lo is not None and hi is not None else kind


def log_format_page() -> str:
    from doraemon_replay.log import schema
    from doraemon_replay.log.records import RECORD_TYPES

    lines = ["# Log format reference", "",
             f"Schema version {schema.SCHEMA_VERSION}: every topic of a log and every JSON "
             "record with its fields, generated at each `make docs` from "
             "`doraemon_replay/log/schema.py` and the record types (msgspec Structs) of "
             "`doraemon_replay/log/records.py`, whose JSON Schemas a new log carries in its "
             "MCAP Schema records (the reader decodes each record into the same types). The "
             f"metadata record `{schema.METADATA_NAME}` comes first. The conventions (frames, "
             "time, encodings) are in [the log format guide](../log-format.md).", "",
             "## Topics", "", "| topic | schema | encoding |", "|---|---|---|"]
    for topic, name in schema.PROTOBUF_TOPICS.items():
        lines.append(f"| `{topic}` | `{name}` | protobuf (Foxglove) |")
    for topic, kind in RECORD_TYPES.items():
        lines.append(f"| `{topic}` | `{kind.TITLE}` ([{kind.__name__}](#{kind.__name__.lower()})) "
                     "| JSON |")
    lines.append("")
    lines += _metadata_section(schema.METADATA_NAME)
    for topic, kind in RECORD_TYPES.items():
        js = kind.json_schema()
        required = set(js.get("required", []))
        lines += [f"## {kind.__name__}", "", f"Topic `{topic}`, schema `{kind.TITLE}`. "
                  f"{kind.DESCRIPTION}", "", "| field | type | required | description |",
                  "|---|---|---|---|"]
        for field, sub in js.get("properties", {}).items():
            desc = str(sub.get("description", "")).replace("|", "\\|")
            typ = _type_of(sub).replace("|", "\\|")
            lines.append(f"| `{field}` | {typ} | {'yes' if field in required else ''} | {desc} |")
        lines += ["", "??? note \"JSON Schema\"", "", "    ```json"]
        lines += ["    " + line for line in json.dumps(js, indent=2, sort_keys=True).splitlines()]
        lines += ["    ```", ""]
    return "\n".join(lines)


def _metadata_section(name: str) -> list[str]:
    import msgspec

    from doraemon_replay.log.records import Metadata

    lines = [f"## Metadata `{name}`", "", " ".join((Metadata.__doc__ or "").split()) + " Its keys:", "",
             "| key | type | required | encoding | description |", "|---|---|---|---|---|"]
    for f in msgspec.structs.fields(Metadata):
        if f.name == "extra":
            continue
        required = f.required
        shape = Metadata.SHAPES.get(f.name)
        typ = "string" if shape is None else _type_of(msgspec.json.schema(shape)).replace(
            "|", "\\|")
        encoding = "JSON text" if f.name in Metadata.JSON_FIELDS else "string"
        lines.append(f"| `{f.name}` | {typ} | {'yes' if required else ''} | {encoding} | |")
    return [*lines, ""]


def _error_classes() -> list[type]:
    from doraemon_replay import errors

    # The modules that define error classes of their own (tests/test_error_table.py too).
    for module in ("doraemon_replay.log.validate", "doraemon_replay.log.errors",
                   "doraemon_replay.files.outputs", "doraemon_replay.replay.session",
                   "doraemon_replay.vlm.cache"):
        importlib.import_module(module)
    found: list[type] = []
    todo: list[type] = [errors.DoraemonError]
    while todo:
        cls = todo.pop(0)
        found.append(cls)
        todo += sorted(cls.__subclasses__(), key=lambda c: c.__name__)
    return found


def exit_codes_page() -> str:
    from doraemon_replay import errors
    from doraemon_replay.cli.main import EXIT_INTERNAL

    codes = {getattr(errors, name): name for name in dir(errors) if name.startswith("EXIT_")}
    codes[EXIT_INTERNAL] = "EXIT_INTERNAL"
    classes = _error_classes()
    # A code's meaning: the docstring of the most general class that carries it.
    meaning = {0: "ok", EXIT_INTERNAL: "internal error: an unexpected exception, a bug; rerun "
               "with `--debug` for the traceback and report it",
               errors.EXIT_INTERRUPTED: "interrupted: Ctrl-C, SIGINT or SIGTERM; logs in "
               "progress are finished and marked `interrupted`"}
    for cls in classes[1:]:  # the base class's default (3) is InputError's
        meaning.setdefault(int(cls.exit_code), _first_line(cls.__doc__))
    lines = ["# Exit codes", "",
             "Every exit code of the `doraemon` CLI and the error classes that carry it, "
             "generated at each `make docs` from `doraemon_replay/errors.py` (the `EXIT_*` "
             "constants and each `DoraemonError` subclass's `exit_code`) and "
             "`doraemon_replay/cli/main.py` (`EXIT_INTERNAL`). An error prints one line on "
             "standard error: what, where, what to do; a traceback only with `--debug`.", "",
             "| code | constant | meaning |", "|---|---|---|"]
    for code, name in sorted(codes.items()):
        lines.append(f"| {code} | `{name}` | {meaning.get(code, '')} |")
    lines += ["", "## Error classes", "", "| class | exit code | what it is |", "|---|---|---|"]
    for cls in sorted(classes, key=lambda c: (int(c.exit_code), c.__module__, c.__name__)):
        lines.append(f"| `{cls.__module__}.{cls.__name__}` | {cls.exit_code} | "
                     f"{_first_line(cls.__doc__)} |")
    return "\n".join(lines) + "\n"


def _first_line(doc: str | None) -> str:
    return (doc or "").strip().splitlines()[0].replace("|", "\\|") if doc else ""


PAGES: dict[str, Callable[[], str]] = {
    "reference/cli.md": cli_page,
    "reference/config.md": config_page,
    "reference/log-format.md": log_format_page,
    "reference/exit-codes.md": exit_codes_page,
}


def on_files(files: Any, config: Any) -> Any:
    """MkDocs hook: the generated pages join the site's files."""
    from mkdocs.structure.files import File

    for uri, page in PAGES.items():
        files.append(File.generated(config, uri, content=page()))
    return files


# The code's docstrings cite with Sphinx roles (":class:`~doraemon_replay.log.reader.EpisodeLog`"),
# which Markdown renders as the role's name before a code span: the span alone is kept, and
# a leading "~" shortens the name to its last part, as Sphinx does.
_ROLE = re.compile(r":(?:func|class|mod|meth|data|attr|exc|obj):<code>(~?)([\w.]+)</code>")


def _code_span(m: re.Match[str]) -> str:
    name = m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2)
    return f"<code>{name}</code>"


def on_page_content(html: str, **_: Any) -> str:
    """MkDocs hook: the API pages' Sphinx roles as plain code spans."""
    return _ROLE.sub(_code_span, html)


if __name__ == "__main__":
    name = sys.argv[1] if len(sys.argv) > 1 else "cli"
    sys.stdout.write(PAGES[f"reference/{name}.md"]())
