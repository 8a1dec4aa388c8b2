"""Policy files (JSON, format ``formation-policy/1``) and the per-agent executor a controller runs.

File layout::

    {"format": "formation-policy/1", "model": "<model name>", "n_agents": 3,
     "actions": [["a0", "a1", ...], ...per agent], "observations": [["o0", ...], ...per agent],
     "kind": "tree" | "stationary", "horizon": 2 | null, "discount": 0.9,
     "value": 1.23, "value_undiscounted": 1.5, "solver": "jesp",
     "agents": [{"tree": {"": 3, "0": 5, "1": 2, "0,1": 7}}, ...]          # kind = tree
     "agents": [{"stationary": [4, 4, 13, ...], "initial": 4}, ...]       # kind = stationary

Tree keys are the comma-joined observation indices of the history since the tree started
(length 0 .. h-1), values are action indices. A tree file may omit histories (unreachable ones):
the executor then fails loudly if such a history ever occurs, rather than inventing an action.
"""

from __future__ import annotations

import errno
import json
import math
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from formation.decpomdp.evaluate import (MAX_TREE_NODES, StationaryPolicy, TreePolicy, history_of_index,
                                         n_histories, tree_too_large)
from formation.errors import ModelError
from formation.inputfile import InputFileError, read_input

FORMAT = "formation-policy/1"
# Above the largest tree policy the solvers write (MAX_TREE_NODES nodes per agent, a few
# characters a node); the cap is there for /dev/zero and the like, not for real policies.
MAX_POLICY_BYTES = 2**30


# --------------------------------------------------------------------------- writing
def policy_document(model, policy, *, value: float | None = None,
                    value_undiscounted: float | None = None, solver: str = "",
                    discount: float | None = None) -> dict[str, Any]:
    """The JSON document for ``policy`` on ``model`` (a DecPOMDP)."""
    agents = []
    if isinstance(policy, TreePolicy):
        for i, arr in enumerate(policy.actions):
            n_obs = model.observation_sizes[i]
            agents.append({"tree": {",".join(str(o) for o in history_of_index(k, n_obs)): int(a)
                                    for k, a in enumerate(arr)}})
        kind, horizon = "tree", int(policy.horizon)
    elif isinstance(policy, StationaryPolicy):
        for i, mp in enumerate(policy.maps):
            entry: dict[str, Any] = {"stationary": [int(a) for a in mp]}
            if policy.initial is not None:
                entry["initial"] = int(policy.initial[i])
            agents.append(entry)
        kind, horizon = "stationary", None
    else:
        raise TypeError(f"not a policy: {type(policy).__name__}")
    return {"format": FORMAT, "model": model.name, "n_agents": model.n_agents,
            "actions": [list(a) for a in model.action_names],
            "observations": [list(o) for o in model.observation_names],
            "kind": kind, "horizon": horizon,
            "discount": float(model.discount if discount is None else discount),
            "value": None if value is None else float(value),
            "value_undiscounted": None if value_undiscounted is None else float(value_undiscounted),
            "solver": solver, "agents": agents}


def save_policy(path, model, policy, **meta) -> Path:
    """Write atomically (temp file + rename) so a controller never reads half a policy."""
    path = Path(path)
    if path.is_dir() or path.name in ("", ".", ".."):
        # with_name('.') raises ValueError, and a temp file beside a directory would be left
        # behind when the rename fails: refuse before writing anything
        raise IsADirectoryError(errno.EISDIR, os.strerror(errno.EISDIR), str(path))
    doc = policy_document(model, policy, **meta)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(json.dumps(doc, indent=1) + "\n")
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)     # a failed write leaves nothing behind
        raise
    return path


def save_result(path, model, result) -> Path:
    """Write a solver result (value, solver name and discount come from the result)."""
    return save_policy(path, model, result.policy, value=result.value,
                       value_undiscounted=result.value_undiscounted, solver=result.solver,
                       discount=result.discount)


# --------------------------------------------------------------------------- reading
class PolicyFile:
    """A validated policy file."""

    def __init__(self, doc: dict[str, Any], source: str):
        self.doc, self.source = doc, source
        self.model: str = doc["model"]
        self.n_agents: int = doc["n_agents"]
        self.actions: list[list[str]] = doc["actions"]
        self.observations: list[list[str]] = doc["observations"]
        self.kind: str = doc["kind"]
        self.horizon: int | None = doc["horizon"]
        self.discount: float = doc["discount"]
        self.value = doc.get("value")
        self.value_undiscounted = doc.get("value_undiscounted")
        self.solver: str = doc.get("solver", "")
        self.agents: list[dict[str, Any]] = doc["agents"]

    def agent(self, index: int) -> "AgentPolicy":
        if not 0 <= index < self.n_agents:
            raise ModelError(f"no agent {index} in a {self.n_agents}-agent policy",
                             source=self.source, field="agents")
        return AgentPolicy(self, index)

    def joint_policy(self):
        """The in-memory joint policy (TreePolicy / StationaryPolicy) for evaluation.

        Missing tree entries (unreachable histories) become action 0: they carry zero
        probability, so the value does not depend on them.
        """
        if self.kind == "tree":
            acts = []
            for i, a in enumerate(self.agents):
                n_obs = len(self.observations[i])
                arr = np.zeros(n_histories(n_obs, self.horizon), dtype=np.int64)
                for key, act in a["tree"].items():
                    obs = [int(x) for x in key.split(",")] if key else []
                    k = sum(o * n_obs ** (len(obs) - 1 - j) for j, o in enumerate(obs))
                    arr[_offset(n_obs, len(obs)) + k] = act
                acts.append(arr)
            return TreePolicy(self.horizon, tuple(acts))
        init = tuple(a["initial"] for a in self.agents) if all("initial" in a for a in self.agents) else None
        return StationaryPolicy(tuple(np.array(a["stationary"], dtype=np.int64) for a in self.agents), init)


def _offset(n_obs: int, length: int) -> int:
    return length if n_obs == 1 else (n_obs ** length - 1) // (n_obs - 1)


def _fail(path: str, field: str, message: str):
    raise ModelError(message, source=path, field=field)


def _json_int(digits: str) -> int | float:
    # An integer of thousands of digits raised ValueError (Python's 4300-digit limit) or, as
    # a value, OverflowError in isfinite: as a float it is inf, which the checks refuse.
    return int(digits) if len(digits) <= 300 else float(digits)


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _check_names(doc, key, path, expect, label):
    names = doc.get(key)
    if not isinstance(names, list) or len(names) != doc["n_agents"] or not all(
            isinstance(lst, list) and lst and all(isinstance(x, str) for x in lst) for lst in names):
        _fail(path, key, f"expected one non-empty list of {label} names per agent")
    if expect is not None:
        expect = [list(e) for e in expect]
        if len(expect) != len(names):
            _fail(path, key, f"file has {label}s for {len(names)} agents, expected {len(expect)}")
        for i, (got, want) in enumerate(zip(names, expect)):
            if got != want:
                _fail(path, f"{key}[{i}]", f"{label}s {got} do not match the expected {want}")


_KEYS = ("format", "model", "n_agents", "actions", "observations", "kind", "horizon",
         "discount", "value", "value_undiscounted", "solver", "agents")
# A stationary agent's "initial" is the action of the first step; misspelt, the map was
# applied to the first observation instead, which the solver's value does not assume.
_AGENT_KEYS = {"tree": ("tree",), "stationary": ("stationary", "initial")}


def load_policy(path, expect_agents: int | None = None,
                expect_actions: Sequence[Sequence[str]] | None = None,
                expect_observations: Sequence[Sequence[str]] | None = None) -> PolicyFile:
    """Read and validate a policy file; every problem is a ModelError naming the field."""
    path_s = str(path)
    try:
        data = read_input(path, MAX_POLICY_BYTES, what="policy file")
    except InputFileError as exc:
        raise ModelError(f"cannot read policy: {exc.reason}", source=path_s) from None
    try:
        # read_text() raised UnicodeDecodeError (a traceback) on a non-UTF-8 file; utf-8-sig
        # also takes the byte-order mark a Windows editor puts in front
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ModelError(f"not a text file (byte {exc.start} is not UTF-8)",
                         source=path_s) from None
    try:
        doc = json.loads(text, parse_int=_json_int)
    except json.JSONDecodeError as exc:
        raise ModelError(f"not JSON: {exc.msg}", source=path_s, line=exc.lineno) from exc
    if not isinstance(doc, dict):
        _fail(path_s, "", "a policy file is a JSON object")
    if doc.get("format") != FORMAT:
        _fail(path_s, "format", f"expected {FORMAT!r}, found {doc.get('format')!r}")
    for key in ("model", "n_agents", "actions", "observations", "kind", "horizon", "discount", "agents"):
        if key not in doc:
            _fail(path_s, key, "missing")
    # as in a scenario: a misspelt optional key ("intial") was ignored without a word
    for key in doc:
        if key not in _KEYS:
            _fail(path_s, str(key), f"unknown field (known: {', '.join(_KEYS)})")
    if not isinstance(doc["model"], str):
        _fail(path_s, "model", "must be a string")
    n = doc["n_agents"]
    if not _is_int(n) or n < 1:
        _fail(path_s, "n_agents", f"must be a positive integer, not {n!r}")
    if expect_agents is not None and n != expect_agents:
        _fail(path_s, "n_agents", f"policy is for {n} agents, expected {expect_agents}")
    _check_names(doc, "actions", path_s, expect_actions, "action")
    _check_names(doc, "observations", path_s, expect_observations, "observation")
    kind = doc["kind"]
    if kind not in ("tree", "stationary"):
        _fail(path_s, "kind", f"must be 'tree' or 'stationary', not {kind!r}")
    h = doc["horizon"]
    if kind == "tree" and (not _is_int(h) or h < 1):
        _fail(path_s, "horizon", f"a tree policy needs a positive integer horizon, not {h!r}")
    if kind == "tree":
        # no more than the solvers can write (check_horizon): a larger horizon made
        # joint_policy() compute o ** (h - 1) as a Python integer, for ever when h is 10^30
        for i, obs in enumerate(doc["observations"]):
            if tree_too_large(len(obs), h, MAX_TREE_NODES):
                _fail(path_s, "horizon", f"horizon {h}: agent {i}'s tree would have more than "
                      f"{MAX_TREE_NODES:,} nodes ({len(obs)} observations)")
    if kind == "stationary" and h is not None:
        _fail(path_s, "horizon", "a stationary policy has horizon null")
    g = doc["discount"]
    if not isinstance(g, (int, float)) or isinstance(g, bool) or not 0.0 <= g <= 1.0:
        _fail(path_s, "discount", f"must be a number in [0, 1], not {g!r}")
    for key in ("value", "value_undiscounted"):
        v = doc.get(key)
        if v is not None and (not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v)):
            _fail(path_s, key, f"must be a finite number or null, not {v!r}")
    agents = doc["agents"]
    if not isinstance(agents, list) or len(agents) != n:
        _fail(path_s, "agents", f"expected a list of {n} agent entries")
    for i, entry in enumerate(agents):
        n_act, n_obs = len(doc["actions"][i]), len(doc["observations"][i])
        where = f"agents[{i}]"
        if not isinstance(entry, dict) or kind not in entry:
            _fail(path_s, where, f"expected an object with a {kind!r} entry")
        for key in entry:
            if key not in _AGENT_KEYS[kind]:
                _fail(path_s, f"{where}.{key}", "unknown field in a "
                      f"{kind} policy (known: {', '.join(_AGENT_KEYS[kind])})")
        if kind == "tree":
            tree = entry["tree"]
            if not isinstance(tree, dict) or "" not in tree:
                _fail(path_s, f"{where}.tree", "expected an object with at least the root key \"\"")
            for key, act in tree.items():
                try:
                    obs = [int(x) for x in key.split(",")] if key else []
                except ValueError:
                    obs = None
                # canonical keys only: the executor looks histories up as "0,1", so "01",
                # " 1" or "1_0" (all accepted by int()) would pass here and fail in flight
                if obs is None or key != ",".join(str(o) for o in obs):
                    _fail(path_s, f"{where}.tree[{key!r}]", "key is not comma-joined observation "
                          "indices (e.g. \"0,3\", no spaces or leading zeros)")
                if len(obs) >= h or any(not 0 <= o < n_obs for o in obs):
                    _fail(path_s, f"{where}.tree[{key!r}]",
                          f"history must have length < {h} and observations in 0..{n_obs - 1}")
                if not _is_int(act) or not 0 <= act < n_act:
                    _fail(path_s, f"{where}.tree[{key!r}]", f"action {act!r} not in 0..{n_act - 1}")
        else:
            st = entry["stationary"]
            if not isinstance(st, list) or len(st) != n_obs or not all(
                    _is_int(a) and 0 <= a < n_act for a in st):
                _fail(path_s, f"{where}.stationary",
                      f"expected {n_obs} action indices in 0..{n_act - 1}")
            if "initial" in entry and not (_is_int(entry["initial"]) and 0 <= entry["initial"] < n_act):
                _fail(path_s, f"{where}.initial", f"action {entry['initial']!r} not in 0..{n_act - 1}")
    if kind == "stationary":
        # all or none: joint_policy() (and so the value) dropped every agent's initial action
        # when one lacked it, while the executors still played the others'
        has = ["initial" in entry for entry in agents]
        if any(has) and not all(has):
            i = has.index(False)
            _fail(path_s, f"agents[{i}].initial", "missing while other agents have one (a "
                  "stationary policy gives every agent an initial action or none)")
    return PolicyFile(doc, path_s)


# --------------------------------------------------------------------------- execution
class AgentPolicy:
    """What one agent's controller runs: ``reset()``, then ``act(observation)`` once per step.

    Tree kind: steps are counted from ``reset()``; at steps k*h the history is cleared and a new
    tree starts (the seed restarts the policy tree every h steps). The first action of every tree
    is its root action -- taken with no observation, so the observation passed at that step is
    ignored (pass ``None`` or the current one). At the other steps the observation is appended
    to the history and the tree's action for that history is returned.

    Stationary kind: the action for the observation. At the first step after ``reset()`` the
    file's ``initial`` action is used if it has one (the value the solver reports assumes it);
    without ``initial`` the map is applied to the observation given, which must then not be None.
    """

    def __init__(self, policy: PolicyFile, index: int):
        self.file, self.index = policy, index
        self.kind = policy.kind
        self.horizon = policy.horizon
        self.n_observations = len(policy.observations[index])
        self.n_actions = len(policy.actions[index])
        entry = policy.agents[index]
        self._tree: dict[str, int] = entry.get("tree", {})
        self._map: list[int] = entry.get("stationary", [])
        self._initial: int | None = entry.get("initial")
        self.reset()

    def reset(self) -> None:
        self._step = 0
        self._history: list[int] = []

    def _check_obs(self, observation) -> int:
        if not _is_int(observation) and not isinstance(observation, np.integer):
            raise ModelError(f"observation must be an integer index, not {observation!r}",
                             source=self.file.source, field=f"agents[{self.index}]")
        o = int(observation)
        if not 0 <= o < self.n_observations:
            raise ModelError(f"observation {o} not in 0..{self.n_observations - 1}",
                             source=self.file.source, field=f"agents[{self.index}]")
        return o

    def act(self, observation: int | None) -> int:
        step = self._step
        self._step += 1
        if self.kind == "tree":
            if step % self.horizon == 0:
                self._history = []          # a new tree: root action, no observation used
            else:
                self._history.append(self._check_obs(observation))
            key = ",".join(str(o) for o in self._history)
            try:
                return self._tree[key]
            except KeyError:
                raise ModelError(f"history {key!r} is not in the policy tree (the planner found it "
                                 f"unreachable)", source=self.file.source,
                                 field=f"agents[{self.index}].tree") from None
        if step == 0 and self._initial is not None:
            return self._initial
        if observation is None:
            raise ModelError("a stationary policy without an initial action needs an observation "
                             "at the first step", source=self.file.source,
                             field=f"agents[{self.index}].initial")
        return self._map[self._check_obs(observation)]
