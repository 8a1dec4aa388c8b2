"""Exact values of deterministic joint policies.

Two policy kinds, both deterministic and decentralised (each agent sees only its own
observations):

- :class:`TreePolicy` -- finite horizon ``h`` (``h`` counts decisions). Agent ``i`` maps each
  of its observation histories of length ``0 .. h-1`` to an action. Histories are stored in
  one flat array per agent: all histories of length 0, then of length 1, ...; within a length
  the history ``(o_1, ..., o_t)`` has mixed-radix index with ``o_1`` most significant (see
  :func:`history_index`).
- :class:`StationaryPolicy` -- infinite horizon: agent ``i`` maps its *last* observation to an
  action. The first decision has no observation; it is taken from ``initial`` (one action per
  agent). With ``initial=None`` the policy is applied to a *prior observation* drawn from
  ``O(. | s_0)``, which is only defined when the observation model does not depend on the
  action (the seed's models); that mirrors a flight controller that already has a measurement
  when it starts.

Conventions (shared with /work/shared/dpomdp/README.md): a_0 is chosen with no observation,
o_t is emitted on entering s_t after a_{t-1}, and V = sum_{t=0}^{h-1} gamma^t R(s_t, a_t), the
first reward undiscounted. Every evaluation returns both the discounted value and the plain
sum of expected rewards (what MADP's JESP and brute-force planners report).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from formation.decpomdp.model import DecPOMDP
from formation.errors import ConfigError, ModelError

# Numbers held for one stage's reachable joint observation histories in the forward pass: per
# history its S state probabilities and n agent history indices (~480 MB; hybrid N = 4 at
# h = 3 needs 17 M). Their number grows as JO^t, so a long horizon is refused here rather
# than exhausting the machine (dectiger at h = 22 took more than 11 GB before this check).
# The stage is computed in chunks of histories of at most FORWARD_CHUNK_ELEMENTS doubles, so
# K x S x JO is never held at once.
MAX_FORWARD_ELEMENTS = 60_000_000
FORWARD_CHUNK_ELEMENTS = 4_000_000


class EvaluationLimitError(ConfigError):
    """Evaluating a policy exactly would need more memory than :data:`MAX_FORWARD_ELEMENTS`."""


# --------------------------------------------------------------------------- history indexing
def history_offset(n_obs: int, length: int) -> int:
    """Flat index of the first history of ``length`` (number of histories shorter than it)."""
    if n_obs == 1:
        return length
    return (n_obs ** length - 1) // (n_obs - 1)


def n_histories(n_obs: int, horizon: int) -> int:
    """Number of observation histories of length 0 .. horizon-1 (the nodes of a policy tree)."""
    return history_offset(n_obs, horizon)


# Nodes of one agent's policy tree (observation histories of length 0..h-1) the solvers agree
# to allocate and policy files may describe: 10^7 int64 entries are 80 MB per agent.
MAX_TREE_NODES = 10_000_000


def tree_too_large(n_obs: int, horizon: int, max_nodes: int = MAX_TREE_NODES) -> bool:
    """Whether n_histories(n_obs, horizon) > max_nodes, without computing n_obs ** (h - 1)
    when it is huge (h nodes when n_obs = 1, else at least n_obs^(h-1): logarithms first)."""
    if n_obs == 1:
        return horizon > max_nodes
    if (horizon - 1) * math.log(n_obs) > math.log(max_nodes) + 1:
        return True
    return n_histories(n_obs, horizon) > max_nodes


def history_index(observations: Sequence[int], n_obs: int) -> int:
    """Flat index of an observation history (first observation most significant)."""
    idx = 0
    for o in observations:
        idx = idx * n_obs + int(o)
    return history_offset(n_obs, len(observations)) + idx


def history_of_index(flat: int, n_obs: int) -> tuple[int, ...]:
    """Inverse of :func:`history_index`."""
    length = 0
    while history_offset(n_obs, length + 1) <= flat:
        length += 1
    rem = flat - history_offset(n_obs, length)
    out = []
    for _ in range(length):
        out.append(rem % n_obs)
        rem //= n_obs
    return tuple(reversed(out))


def joint_strides(sizes: Sequence[int]) -> np.ndarray:
    """Multiplier of each component in a mixed-radix joint index (agent 0 most significant)."""
    strides = np.ones(len(sizes), dtype=np.int64)
    for i in range(len(sizes) - 2, -1, -1):
        strides[i] = strides[i + 1] * sizes[i + 1]
    return strides


def joint_component_table(sizes: Sequence[int]) -> np.ndarray:
    """(n_joint, n_agents) table of the components of every joint index."""
    n = int(np.prod(sizes))
    idx = np.arange(n, dtype=np.int64)
    strides = joint_strides(sizes)
    return (idx[:, None] // strides[None, :]) % np.asarray(sizes, dtype=np.int64)[None, :]


# --------------------------------------------------------------------------- policies
@dataclass(frozen=True, eq=False)
class TreePolicy:
    """Finite-horizon joint policy: ``actions[i][history_index]`` = action of agent ``i``."""

    horizon: int
    actions: tuple[np.ndarray, ...]

    kind = "tree"

    def check(self, model: DecPOMDP) -> "TreePolicy":
        if len(self.actions) != model.n_agents:
            raise ModelError(f"policy has {len(self.actions)} agents, model {model.n_agents}",
                             source=model.name, field="agents")
        for i, arr in enumerate(self.actions):
            need = n_histories(model.observation_sizes[i], self.horizon)
            if arr.shape != (need,):
                raise ModelError(f"agent {i}: policy tree has {arr.shape} entries, expected {need}",
                                 source=model.name, field=f"agents[{i}]")
            if arr.size and (arr.min() < 0 or arr.max() >= model.action_sizes[i]):
                raise ModelError(f"agent {i}: action index out of range", source=model.name,
                                 field=f"agents[{i}]")
        return self


@dataclass(frozen=True, eq=False)
class StationaryPolicy:
    """Memoryless joint policy: ``maps[i][o]`` = action of agent ``i`` after observing ``o``.

    ``initial[i]`` is agent ``i``'s first action (no observation yet); ``None`` means "apply the
    map to a prior observation drawn from O(.|s_0)" (action-independent O only).
    """

    maps: tuple[np.ndarray, ...]
    initial: tuple[int, ...] | None

    kind = "stationary"
    horizon = None

    def check(self, model: DecPOMDP) -> "StationaryPolicy":
        if len(self.maps) != model.n_agents:
            raise ModelError(f"policy has {len(self.maps)} agents, model {model.n_agents}",
                             source=model.name, field="agents")
        for i, arr in enumerate(self.maps):
            if arr.shape != (model.observation_sizes[i],):
                raise ModelError(f"agent {i}: stationary map has {arr.shape} entries, expected "
                                 f"{model.observation_sizes[i]}", source=model.name,
                                 field=f"agents[{i}]")
            if arr.min() < 0 or arr.max() >= model.action_sizes[i]:
                raise ModelError(f"agent {i}: action index out of range", source=model.name,
                                 field=f"agents[{i}]")
        if self.initial is not None:
            if len(self.initial) != model.n_agents or any(
                    not 0 <= a < n for a, n in zip(self.initial, model.action_sizes)):
                raise ModelError("initial actions do not match the model", source=model.name,
                                 field="initial")
        return self


@dataclass(frozen=True)
class Evaluation:
    value: float                 # sum_t gamma^t E[R_t]
    value_undiscounted: float    # sum_t E[R_t]  (inf-horizon: None)
    discount: float
    horizon: int | None
    stage_rewards: tuple[float, ...] = ()   # E[R_t], finite horizons only


def _discount(model: DecPOMDP, discount: float | None) -> float:
    g = model.discount if discount is None else float(discount)
    if not 0.0 <= g <= 1.0:
        raise ModelError(f"discount {g} outside [0, 1]", source=model.name, field="discount")
    return g


def _gather(tensor: np.ndarray, ja: np.ndarray) -> np.ndarray:
    """tensor[ja] for (JA|1, ...) tensors; an action-independent tensor is broadcast."""
    if tensor.shape[0] == 1:
        return np.broadcast_to(tensor[0], (len(ja),) + tensor.shape[1:])
    return tensor[ja]


def reward_columns(model: DecPOMDP, ja: np.ndarray) -> np.ndarray:
    """(S, len(ja)) reward columns R(., ja)."""
    if model.reward.shape[1] == 1:
        return np.broadcast_to(model.reward[:, :1], (model.n_states, len(ja)))
    return model.reward[:, ja]


# --------------------------------------------------------------------------- tree evaluation
def forward_stages(model: DecPOMDP, policy: TreePolicy,
                   max_elements: int = MAX_FORWARD_ELEMENTS):
    """Yield ``(t, alpha, ind, ja)`` for t = 0..h-1: ``alpha[k, s]`` = P(s_t = s, joint
    observation history k), ``ind[i][k]`` = agent i's history index within length t, ``ja[k]``
    the joint action taken. Histories with zero probability are dropped as they appear, so the
    work follows the reachable part of the tree only."""
    n = model.n_agents
    osz, astr = model.observation_sizes, joint_strides(model.action_sizes)
    comps = joint_component_table(osz)                     # (JO, n)
    alpha = model.initial_belief[None, :].astype(float)
    ind = [np.zeros(1, dtype=np.int64) for _ in range(n)]
    for t in range(policy.horizon):
        ja = np.zeros(len(alpha), dtype=np.int64)
        for i in range(n):
            ja += policy.actions[i][history_offset(osz[i], t) + ind[i]] * astr[i]
        yield t, alpha, ind, ja
        if t == policy.horizon - 1:
            return
        # in chunks of histories, dropping the unreachable ones per chunk: the peak is the
        # reachable histories of the next stage, not K x S x JO at once
        S, JO = model.n_states, model.n_joint_observations
        step = max(1, FORWARD_CHUNK_ELEMENTS // (S * JO))
        parts, parts_ind, kept = [], [[] for _ in range(n)], 0
        for lo in range(0, len(alpha), step):
            sl = slice(lo, lo + step)
            nxt = np.einsum("ks,ksz->kz", alpha[sl], _gather(model.transition, ja[sl]))
            joint = nxt[:, :, None] * _gather(model.observation, ja[sl])   # (k, S', JO)
            part = joint.transpose(0, 2, 1).reshape(-1, S)
            keep = part.sum(axis=1) > 0.0
            part = part[keep]
            kept += len(part)
            if kept * (S + n) > max_elements:
                raise EvaluationLimitError(
                    f"evaluating the policy at stage {t + 1} needs more than {max_elements:,} "
                    f"numbers (the limit): more than {kept:,} reachable joint observation "
                    f"histories; horizon {policy.horizon} is too long for exact evaluation on "
                    f"{model.name}", field="horizon")
            parts.append(part)
            for i in range(n):
                parts_ind[i].append((ind[i][sl][:, None] * osz[i]
                                     + comps[None, :, i]).reshape(-1)[keep])
        alpha = np.concatenate(parts) if len(parts) > 1 else parts[0]
        ind = [np.concatenate(p) if len(p) > 1 else p[0] for p in parts_ind]


def evaluate_tree(model: DecPOMDP, policy: TreePolicy, discount: float | None = None) -> Evaluation:
    """Exact value by a forward pass over joint observation histories (:func:`forward_stages`)."""
    policy.check(model)
    g = _discount(model, discount)
    stage = [float(np.einsum("ks,sk->", alpha, reward_columns(model, ja)))
             for _, alpha, _, ja in forward_stages(model, policy)]
    value = float(sum(r * g ** t for t, r in enumerate(stage)))
    return Evaluation(value, float(sum(stage)), g, policy.horizon, tuple(stage))


# --------------------------------------------------------------------------- stationary evaluation
def _stationary_joint_actions(model: DecPOMDP, policy: StationaryPolicy) -> np.ndarray:
    """Joint action taken after each joint observation."""
    comps = joint_component_table(model.observation_sizes)
    astr = joint_strides(model.action_sizes)
    ja = np.zeros(model.n_joint_observations, dtype=np.int64)
    for i in range(model.n_agents):
        ja += policy.maps[i][comps[:, i]] * astr[i]
    return ja


def _initial_joint_action(model: DecPOMDP, policy: StationaryPolicy) -> int | None:
    if policy.initial is None:
        return None
    return int(np.dot(policy.initial, joint_strides(model.action_sizes)))


def evaluate_stationary(model: DecPOMDP, policy: StationaryPolicy, discount: float | None = None,
                        horizon: int | None = None) -> Evaluation:
    """Exact value of a stationary policy.

    ``horizon=None``: infinite discounted horizon (needs gamma < 1), solved as a linear system
    over (state, joint last observation), reduced to the distinct joint actions the policy
    uses; with an action-independent O it reduces further to an |S| x |S| system.
    ``horizon=h``: the first ``h`` decisions, by a forward pass (discounted and plain sums).
    """
    policy.check(model)
    g = _discount(model, discount)
    ja_of_jo = _stationary_joint_actions(model, policy)
    a0 = _initial_joint_action(model, policy)
    if a0 is None and model.observation.shape[0] != 1:
        raise ModelError("a stationary policy without initial actions needs an action-independent "
                         "observation model (the prior observation would be undefined)",
                         source=model.name, field="initial")
    if horizon is not None:
        return _stationary_finite(model, ja_of_jo, a0, g, int(horizon))
    if g >= 1.0:
        raise ModelError("the infinite-horizon value needs a discount < 1", source=model.name,
                         field="discount")
    S = model.n_states
    used, inv = np.unique(ja_of_jo, return_inverse=True)
    if model.observation.shape[0] == 1:
        # Y(s) = value on entering s, before its observation is drawn:
        # Y = r + g M Y with r(s) = sum_jo O(jo|s) R(s, ja(jo)), M(s,s') = sum_jo O(jo|s) T(s'|s, ja(jo)).
        O = model.observation[0]                                     # (S, JO)
        w = np.zeros((S, len(used)))
        np.add.at(w.T, inv, O.T)                                     # w[s,k] = P(ja = used[k] | s)
        Ru = reward_columns(model, used)                             # (S, K)
        Tu = _gather(model.transition, used)                         # (K, S, S)
        r = (w * Ru).sum(axis=1)
        M = np.einsum("sk,ksz->sz", w, Tu)
        Y = np.linalg.solve(np.eye(S) - g * M, r)
        if a0 is None:
            value = float(model.initial_belief @ Y)
        else:
            q0 = reward_columns(model, np.array([a0]))[:, 0] + g * (model.T(a0) @ Y)
            value = float(model.initial_belief @ q0)
        return Evaluation(value, None, g, None)
    # General O: W(s, k) = R(s, u_k) + g sum_s' T(s'|s,u_k) sum_k' P(ja(jo') = u_k' | u_k, s') W(s', k').
    cand = np.unique(np.append(used, a0))
    K = len(cand)
    pos = {int(u): k for k, u in enumerate(cand)}
    inv2 = np.array([pos[int(u)] for u in ja_of_jo])
    Tu = _gather(model.transition, cand)                             # (K, S, S)
    Ou = _gather(model.observation, cand)                            # (K, S, JO)
    P = np.zeros((K, S, K))                                          # P[k, s', k']
    np.add.at(P.transpose(2, 0, 1), inv2, Ou.transpose(2, 0, 1))
    A = np.einsum("ksz,kzl->kszl", Tu, P).reshape(K * S, S * K)      # rows (k,s), cols (s',k')
    # reorder unknowns to (k', s') to match the rows
    A = A.reshape(K * S, S, K).transpose(0, 2, 1).reshape(K * S, K * S)
    r = reward_columns(model, cand).T.reshape(-1)                    # (k, s)
    W = np.linalg.solve(np.eye(K * S) - g * A, r).reshape(K, S)
    value = float(model.initial_belief @ W[pos[a0]])
    return Evaluation(value, None, g, None)


def _stationary_finite(model: DecPOMDP, ja_of_jo: np.ndarray, a0: int | None, g: float,
                       h: int) -> Evaluation:
    """Forward pass over d[k, s] = P(s_t = s, joint action at t = cand[k])."""
    cand = np.unique(ja_of_jo if a0 is None else np.append(ja_of_jo, a0))
    K, S = len(cand), model.n_states
    pos = {int(u): k for k, u in enumerate(cand)}
    inv = np.array([pos[int(u)] for u in ja_of_jo])
    Tu, Ou = _gather(model.transition, cand), _gather(model.observation, cand)
    P = np.zeros((K, S, K))
    np.add.at(P.transpose(2, 0, 1), inv, Ou.transpose(2, 0, 1))
    Ru = reward_columns(model, cand)                                 # (S, K)
    d = np.zeros((K, S))
    if a0 is None:
        O = model.observation[0]
        for jo, k in enumerate(inv):
            d[k] += model.initial_belief * O[:, jo]
    else:
        d[pos[a0]] = model.initial_belief
    stage = []
    for t in range(h):
        stage.append(float((d * Ru.T).sum()))
        nxt = np.einsum("ks,ksz->kz", d, Tu)                          # (k, s')
        d = np.einsum("kz,kzl->lz", nxt, P)
    value = float(sum(r * g ** t for t, r in enumerate(stage)))
    return Evaluation(value, float(sum(stage)), g, h, tuple(stage))


def evaluate(model: DecPOMDP, policy, discount: float | None = None,
             horizon: int | None = None) -> Evaluation:
    """Dispatch on the policy kind."""
    if isinstance(policy, TreePolicy):
        return evaluate_tree(model, policy, discount)
    if isinstance(policy, StationaryPolicy):
        return evaluate_stationary(model, policy, discount, horizon)
    raise TypeError(f"not a policy: {type(policy).__name__}")
