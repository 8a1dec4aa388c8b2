"""YAML loading that remembers where every value came from.

Validation errors must name the file, the line and the field path; PyYAML's composed node
tree carries the line marks, so we build plain data and a path -> line map from it. Duplicate
keys are an error here (PyYAML would silently keep the last one, hiding a typo).
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from formation.errors import ConfigError
from formation.inputfile import InputFileError, read_input

PathKey = tuple[Any, ...]


@dataclass(frozen=True)
class SourcedDocument:
    data: Any
    lines: dict[PathKey, int]  # 1-based line of each mapping key / sequence item
    source: str

    def line_of(self, path: PathKey) -> int | None:
        """Line of the deepest prefix of ``path`` that exists in the document."""
        path = tuple(path)
        while path:
            if path in self.lines:
                return self.lines[path]
            path = path[:-1]
        return self.lines.get((), None)

    def error(self, message: str, path: PathKey) -> ConfigError:
        return ConfigError(message, source=self.source, line=self.line_of(path),
                           field=dotted(path) or None)


def dotted(path: PathKey) -> str:
    out = ""
    for part in path:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


# An alias is expanded where it is used, so a few lines of nested aliases ("billion laughs")
# expand to billions of values: the build stops at this many values, or this depth, instead
# of filling the memory (it used to run until killed). A scenario has a few hundred values.
MAX_VALUES = 100_000
# Read no more than this: /dev/zero (or a multi-gigabyte log passed by mistake) was read
# until the memory ran out.
MAX_BYTES = 16 * 2**20
MAX_DEPTH = 64


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e-3`` and ``5E+2`` (no dot) as numbers, as YAML 1.2 and
    JSON do: PyYAML (YAML 1.1) reads them as text, which the schema used to turn into numbers
    anyway; now that it refuses text where a number belongs, a plain ``latency_s: 5e-3`` must
    still be one. Quoted, it stays text."""


# YAML 1.1 also reads a leading zero as octal and colons as base 60: ``heading_deg: 045``
# flew a heading of 37 deg, ``start_s: 1:30`` a start at 90 s, and ``heading_deg: 090`` (no
# octal digit 9) was text, refused with "remove the quotes" where there were none. As YAML 1.2
# and JSON do, a leading zero is decimal (``045`` is 45; ``0o45`` and ``0x2d`` say a base)
# and ``1:30`` is text, which the schema refuses where a number belongs.
_Loader.yaml_implicit_resolvers = {
    first: [(tag, regexp) for tag, regexp in resolvers
            if tag not in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:int",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*|0x[0-9a-fA-F_]+|0o[0-7_]+)$"),
    list("-+0123456789"))
_Loader.add_implicit_resolver(   # PyYAML's, without the base-60 form
    "tag:yaml.org,2002:float",
    re.compile(r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+][0-9]+)?
                    |\.[0-9][0-9_]*(?:[eE][-+][0-9]+)?
                    |[-+]?\.(?:inf|Inf|INF)
                    |\.(?:nan|NaN|NAN))$""", re.X),
    list("-+0123456789."))
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$"),
    list("-+0123456789."))


class _Constructor(_Loader):
    """Builds the integers the resolver above finds: decimal, ``0x`` or ``0o``; SafeLoader's
    own would read ``045`` as octal again."""

    def construct_yaml_int(self, node: yaml.ScalarNode) -> int:
        value = str(self.construct_scalar(node)).replace("_", "")
        sign = -1 if value.startswith("-") else 1
        value = value.lstrip("+-")
        if value[:2] in ("0x", "0o"):
            return sign * int(value[2:], 16 if value[1] == "x" else 8)
        return sign * int(value, 10)


_Constructor.add_constructor("tag:yaml.org,2002:int", _Constructor.construct_yaml_int)


def read_value(text: str) -> Any:
    """One YAML value read as a scenario file's are (``045`` is 45, ``1e-3`` a number): a
    command-line value must mean what the same text means in the file."""
    return yaml.load(text, Loader=_Constructor)


class _Builder:
    def __init__(self, source: str) -> None:
        self.source = source
        self.lines: dict[PathKey, int] = {}
        self._constructor = _Constructor(stream="")
        self._count = 0
        self._open: set[int] = set()  # ids of the collection nodes being built (alias cycles)

    def build(self, node: yaml.Node, path: PathKey) -> Any:
        line = node.start_mark.line + 1
        self.lines.setdefault(path, line)
        self._count += 1
        if self._count > MAX_VALUES:
            raise ConfigError(f"more than {MAX_VALUES} values (aliases expanding without end?)",
                              source=self.source, line=line, field=dotted(path) or None)
        if len(path) > MAX_DEPTH:
            raise ConfigError(f"nested more than {MAX_DEPTH} levels deep", source=self.source,
                              line=line, field=dotted(path) or None)
        if isinstance(node, (yaml.MappingNode, yaml.SequenceNode)):
            if id(node) in self._open:
                raise ConfigError("an alias refers to a node that contains it",
                                  source=self.source, line=line, field=dotted(path) or None)
            self._open.add(id(node))
            try:
                return self._build_collection(node, path)
            finally:
                self._open.discard(id(node))
        try:
            return self._constructor.construct_object(node)
        except ValueError as exc:   # int() of more than 4300 digits (CPython's limit)
            raise ConfigError(f"cannot read value: {str(exc).split(':')[0]}", source=self.source,
                              line=line, field=dotted(path) or None) from None

    def _build_collection(self, node: yaml.Node, path: PathKey) -> Any:
        if isinstance(node, yaml.MappingNode):
            out: dict[Any, Any] = {}
            for key_node, value_node in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    raise ConfigError("YAML merge keys ('<<') are not supported",
                                      source=self.source, line=key_node.start_mark.line + 1)
                key = self._constructor.construct_object(key_node)
                if not isinstance(key, (str, int)):
                    raise ConfigError(f"mapping key {key!r} must be a string",
                                      source=self.source, line=key_node.start_mark.line + 1,
                                      field=dotted(path) or None)
                if key in out:
                    raise ConfigError(f"duplicate key {key!r}", source=self.source,
                                      line=key_node.start_mark.line + 1,
                                      field=dotted(path + (key,)))
                self.lines[path + (key,)] = key_node.start_mark.line + 1
                out[key] = self.build(value_node, path + (key,))
            return out
        return [self.build(item, path + (i,)) for i, item in enumerate(node.value)]


def load_yaml(path: str | Path) -> SourcedDocument:
    """Parse ``path``; raise ConfigError (file, line) for a missing file or bad syntax."""
    source = str(path)
    try:
        raw = read_input(path, MAX_BYTES, what="YAML input file")
    except InputFileError as exc:
        raise ConfigError(exc.reason, source=source or "''") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ConfigError(f"not UTF-8 text ({exc.reason}: byte 0x{raw[exc.start]:02x})",
                          source=source, line=line) from None
    return parse_yaml(text, source)


def parse_yaml(text: str, source: str) -> SourcedDocument:
    try:
        node = yaml.compose(text, Loader=_Loader)
    except RecursionError:  # PyYAML's parser recurses once per level of nesting
        raise ConfigError("YAML nested too deeply", source=source) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        problem = exc.problem or exc.context or "invalid YAML"
        raise ConfigError(f"YAML syntax error: {problem}", source=source, line=line) from None
    except yaml.reader.ReaderError as exc:
        line = text.count("\n", 0, exc.position) + 1
        raise ConfigError(f"character {exc.character!r} is not allowed in YAML", source=source,
                          line=line) from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"YAML error: {exc}", source=source) from None
    if node is None:
        raise ConfigError("file is empty", source=source, line=1)
    builder = _Builder(source)
    try:
        data = builder.build(node, ())
    except yaml.constructor.ConstructorError as exc:
        mark = exc.problem_mark
        raise ConfigError(f"YAML error: {exc.problem}", source=source,
                          line=mark.line + 1 if mark else None) from None
    return SourcedDocument(data=data, lines=builder.lines, source=source)


def pydantic_error(doc: SourcedDocument, exc: Any) -> ConfigError:
    """Turn the first error of a pydantic ValidationError into one sourced line.

    A union (a profile: a number or a typed mapping) reports one error per branch, the
    number's first: "Input should be a valid number" for a sine profile with a typo inside.
    Of the errors at or below the first one's field, the deepest is the one the user made."""
    errors = exc.errors()
    paths = [_document_path(doc, err) for err in errors]
    first = paths[0]
    best = max((i for i, p in enumerate(paths) if p[:len(first)] == first),
               key=lambda i: (len(paths[i]), not _wrong_branch(errors[i]), -i))
    err, path = errors[best], paths[best]
    message = _message(err)
    if err["type"] == "union_tag_not_found":
        # a fault, profile or controller without its type: pydantic's "Unable to extract tag
        # using discriminator 'type'" named neither the key missing nor a word a user writes
        path = path + (str(err.get("ctx", {}).get("discriminator", "type")).strip("'\""),)
        message = "required field is missing"
    typo = _misspelt(errors, paths, best)
    if typo is not None:
        err, path, message = typo
    short = _short_list(doc, errors, path)
    if short is not None:
        message, path = short
    return ConfigError(message, source=doc.source, line=doc.line_of(path),
                       field=dotted(path) or None)


def _misspelt(errors: list, paths: list[PathKey], best: int):
    """A required key written with a typo is two errors in one mapping: the key missing and
    an unknown one. The missing one came first and was reported (``initial.east_m: required
    field is missing`` for ``eats_m``, on the line of ``initial:``, not of the typo); say the
    unknown key instead, on its own line, with the name it may stand for: ``(err, path,
    message)``, or None when the reported error is not such a pair."""
    if errors[best]["type"] != "missing":
        return None
    parent = paths[best][:-1]
    missing = [str(p[-1]) for e, p in zip(errors, paths)
               if e["type"] == "missing" and p[:-1] == parent and p]
    for err, path in zip(errors, paths):
        if err["type"] == "extra_forbidden" and path and path[:-1] == parent:
            close = difflib.get_close_matches(str(path[-1]), missing, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            return err, path, f"unknown field{hint}"
    return None


def _short_list(doc: SourcedDocument, errors: list, path: PathKey):
    """A fixed-length list (a vector) given too few values: pydantic reports each missing
    index as a missing field ("wind_ned_mps[2]: required field is missing"); say it at the
    list, with the count it needs: ``(message, path)``, or None for any other error."""
    if not path or not isinstance(path[-1], int):
        return None
    parent = path[:-1]
    node = doc.data
    for part in parent:
        node = node[part]
    if not isinstance(node, list):
        return None
    missing = [err["loc"][-1] for err in errors if err["type"] == "missing"
               and isinstance(err["loc"][-1], int) and _document_path(doc, err)[:-1] == parent]
    if path[-1] not in missing:
        return None
    return f"needs {max(missing) + 1} values, got {len(node)}", parent


def _wrong_branch(err: dict) -> bool:
    """A union branch that wanted a number (or a string...) and was given a mapping or list."""
    return err["type"].endswith(("_type", "_parsing")) and isinstance(err.get("input"),
                                                                      (dict, list))


def _document_path(doc: SourcedDocument, err: dict) -> PathKey:
    loc = tuple(err.get("loc", ()))
    # Union and tagged-union validators insert their tag names into ``loc``; keep only the
    # parts that address real document nodes, so the field path is what the user wrote.
    # A tagged union's tag is the mapping's own ``type``; it is skipped once per mapping
    # before its keys are looked up, because a steps profile's tag names one of its keys
    # (``{type: steps, steps: [...]}``): taken as that key, an error about the profile's
    # ``initial`` was reported at ``steps.initial``, on the steps' line.
    path: list[Any] = []
    node = doc.data
    tag_unread = isinstance(node, dict)
    for i, part in enumerate(loc):
        if tag_unread and isinstance(part, str) and node.get("type") == part:
            tag_unread = False
            continue
        if isinstance(node, dict) and part in node:
            path.append(part)
            node = node[part]
            tag_unread = isinstance(node, dict)
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            path.append(part)
            node = node[part]
            tag_unread = isinstance(node, dict)
        elif i == len(loc) - 1 and err["type"] in ("missing", "extra_forbidden"):
            path.append(part)
    return tuple(path)


def _message(err: dict) -> str:
    kind = err["type"]
    if kind == "missing":
        return "required field is missing"
    if kind == "extra_forbidden":
        return "unknown field"
    msg = err.get("msg", "invalid value")
    if kind == "value_error":  # pydantic's prefix on a validator's own message
        msg = msg.removeprefix("Value error, ")
    if "input" in err and kind not in ("union_tag_invalid",) and not isinstance(
            err["input"], (dict, list)):
        got = repr(err["input"])
        if len(got) > 80:  # the whole of a pasted megabyte is not a useful line
            got = got[:60] + f"... ({len(got)} characters)"
        msg += f" (got {got})"
    return msg
