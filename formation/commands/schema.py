"""``formation schema``: the scenario files' JSON Schema, for an editor's completion and checks.

Made from the same typed schema that ``validate`` and ``run`` check (pydantic's
``model_json_schema``), so an editor that reads it (VS Code's YAML extension, through a
``# yaml-language-server: $schema=...`` first line, or any JSON Schema 2020-12 tool) offers
the keys, rejects an unknown one and checks types while the file is written. What a schema
cannot say (a rate dividing the integration rate, an airframe that exists, margins in order)
only ``formation validate`` checks. ``scenarios/scenario.schema.json`` is this command's
output, kept current by the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from formation.errors import EXIT_OK, ConfigError

DIALECT = "https://json-schema.org/draft/2020-12/schema"
SHIPPED = "scenario.schema.json"  # beside the shipped scenarios


def scenario_schema() -> dict:
    from formation.scenario import Scenario

    schema = Scenario.model_json_schema()
    # `options:` with every option commented out is YAML's null, no options to validate (a
    # before-validator, which pydantic's schema does not show): the editor flagged it
    options = schema["$defs"]["PythonControllerConfig"]["properties"]["options"]
    options["type"] = ["object", "null"]
    return {"$schema": DIALECT, "title": "formation scenario",
            "description": "A formation scenario file (formation validate checks what a "
                           "schema cannot: rates that divide, airframes that exist, ...)",
            **{k: v for k, v in schema.items() if k not in ("title", "description")}}


def schema_text() -> str:
    return json.dumps(scenario_schema(), indent=1, sort_keys=True) + "\n"


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, default=None, metavar="FILE",
                        help="write the schema to FILE (default: print it)")


def execute(args: argparse.Namespace) -> int:
    text = schema_text()
    if args.out is None:
        sys.stdout.write(text)
        return EXIT_OK
    out: Path = args.out
    if out.is_dir():
        raise ConfigError("--out is a directory, not a file", source=str(out), field="out")
    if out.exists() and not out.is_file():   # a device or a pipe would be replaced by a file
        raise ConfigError("--out exists and is not a regular file (leave --out out to print "
                          "the schema)", source=str(out), field="out")
    # through a symlink to its file: replacing the link with a copy left the file it named
    # as it was
    target = Path(os.path.realpath(out))
    if not target.parent.is_dir():
        what = "is not a folder" if target.parent.exists() else "does not exist"
        raise ConfigError(f"--out's folder {str(out.parent)!r} {what}", source=str(out),
                          field="out")
    # whole or not at all: an editor reading the file while it is written saw half a schema
    partial = target.with_name(target.name + ".partial")
    try:
        partial.write_text(text, encoding="utf-8")
        os.replace(partial, target)
    except OSError as exc:   # a read-only place, a folder named like the .partial
        if partial.is_file():
            partial.unlink()
        raise ConfigError(f"cannot write: {exc.strerror or exc}", source=str(out),
                          field="out") from None
    print(f"scenario schema: {out}", file=sys.stderr)
    return EXIT_OK
