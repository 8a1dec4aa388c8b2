"""Read and write MADP's ``.dpomdp`` format; a compact native format; ``load_model``.

The reader follows the grammar of MADP's parser (``dpomdp.spirit``) as documented in
``/work/shared/dpomdp/README.md``:

- header in fixed order: ``agents``, ``discount``, ``values``, ``states``, ``start``,
  ``actions``, ``observations``;
- body statements ``T``, ``O``, ``R`` in any order, each in its per-entry, row or matrix form;
  rows, matrices, ``uniform`` and ``identity`` start on the line after the statement;
- joint elements as n components (name, index or ``*``), one joint index, or a single ``*``;
- later ``T``/``O`` lines and ``R: ja : s : * : * : r`` lines overwrite, while
  ``R: ja : s : s' : * : r`` adds ``T(s'|s,ja)·r`` and ``R: ja : s : s' : jo : r`` adds
  ``T·O·r`` using T and O *as they are when the line is read* (so order matters).

Deliberate leniencies (MADP would reject, we accept): comments after content on a line,
a single component naming an action for a one-agent problem, a UTF-8 byte-order mark, and CR
alone as a line end. Everything the writer emits stays
inside MADP's grammar.

Every problem raises :class:`formation.errors.ModelError` with ``source`` (the file) and
``line`` (1-based, where known). Row sums are checked after the whole file is read (a later
line may repair a row), and the error names the last line that wrote the offending row.

Memory: T, O and R stay broadcast (leading/trailing axis of length 1) for as long as every
statement applies to all joint actions, so an action-independent O of a model with 19,683
joint actions costs S x JO doubles, not JA x S x JO. Expanding beyond ``max_bytes`` fails with
a memory estimate instead of exhausting the machine.
"""

from __future__ import annotations

import io
import json
import math
import re
import zipfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from formation.decpomdp.model import DecPOMDP, joint_components
from formation.errors import ModelError
from formation.inputfile import InputFileError, check_input, read_input

# MADP accepts rows within this distance of 1 (see the benchmark README).
MADP_ROW_TOL = 5e-13
DEFAULT_ROW_TOL = MADP_ROW_TOL   # accept exactly what MADP accepts
DEFAULT_MAX_BYTES = 2 * 1024**3
MAX_ELEMENTS = 1_000_000   # states, actions or observations declared by count

_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]*\Z")
_INT_RE = re.compile(r"[0-9]+\Z")
_NUM = r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?"
_NUM_RE = re.compile(_NUM + r"\Z")
_NUM_LINE_RE = re.compile(r"\s*" + _NUM + r"(?:\s+" + _NUM + r")*\s*\Z")
_STMT_RE = re.compile(r"\s*([TOR])\s*:(.*)\Z", re.S)
# Words MADP's grammar reserves; they cannot be names.
_RESERVED = {"agents", "discount", "actions", "observations", "T", "O", "R"}
_HEADER_KEYS = ("agents", "discount", "values", "states", "start", "actions", "observations")

ALL = slice(None)   # "every index" on an axis: keeps broadcast tensors broadcast


def default_names(prefix: str, n: int) -> tuple[str, ...]:
    """Names given to elements a file declares only by count (``states: 81``)."""
    return tuple(f"{prefix}{i}" for i in range(n))


AGENT_PREFIX, STATE_PREFIX, ACTION_PREFIX, OBS_PREFIX = "agent", "s", "a", "o"


def _assign(tensor: np.ndarray, index: tuple, value) -> None:
    """tensor[index] = value with outer-product semantics for several index arrays (numpy
    would pair them element-wise)."""
    arrays = [i for i in index if isinstance(i, np.ndarray)]
    if len(arrays) <= 1:
        tensor[index] = value
        return
    axes = [np.arange(n) if i is ALL else np.atleast_1d(i) for i, n in zip(index, tensor.shape)]
    tensor[np.ix_(*axes)] = value


class _Lines:
    """Logical lines of a file: comments stripped, blank lines dropped, 1-based numbers kept."""

    def __init__(self, text: str):
        items = []
        # CR alone ends a line too (classic Mac files): split on "\n" only, such a file was
        # one long comment line and read as "file ends before the 'agents:' header entry"
        text = text.replace("\r\n", "\n").replace("\r", "\n")
        for number, raw in enumerate(text.split("\n"), start=1):
            hash_at = raw.find("#")
            if hash_at >= 0:
                raw = raw[:hash_at]
            raw = raw.strip()
            if raw:
                items.append((number, raw))
        self.items = items
        self.pos = 0

    def peek(self):
        return self.items[self.pos] if self.pos < len(self.items) else (None, None)

    def next(self):
        item = self.peek()
        if item[0] is not None:
            self.pos += 1
        return item


class _Parser:
    def __init__(self, text: str, source: str, name: str, row_tol: float, max_bytes: int):
        self.source = source
        self.name = name
        self.row_tol = row_tol
        self.max_bytes = max_bytes
        self.lines = _Lines(text)
        self.line = None
        self.field: str | None = None
        self._joint_cache: dict[tuple[str, str], object] = {}

    # ---------------------------------------------------------------- errors
    def error(self, message: str, line: int | None = None) -> ModelError:
        # field: the header entry or the statement kind (T, O, R) being read
        return ModelError(message, source=self.source, line=self.line if line is None else line,
                          field=self.field)

    # ---------------------------------------------------------------- header
    def _header_line(self, key: str) -> str:
        self.field = key
        number, text = self.lines.next()
        if number is None:
            raise self.error(f"file ends before the '{key}:' header entry", line=None)
        self.line = number
        m = re.match(r"(\w+)(\s+(include|exclude))?\s*:(.*)\Z", text, re.S)
        if not m or m.group(1) != key or (m.group(2) and key != "start"):
            raise self.error(f"expected '{key}:' (header entries come in the order "
                             f"{', '.join(_HEADER_KEYS)}), got {text[:60]!r}")
        self._start_mode = m.group(3)
        return m.group(4).strip()

    def _names_or_count(self, text: str, what: str, prefix: str) -> tuple[str, ...]:
        tokens = text.split()
        if not tokens:
            raise self.error(f"expected a count or a list of {what} names")
        if len(tokens) == 1 and _INT_RE.match(tokens[0]):
            n = int(tokens[0])
            if n == 0:
                raise self.error(f"the number of {what}s must be at least 1")
            if n > MAX_ELEMENTS:
                raise self.error(f"{n} {what}s is more than this reader supports "
                                 f"({MAX_ELEMENTS:,})")
            return default_names(prefix, n)
        for t in tokens:
            if not _NAME_RE.match(t):
                raise self.error(f"invalid {what} name {t!r} (names match [A-Za-z][A-Za-z0-9_-]*)")
            if t in _RESERVED:
                raise self.error(f"{what} name {t!r} is a reserved word")
        if len(set(tokens)) != len(tokens):
            dup = next(t for t in tokens if tokens.count(t) > 1)
            raise self.error(f"duplicate {what} name {dup!r}")
        return tuple(tokens)

    def _per_agent_lines(self, key: str, what: str, prefix: str) -> tuple[tuple[str, ...], ...]:
        rest = self._header_line(key)
        if rest:
            raise self.error(f"'{key}:' must be followed by one line per agent, "
                             f"not {rest[:40]!r} on the same line")
        out = []
        for i in range(self.n_agents):
            number, text = self.lines.next()
            if number is None:
                raise self.error(f"file ends inside '{key}:' (expected {self.n_agents} lines, "
                                 f"one per agent)")
            self.line = number
            if ":" in text:
                raise self.error(f"'{key}:' needs {self.n_agents} lines (one per agent), found "
                                 f"{i} before {text[:40]!r}")
            out.append(self._names_or_count(text, what, prefix))
        return tuple(out)

    def parse_header(self) -> None:
        agents = self._header_line("agents")
        self.agent_names = self._names_or_count(agents, "agent", AGENT_PREFIX)
        self.n_agents = len(self.agent_names)

        discount = self._header_line("discount")
        if not _NUM_RE.match(discount):
            raise self.error(f"discount must be a number, got {discount!r}")
        self.discount = float(discount)
        if not 0.0 <= self.discount <= 1.0:
            raise self.error(f"discount {self.discount} outside [0, 1]")

        values = self._header_line("values")
        if values != "reward":
            # MADP also knows 'cost'; no benchmark uses it and its sign convention would be a
            # silent trap for the solvers, so refuse it rather than guess.
            raise self.error(f"'values: {values}' is not supported (only 'values: reward')")

        states = self._header_line("states")
        self.state_names = self._names_or_count(states, "state", STATE_PREFIX)
        self.S = len(self.state_names)
        self.state_index = {n: i for i, n in enumerate(self.state_names)}

        self.parse_start(self._header_line("start"))

        self.action_names = self._per_agent_lines("actions", "action", ACTION_PREFIX)
        self.observation_names = self._per_agent_lines("observations", "observation", OBS_PREFIX)
        self.action_sizes = tuple(len(a) for a in self.action_names)
        self.observation_sizes = tuple(len(o) for o in self.observation_names)
        self.action_index = [{n: i for i, n in enumerate(a)} for a in self.action_names]
        self.observation_index = [{n: i for i, n in enumerate(o)} for o in self.observation_names]
        self.JA = math.prod(self.action_sizes)      # Python ints: no int64 overflow
        self.JO = math.prod(self.observation_sizes)
        # T (S x S) and O (S x JO) exist at least once; refuse before allocating.
        self._check_bytes((self.S * self.S + self.S * self.JO,), "the model",
                          detail="T and O for one joint action")

    def parse_start(self, rest: str) -> None:
        mode = self._start_mode
        start_line = self.line
        if mode is None and not rest:
            number, text = self.lines.next()
            if number is None:
                raise self.error("file ends after 'start:'")
            self.line = number
            if text == "uniform":
                self.b0 = np.full(self.S, 1.0 / self.S)
                return
            values = self._numbers(text)
            if values.size != self.S:
                raise self.error(f"start distribution: expected {self.S} entries, got {values.size}")
            if (values < 0).any() or abs(values.sum() - 1.0) > self.row_tol:
                raise self.error(f"start distribution sums to {values.sum():.12g}, not 1"
                                 if not (values < 0).any() else
                                 "start distribution has a negative entry")
            self.b0 = values
            return
        tokens = rest.split()
        if not tokens:
            raise self.error(f"'start {mode}:' needs a list of states")
        if mode is None and (len(tokens) != 1 or (tokens[0] == "uniform"
                                                  and "uniform" not in self.state_index)):
            # 'start: uniform' (the POMDP format's spelling, quoted in prisoners.dpomdp's
            # comments) was "unknown state name 'uniform'"
            raise self.error("'start:' takes one state on the same line, or a distribution "
                             "(or 'uniform') on the next line")
        listed = sorted({self.state(t, allow_any=False) for t in tokens})
        self.line = start_line
        if mode == "exclude":
            keep = np.setdiff1d(np.arange(self.S), listed)
            if keep.size == 0:
                raise self.error("'start exclude:' excludes every state")
        else:
            keep = np.array(listed)
        self.b0 = np.zeros(self.S)
        self.b0[keep] = 1.0 / keep.size

    # ---------------------------------------------------------------- tokens
    def _numbers(self, text: str, what: str = "number") -> np.ndarray:
        if not _NUM_LINE_RE.match(text):
            bad = next((t for t in text.split() if not _NUM_RE.match(t)), text)
            raise self.error(f"expected {what}s, got {bad[:40]!r}")
        values = np.array(text.split(), dtype=float)
        if not np.isfinite(values).all():
            raise self.error(f"number out of range in {text[:40]!r}")
        return values

    def _number(self, text: str) -> float:
        text = text.strip()
        if not _NUM_RE.match(text):
            raise self.error(f"expected a number after the last ':', got {text[:40]!r}")
        value = float(text)
        if not np.isfinite(value):
            raise self.error(f"number out of range: {text[:40]!r}")
        return value

    def _element(self, token: str, names: dict, size: int, what: str):
        if token == "*":
            return ALL
        if _INT_RE.match(token):
            i = int(token)
            if i >= size:
                raise self.error(f"{what} index {i} out of range ({size} {what}s, 0..{size - 1})")
            return i
        if token in names:
            return names[token]
        if _NAME_RE.match(token):
            raise self.error(f"unknown {what} name {token!r}")
        raise self.error(f"invalid {what} {token!r}")

    def state(self, text: str, allow_any: bool = True):
        token = text.strip()
        if " " in token or "\t" in token or not token:
            raise self.error(f"expected one state, got {text.strip()[:40]!r}")
        if token == "*" and not allow_any:
            raise self.error("'*' is not allowed here")
        return self._element(token, self.state_index, self.S, "state")

    def joint(self, text: str, kind: str):
        """Indices (array) or ALL for a joint action (kind 'a') or joint observation ('o')."""
        key = (kind, text)
        hit = self._joint_cache.get(key)
        if hit is not None:
            return hit
        if kind == "a":
            sizes, names, total, what = self.action_sizes, self.action_index, self.JA, "action"
        else:
            sizes, names, total, what = (self.observation_sizes, self.observation_index, self.JO,
                                         "observation")
        tokens = text.split()
        if not tokens:
            raise self.error(f"missing joint {what}")
        if len(tokens) == 1:
            t = tokens[0]
            if t == "*":
                result = ALL
            elif _INT_RE.match(t):
                i = int(t)
                if i >= total:
                    raise self.error(f"joint {what} index {i} out of range ({total} joint "
                                     f"{what}s, 0..{total - 1})")
                result = np.array([i])
            elif self.n_agents == 1:
                result = np.array([self._element(t, names[0], sizes[0], what)])
            else:
                raise self.error(f"joint {what} {t!r} has 1 component, expected "
                                 f"{self.n_agents} (one per agent), a joint index or '*'")
        else:
            if len(tokens) != self.n_agents:
                raise self.error(f"joint {what} {text.strip()!r} has {len(tokens)} components, "
                                 f"expected {self.n_agents}")
            comps = [self._element(t, names[i], sizes[i], what) for i, t in enumerate(tokens)]
            if all(c is ALL for c in comps):
                result = ALL
            elif not any(c is ALL for c in comps):
                result = 0
                for c, n in zip(comps, sizes):
                    result = result * n + c
            else:
                if kind == "a":
                    # a statement for some joint actions makes T, O or R per joint action: at
                    # least S x JA doubles. Check first: the index array alone can be GiBs
                    # (12 agents x 10 actions: 8 GB and 50 s before numpy gave up)
                    self._check_bytes((self.S, self.JA), "this statement")
                idx = np.zeros(1, dtype=np.int64)
                for c, n in zip(comps, sizes):
                    part = np.arange(n) if c is ALL else np.array([c])
                    idx = (idx[:, None] * n + part[None, :]).ravel()
                result = idx
        if isinstance(result, np.ndarray) and result.size == 1:
            result = int(result[0])   # scalar indexing is ~10x faster than fancy indexing
        self._joint_cache[key] = result
        return result

    # ---------------------------------------------------------------- tensors
    def _check_bytes(self, shape, what: str, detail: str | None = None) -> None:
        nbytes = math.prod(shape) * 8
        if nbytes > self.max_bytes and detail:
            raise self.error(f"{what} is too large: {detail} need {nbytes / 2**30:.2f} GiB "
                             f"(limit {self.max_bytes / 2**30:.2f} GiB)")
        if nbytes > self.max_bytes:
            raise self.error(f"{what} depends on the joint action here and would need "
                             f"{nbytes / 2**30:.2f} GiB as a dense array of shape {tuple(shape)} "
                             f"(limit {self.max_bytes / 2**30:.2f} GiB); raise max_bytes or write "
                             f"the statement for every joint action ('*')")

    def _expand_T(self) -> None:
        if self.T.shape[0] == 1 and self.JA > 1:
            self._check_bytes((self.JA, self.S, self.S), "T")
            self.T = np.repeat(self.T, self.JA, axis=0)
            self.T_line = np.repeat(self.T_line, self.JA, axis=0)

    def _expand_O(self) -> None:
        if self.O.shape[0] == 1 and self.JA > 1:
            self._check_bytes((self.JA, self.S, self.JO), "O")
            self.O = np.repeat(self.O, self.JA, axis=0)
            self.O_line = np.repeat(self.O_line, self.JA, axis=0)

    def _expand_R(self) -> None:
        if self.R.shape[1] == 1 and self.JA > 1:
            # unchecked, a huge JA was numpy's "Unable to allocate 14.6 TiB" as the message
            self._check_bytes((self.S, self.JA), "R")
            self.R = np.repeat(self.R, self.JA, axis=1)

    def _ja_for_T(self, ja):
        if ja is not ALL:
            self._expand_T()
        return ja

    def _ja_for_O(self, ja):
        if ja is not ALL:
            self._expand_O()
        return ja

    # ---------------------------------------------------------------- body
    def _data_lines(self, max_lines: int) -> list[tuple[int, str]]:
        """Following lines that hold numbers or 'uniform'/'identity' (up to max_lines)."""
        out = []
        while len(out) < max_lines:
            number, text = self.lines.peek()
            if number is None or (text[0] in "TOR" and _STMT_RE.match(text)):
                break
            self.lines.next()
            out.append((number, text))
        return out

    def _row(self, n: int, what: str, allow_uniform: bool = True) -> np.ndarray:
        stmt_line = self.line
        data = self._data_lines(1)
        if not data:
            raise self.error(f"{what}: expected a row of {n} numbers on the next line")
        self.line, text = data[0]
        if text == "uniform" and allow_uniform:
            return np.full(n, 1.0 / n)
        values = self._numbers(text)
        if values.size != n:
            raise self.error(f"{what}: expected {n} entries, got {values.size}")
        self.line = stmt_line
        return values

    def _matrix(self, rows: int, cols: int, what: str, keywords: Sequence[str]) -> np.ndarray:
        stmt_line = self.line
        # each row's own line, so a row that does not sum to 1 is reported where it is
        # written (fireFighting's T matrices have 432 rows under one statement line)
        self.matrix_row_lines: np.ndarray | int = stmt_line
        number, text = self.lines.peek()
        if number is not None and text in keywords:
            self.lines.next()
            if text == "uniform":
                return np.full((rows, cols), 1.0 / cols)
            return np.eye(rows)
        data = self._data_lines(rows)
        if not data:
            kw = " or ".join(repr(k) for k in keywords)
            raise self.error(f"{what}: expected a {rows}x{cols} matrix or {kw} on the next lines")
        # One conversion for the whole block (the hybrid file has ~20,000 matrices); lines are
        # still checked one by one so an error can name its line.
        tokens = []
        for r, (self.line, text) in enumerate(data):
            if not _NUM_LINE_RE.match(text):
                self._numbers(text)                      # raises with the offending token
            row = text.split()
            if len(row) != cols:
                raise self.error(f"{what}: row {r}: expected {cols} entries, got {len(row)}")
            tokens.extend(row)
        if len(data) != rows:
            raise self.error(f"{what}: expected {rows} rows, got {len(data)}")
        self.matrix_row_lines = np.array([n for n, _ in data], dtype=np.int64)
        out = np.array(tokens, dtype=float).reshape(rows, cols)
        if not np.isfinite(out).all():
            self.line = data[int(np.argwhere(~np.isfinite(out))[0][0])][0]
            raise self.error("number out of range in matrix row")
        self.line = stmt_line
        return out

    def parse_body(self) -> None:
        self.field = None
        S, JO = self.S, self.JO
        self.T = np.zeros((1, S, S))
        self.O = np.zeros((1, S, JO))
        self.R = np.zeros((S, 1))
        # Last line that wrote each row, so a bad sum found at the end can name a line.
        self.T_line = np.zeros((1, S), dtype=np.int64)
        self.O_line = np.zeros((1, S), dtype=np.int64)
        while True:
            number, text = self.lines.next()
            if number is None:
                break
            self.line = number
            self.field = None
            m = _STMT_RE.match(text)
            if not m:
                raise self.error(f"syntax error: expected a 'T:', 'O:' or 'R:' statement, "
                                 f"got {text[:60]!r}")
            kind, rest = m.group(1), m.group(2)
            self.field = kind
            fields = rest.split(":")
            if kind == "T":
                self._statement_T(fields)
            elif kind == "O":
                self._statement_O(fields)
            else:
                self._statement_R(fields)

    def _form(self, fields: list[str], kind: str, n_full: int) -> int:
        """Number of index fields before the data: n_full for the per-entry form, fewer when a
        row/matrix follows on the next lines (the line then ends with ':')."""
        if len(fields) == n_full + 1:
            return n_full
        # R needs at least 'R: ja : s :' (a matrix over s2 and jo); T and O 'X: ja :'.
        min_fields = 3 if kind == "R" else 2
        if min_fields <= len(fields) <= n_full and fields[-1].strip() == "":
            return len(fields) - 1
        forms = {"T": "'T: ja : s : s2 : p', 'T: ja : s :' + row or 'T: ja :' + matrix",
                 "O": "'O: ja : s2 : jo : p', 'O: ja : s2 :' + row or 'O: ja :' + matrix",
                 "R": "'R: ja : s : s2 : jo : r', 'R: ja : s : s2 :' + row or "
                      "'R: ja : s :' + matrix"}[kind]
        raise self.error(f"syntax error in {kind} statement: expected {forms}")

    def _statement_T(self, fields: list[str]) -> None:
        n = self._form(fields, "T", 3)
        ja = self.joint(fields[0], "a")
        line = self.line
        if n == 3:
            s, s2 = self.state(fields[1]), self.state(fields[2])
            p = self._number(fields[3])
            ja = self._ja_for_T(ja)
            self.T[ja, s, s2] = p
            self.T_line[ja, s] = line
        elif n == 2:
            s = self.state(fields[1])
            row = self._row(self.S, "T row")
            ja = self._ja_for_T(ja)
            self.T[ja, s, :] = row
            self.T_line[ja, s] = line
        else:
            mat = self._matrix(self.S, self.S, "T matrix", ("uniform", "identity"))
            ja = self._ja_for_T(ja)
            self.T[ja] = mat
            self.T_line[ja] = self.matrix_row_lines

    def _statement_O(self, fields: list[str]) -> None:
        n = self._form(fields, "O", 3)
        ja = self.joint(fields[0], "a")
        line = self.line
        if n == 3:
            s2, jo = self.state(fields[1]), self.joint(fields[2], "o")
            p = self._number(fields[3])
            ja = self._ja_for_O(ja)
            _assign(self.O, (ja, s2, jo), p)
            self.O_line[ja, s2] = line
        elif n == 2:
            s2 = self.state(fields[1])
            row = self._row(self.JO, "O row")
            ja = self._ja_for_O(ja)
            self.O[ja, s2, :] = row
            self.O_line[ja, s2] = line
        else:
            mat = self._matrix(self.S, self.JO, "O matrix", ("uniform",))
            ja = self._ja_for_O(ja)
            self.O[ja] = mat
            self.O_line[ja] = self.matrix_row_lines

    def _statement_R(self, fields: list[str]) -> None:
        n = self._form(fields, "R", 4)
        ja = self.joint(fields[0], "a")
        s = self.state(fields[1])
        if n == 2:
            # R: ja : s :  + an S x JO matrix: entry (s2, jo) adds T(s2|s,ja) O(jo|ja,s2) r.
            mat = self._matrix(self.S, self.JO, "R matrix", ())
            self._add_R(ja, s, ALL, mat, use_O=True)
            return
        s2 = self.state(fields[2])
        if n == 3:
            row = self._row(self.JO, "R row", allow_uniform=False)
            self._add_R(ja, s, s2, row, use_O=True)
            return
        jo = self.joint(fields[3], "o")
        r = self._number(fields[4])
        if s2 is ALL and jo is ALL:
            # R: ja : s : * : * : r sets R(s, ja).
            if ja is not ALL:
                self._expand_R()
            self.R[s, ja if self.R.shape[1] > 1 else ALL] = r
        elif jo is ALL:
            self._add_R(ja, s, s2, r, use_O=False)
        else:
            rvec = np.zeros(self.JO)
            rvec[jo] = r
            self._add_R(ja, s, s2, rvec, use_O=True)

    def _add_R(self, ja, s, s2, r, use_O: bool) -> None:
        """R(s, ja) += sum over s2 of T(s2|s,ja) * (r if not use_O else O(.|ja,s2) . r).

        With use_O, ``r`` is a (JO,) vector of rewards per joint observation, or an (S, JO)
        matrix indexed by s2. Uses T and O as they are now (MADP's semantics)."""
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported at the end
            self._add_R_inner(ja, s, s2, r, use_O)

    def _add_R_inner(self, ja, s, s2, r, use_O: bool) -> None:
        per_ja = ja is not ALL or self.T.shape[0] > 1 or (use_O and self.O.shape[0] > 1)
        if per_ja:
            self._expand_R()
            ja_idx = np.arange(self.JA) if ja is ALL else np.atleast_1d(ja)
        else:
            ja_idx = np.zeros(1, dtype=np.int64)
        s_idx = np.arange(self.S) if s is ALL else np.array([s])
        s2_idx = np.arange(self.S) if s2 is ALL else np.array([s2])
        t_ja = ja_idx if self.T.shape[0] > 1 else np.zeros_like(ja_idx)
        trans = self.T[np.ix_(t_ja, s_idx, s2_idx)]               # (k, |s|, |s2|)
        if not use_O:
            gain = trans.sum(axis=2) * r                          # (k, |s|)
        else:
            o_ja = ja_idx if self.O.shape[0] > 1 else np.zeros_like(ja_idx)
            obs = self.O[np.ix_(o_ja, s2_idx, np.arange(self.JO))]  # (k, |s2|, JO)
            if np.ndim(r) == 1:
                obs_r = obs @ r                                   # (k, |s2|)
            else:
                obs_r = np.einsum("kto,to->kt", obs, r[s2_idx])
            gain = np.einsum("kst,kt->ks", trans, obs_r)
        if not per_ja:
            self.R[s_idx, :] += gain[0][:, None]
        else:
            self.R[np.ix_(s_idx, ja_idx)] += gain.T

    # ---------------------------------------------------------------- finish
    def _check_rows(self, tensor, lines, label: str) -> None:
        sums = tensor.sum(axis=2)
        bad = (np.abs(sums - 1.0) > self.row_tol) | (tensor < 0).any(axis=2)
        if not bad.any():
            return
        ja, s = (int(x) for x in np.argwhere(bad)[0])
        if tensor.shape[0] == 1:
            ja_txt = "every joint action"
        else:
            comps = joint_components(ja, self.action_sizes)
            ja_txt = "joint action (" + ", ".join(
                self.action_names[i][c] for i, c in enumerate(comps)) + ")"
        line = int(lines[ja, s]) or None
        if (tensor[ja, s] < 0).any():
            problem = "has a negative entry"
        elif line is None:
            problem = "is never specified (sums to 0, not 1)"
        else:
            problem = f"sums to {sums[ja, s]:.12g}, not 1"
        what = "state" if label == "T" else "next state"
        raise ModelError(f"{label} row for {ja_txt}, {what} {self.state_names[s]!r} {problem}",
                         source=self.source, line=line)

    def model(self) -> DecPOMDP:
        if not np.isfinite(self.R).all():
            s, ja = (int(x) for x in np.argwhere(~np.isfinite(self.R))[0])
            raise ModelError(f"reward for state {self.state_names[s]!r} (joint action {ja}) "
                             f"overflows", source=self.source, field="R")
        self._check_rows(self.T, self.T_line, "T")
        self._check_rows(self.O, self.O_line, "O")
        model = DecPOMDP(
            name=self.name, agent_names=self.agent_names, state_names=self.state_names,
            action_names=self.action_names, observation_names=self.observation_names,
            discount=self.discount, initial_belief=self.b0, transition=self.T,
            observation=self.O, reward=self.R, metadata={"source": self.source})
        try:
            return model.validate()
        except ModelError as exc:  # validate knows no file: add ours
            raise ModelError(exc.message, source=self.source) from None


def parse_dpomdp(text: str, *, source: str = "<string>", name: str | None = None,
                 row_tol: float = DEFAULT_ROW_TOL,
                 max_bytes: int = DEFAULT_MAX_BYTES) -> DecPOMDP:
    """Parse the text of a ``.dpomdp`` file. Only :class:`ModelError` escapes on bad input."""
    parser = _Parser(text, source, name or Path(source).stem, row_tol, max_bytes)
    try:
        parser.parse_header()
        parser.parse_body()
        return parser.model()
    except ModelError:
        raise
    except (ValueError, IndexError, OverflowError, MemoryError) as exc:
        # Defensive: a shape or index problem our checks did not anticipate is still bad input.
        raise ModelError(f"cannot interpret statement: {exc}", source=source,
                         line=parser.line) from None


def read_dpomdp(path, **kwargs) -> DecPOMDP:
    path = Path(path)
    try:
        # the text is never larger than the tensors it may expand to
        data = read_input(path, kwargs.get("max_bytes", DEFAULT_MAX_BYTES),
                          what=".dpomdp model file")
    except InputFileError as exc:
        raise ModelError(exc.reason, source=str(path)) from None
    try:
        # utf-8-sig: Windows editors (Notepad) start a UTF-8 file with a byte-order mark,
        # which made line 1 read "got '\ufeff'" against a header that looks right
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ModelError(f"not a text file (byte {exc.start} is not UTF-8)",
                         source=str(path)) from None
    return parse_dpomdp(text, source=str(path), name=kwargs.pop("name", path.stem), **kwargs)


# ==================================================================== writer
def _check_name(name: str, what: str, source: str) -> None:
    if not _NAME_RE.match(name) or name in _RESERVED:
        raise ModelError(f"{what} name {name!r} cannot be written to a .dpomdp file (names match "
                         f"[A-Za-z][A-Za-z0-9_-]* and are not reserved words)", source=source)


def _names_field(names: Sequence[str], prefix: str, what: str, source: str) -> str:
    """A count when the names are the ones the reader would generate, else the names."""
    if tuple(names) == default_names(prefix, len(names)):
        return str(len(names))
    for n in names:
        _check_name(n, what, source)
    return " ".join(names)


def _fmt_row(values: np.ndarray) -> str:
    # repr of a Python float is the shortest string that reads back to the same double
    # (at most 17 significant digits), which MADP's real_p also reads exactly.
    return " ".join(["0" if v == 0.0 else repr(v) for v in values.tolist()])


def _fmt(v: float) -> str:
    return "0" if v == 0.0 else repr(float(v))


def format_dpomdp(model: DecPOMDP, *, comments: Sequence[str] = (),
                  row_tol: float = MADP_ROW_TOL) -> str:
    """The model as ``.dpomdp`` text that MADP's parser accepts and ours reads back identically.

    Joint actions are written as per-agent indices (``2 0 1``), which is valid whether the file
    declares names or counts. Action-independent T or O (leading axis 1) is written once as
    ``T: * :`` / ``O: * :`` with a matrix; otherwise each joint action gets a matrix, or
    per-entry lines when the matrix is sparse. Rows are checked at MADP's tolerance first so a
    file we write is never one MADP rejects.
    """
    source = model.name
    model.validate()
    for label, tensor in (("T", model.transition), ("O", model.observation)):
        sums = tensor.sum(axis=2)
        negative = (tensor < 0).any(axis=2)      # validate() lets -1e-9 through; the reader not
        bad = np.argwhere((np.abs(sums - 1.0) > row_tol) | negative)
        if bad.size:
            ja, s = (int(x) for x in bad[0])
            problem = "has a negative entry" if negative[ja, s] else f"sums to {sums[ja, s]!r}"
            raise ModelError(f"{label} row (joint action {ja}, state {model.state_names[s]!r}) "
                             f"{problem}: MADP would reject it (tolerance "
                             f"{row_tol:g}); renormalise before writing", source=source)
    b0 = model.initial_belief
    if (b0 < 0).any() or abs(float(b0.sum()) - 1.0) > row_tol:
        # the reader (like MADP) checks the start distribution at the same tolerance
        raise ModelError(f"initial belief sums to {float(b0.sum())!r}"
                         + (" and has a negative entry" if (b0 < 0).any() else "")
                         + f": the file would be rejected (tolerance {row_tol:g}); renormalise "
                         f"before writing", source=source)
    n = model.n_agents
    S = model.n_states
    out = io.StringIO()
    w = out.write
    w(f"# {model.name}: written by formation.decpomdp.dpomdp_io (MADP .dpomdp format)\n")
    w("# joint actions/observations below are given as per-agent indices, agent 0 first\n")
    described = [model.metadata["description"]] if model.metadata.get("description") else []
    for c in [*described, *comments]:
        for line in str(c).splitlines() or [""]:
            w(f"# {line}\n")
    w(f"agents: {_names_field(model.agent_names, AGENT_PREFIX, 'agent', source)}\n")
    w(f"discount: {float(model.discount)!r}\n")
    w("values: reward\n")
    w(f"states: {_names_field(model.state_names, STATE_PREFIX, 'state', source)}\n")
    if np.all(b0 == np.full(S, 1.0 / S)):
        w("start:\nuniform\n")
    else:
        w(f"start:\n{_fmt_row(b0)}\n")
    w("actions:\n")
    for names in model.action_names:
        w(_names_field(names, ACTION_PREFIX, "action", source) + "\n")
    w("observations:\n")
    for names in model.observation_names:
        w(_names_field(names, OBS_PREFIX, "observation", source) + "\n")

    def ja_label(ja: int) -> str:
        if n == 1:
            return str(ja)
        return " ".join(str(c) for c in joint_components(ja, model.action_sizes))

    def jo_label(jo: int) -> str:
        if n == 1:
            return str(jo)
        return " ".join(str(c) for c in joint_components(jo, model.observation_sizes))

    def write_block(kind: str, tensor: np.ndarray, col_label: Callable[[int], str]) -> None:
        if tensor.shape[0] == 1:
            w(f"{kind}: * :\n")
            for row in tensor[0]:
                w(_fmt_row(row) + "\n")
            return
        for ja in range(tensor.shape[0]):
            mat = tensor[ja]
            nz = np.argwhere(mat != 0.0)
            label = ja_label(ja)
            # A per-entry line costs ~30 characters and a statement to parse per non-zero; a
            # matrix ~2 characters per zero and ~20 per non-zero, and parses a line at a time.
            if len(nz) * 16 < mat.size:
                for s, c in nz.tolist():
                    w(f"{kind}: {label} : {s} : {col_label(c)} : {_fmt(mat[s, c])}\n")
            else:
                w(f"{kind}: {label} :\n")
                for row in mat:
                    w(_fmt_row(row) + "\n")

    write_block("T", model.transition, str)
    write_block("O", model.observation, jo_label)
    R = model.reward
    for s in range(S):
        if R.shape[1] == 1:
            if R[s, 0] != 0.0:
                w(f"R: * : {s} : * : * : {_fmt(R[s, 0])}\n")
            continue
        for ja in np.flatnonzero(R[s] != 0.0).tolist():
            w(f"R: {ja_label(ja)} : {s} : * : * : {_fmt(R[s, ja])}\n")
    return out.getvalue()


def write_dpomdp(model: DecPOMDP, path, **kwargs) -> Path:
    path = Path(path)
    text = format_dpomdp(model, **kwargs)
    path.write_text(text, encoding="utf-8", newline="\n")
    return path


# ==================================================================== native format
NATIVE_FORMAT = "formation-decpomdp-native"
NATIVE_VERSION = 1


def _json_safe(value):
    """The JSON-representable part of metadata (numpy scalars/arrays become lists)."""
    if isinstance(value, (str, bool, int, float)) or value is None:
        return value
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray) and value.size <= 4096:
        return value.tolist()
    if isinstance(value, (list, tuple)):
        items = [_json_safe(v) for v in value]
        return None if any(i is _SKIP for i in items) else items
    if isinstance(value, dict):
        out = {str(k): _json_safe(v) for k, v in value.items()}
        return {k: v for k, v in out.items() if v is not _SKIP}
    return _SKIP


_SKIP = object()


def save_native(model, path) -> Path:
    """Write ``model`` as an ``.npz``: a JSON header (names, discount, metadata) plus arrays.

    If ``model.metadata['factored']`` holds a factored transition (see
    :mod:`formation.decpomdp.builders`), only its per-agent matrices are stored and the joint
    T is rebuilt on load: for the hybrid model that is 3 x 27 x 8 x 8 doubles instead of
    19,683 x 8 x 8. A :class:`~formation.decpomdp.builders.FactoredModel` (hybrid N = 5) is
    accepted as well; read it back with :func:`load_native_factored`.
    """
    path = Path(path)
    factored = getattr(model, "factored", None) or model.metadata.get("factored")
    arrays = {"initial_belief": model.initial_belief, "observation": model.observation,
              "reward": model.reward}
    header = {
        "format": NATIVE_FORMAT, "version": NATIVE_VERSION, "name": model.name,
        "agent_names": list(model.agent_names), "state_names": list(model.state_names),
        "action_names": [list(a) for a in model.action_names],
        "observation_names": [list(o) for o in model.observation_names],
        "discount": float(model.discount),
        "metadata": {k: v for k, v in _json_safe(
            {k: v for k, v in model.metadata.items() if k != "factored"}).items()},
    }
    if factored is not None:
        header["transition"] = {"kind": "factored", **factored.header()}
        for i, m in enumerate(factored.agent_matrices):
            arrays[f"factor_{i}"] = m
    else:
        header["transition"] = {"kind": "dense"}
        arrays["transition"] = model.transition
    arrays["header"] = np.frombuffer(json.dumps(header).encode("utf-8"), dtype=np.uint8)
    with open(path, "wb") as fh:   # a file object: np.savez would otherwise append '.npz'
        np.savez_compressed(fh, **arrays)
    return path


def _read_native(path):
    path = Path(path)
    source = str(path)
    try:
        check_input(path)
    except InputFileError as exc:
        raise ModelError(exc.reason, source=source) from None
    try:
        with open(path, "rb") as fh:
            if fh.read(4) != b"PK\x03\x04":  # else numpy takes any other bytes for a pickle
                raise ModelError("not a native model file (not an .npz archive)",
                                 source=source)
            fh.seek(0)
            with np.load(fh, allow_pickle=False) as data:
                arrays = {k: data[k] for k in data.files}
    except ModelError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ModelError(f"not a native model file: {exc}", source=source) from None
    except MemoryError:  # numpy allocates the shape an array's header claims before reading
        raise ModelError("not a native model file: an array's header claims more memory "
                         "than there is", source=source) from None
    try:
        header = json.loads(bytes(arrays.pop("header")).decode("utf-8"))
    except (KeyError, ValueError) as exc:
        raise ModelError(f"native model file has no readable header: {exc}",
                         source=source) from None
    if not isinstance(header, dict) or header.get("format") != NATIVE_FORMAT:
        header = header if isinstance(header, dict) else {}
        raise ModelError(f"not a {NATIVE_FORMAT} file (format={header.get('format')!r})",
                         source=source)
    if header.get("version") != NATIVE_VERSION:
        raise ModelError(f"native model version {header.get('version')!r} not supported "
                         f"(this code reads version {NATIVE_VERSION})", source=source)
    return source, header, arrays


def _native_fields(header: dict, arrays: dict) -> dict:
    return dict(
        name=header["name"], agent_names=tuple(header["agent_names"]),
        state_names=tuple(header["state_names"]),
        action_names=tuple(tuple(a) for a in header["action_names"]),
        observation_names=tuple(tuple(o) for o in header["observation_names"]),
        discount=float(header["discount"]), initial_belief=arrays["initial_belief"],
        observation=arrays["observation"], reward=arrays["reward"],
        metadata=dict(header["metadata"]))


def _native_factored(header: dict, arrays: dict):
    from formation.decpomdp.builders import FactoredTransition
    spec = header["transition"]
    return FactoredTransition.from_header(
        spec, [arrays[f"factor_{i}"] for i in range(len(header["agent_names"]))])


def load_native_factored(path):
    """A native file holding a factored transition, as a
    :class:`~formation.decpomdp.builders.FactoredModel` (T is never built: for hybrid N = 5)."""
    from formation.decpomdp.builders import FactoredModel
    source, header, arrays = _read_native(path)
    try:
        if header["transition"]["kind"] != "factored":
            raise ModelError("this native file holds a dense T; use load_native",
                             source=source)
        model = FactoredModel(**_native_fields(header, arrays),
                              factored=_native_factored(header, arrays))
    except ModelError:
        raise   # a ValueError too: the broad handler below would bury it as "inconsistent"
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"native model file is incomplete or inconsistent: {exc!r}",
                         source=source) from None
    S = len(model.state_names)
    if model.observation.shape[1:] != (S, math.prod(len(o) for o in model.observation_names)) \
            or np.abs(model.observation.sum(axis=2) - 1).max() > 1e-9:
        raise ModelError("native model file: observation array has the wrong shape or rows "
                         "that are not distributions", source=source)
    return model


def load_native(path, *, max_bytes: int = DEFAULT_MAX_BYTES) -> DecPOMDP:
    """A native file as a :class:`DecPOMDP` (a factored T is built densely, up to max_bytes)."""
    source, header, arrays = _read_native(path)
    try:
        fields = _native_fields(header, arrays)
        if header["transition"]["kind"] == "factored":
            factored = _native_factored(header, arrays)
            try:
                transition = factored.dense(max_bytes=max_bytes)
            except ModelError as exc:
                raise ModelError(f"{exc.message}; load_native_factored reads it without "
                                 f"building T", source=source) from None
            fields["metadata"]["factored"] = factored
        else:
            transition = arrays["transition"]
        model = DecPOMDP(**fields, transition=transition)
    except ModelError:
        raise   # a ValueError too: the broad handler below would bury it as "inconsistent"
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"native model file is incomplete or inconsistent: {exc!r}",
                         source=source) from None
    try:
        return model.validate()
    except ModelError as exc:
        raise ModelError(exc.message, source=source) from None


# ==================================================================== load_model
def load_model(spec, **kwargs) -> DecPOMDP:
    """A model from a ``.dpomdp`` path, a native ``.npz`` path, or a builder spec.

    Builder specs: ``"hybrid"``, ``"detached"``, optionally with keyword arguments after a
    colon, e.g. ``"hybrid:n_agents=2,wrong_observation=uniform"``; ``kwargs`` are passed to the
    builder too (and override the spec's). Paths are told apart by their suffix.
    """
    text = str(spec)
    path = Path(text)
    if path.suffix == ".dpomdp":
        return read_dpomdp(path, **kwargs)
    if path.suffix == ".npz":
        return load_native(path, **kwargs)
    from formation.decpomdp import builders
    name, _, args = text.partition(":")
    name = name.strip()
    if name not in builders.BUILDERS:
        raise ModelError(f"unknown model {text!r}: expected a .dpomdp or .npz file, or one of "
                         f"the builders {', '.join(sorted(builders.BUILDERS))} "
                         f"(e.g. 'hybrid:n_agents=3')", source=text)
    options: dict = {}
    for item in filter(None, (a.strip() for a in args.split(","))):
        key, eq, value = item.partition("=")
        if not eq:
            raise ModelError(f"builder option {item!r} is not key=value", source=text)
        value = value.strip()
        options[key.strip()] = int(value) if _INT_RE.match(value) else (
            float(value) if _NUM_RE.match(value) else value)
    options.update(kwargs)
    try:
        return builders.BUILDERS[name](**options)
    except TypeError as exc:
        raise ModelError(f"bad options for builder {name!r}: {exc}", source=text) from None
