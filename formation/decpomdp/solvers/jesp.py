"""JESP (Nair et al. 2003): alternating best responses for finite-horizon policy trees.

``best_response`` is the dynamic-programming best response of DP-JESP: with the other agents'
trees fixed, agent ``i`` faces a POMDP over the extended state (s, others' observation
histories). Its belief depends on its own past actions, so the DP runs over agent ``i``'s
action-observation histories, one numpy array per stage:
``alpha[n, s, k]`` = P(agent i's AOH node n, s_t = s, others' joint observation history k).

``jesp_exhaustive`` is the original exhaustive JESP: the best response is found by evaluating
every policy tree of the agent (tiny problems only). Both climb to a Nash equilibrium of the
joint policy (a local optimum); restarts from seeded random trees.

Shortcut, proven rather than assumed: when R depends on the state only (reward shape (S, 1)),
the action at the last stage changes neither the last reward (R(s_{h-1}) is fixed before a_{h-1}
is chosen) nor anything later (there is no later stage). So the last stage's value is
sum_s' P(s_{h-1} = s') R(s'), computed from the marginal over states without splitting by
observations, and the last-stage actions are kept as they were. At h = 2 this leaves only a_0
to optimise -- the property model-notes section 5 points out for the seed's models.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from formation.decpomdp.evaluate import (TreePolicy, evaluate_tree, history_offset, joint_component_table,
                                         joint_strides, n_histories)
from formation.decpomdp.model import DecPOMDP
from formation.decpomdp.solvers.base import (Progress, SolverInterrupted, SolverLimitError, SolverResult,
                                            Stop, check_horizon, count_text, finish,
                                            resolve_discount, stopped)

MAX_BR_ELEMENTS = 60_000_000   # doubles in one stage's alpha (~480 MB): refuse beyond this
IMPROVE_TOL = 1e-10


def random_tree_policy(model: DecPOMDP, horizon: int, rng: np.random.Generator) -> TreePolicy:
    return TreePolicy(horizon, tuple(
        rng.integers(0, model.action_sizes[i], n_histories(model.observation_sizes[i], horizon))
        for i in range(model.n_agents)))


def _gather(tensor: np.ndarray, ja: np.ndarray) -> np.ndarray:
    if tensor.shape[0] == 1:
        return np.broadcast_to(tensor[0], ja.shape + tensor.shape[1:])
    return tensor[ja]


def best_response(model: DecPOMDP, policy: TreePolicy, agent: int, discount: float,
                  max_elements: int = MAX_BR_ELEMENTS) -> tuple[np.ndarray, float]:
    """Exact best response of ``agent`` to the others' trees: (new tree array, joint value)."""
    h, n, i = policy.horizon, model.n_agents, agent
    osz, asz = model.observation_sizes, model.action_sizes
    Ai, Oi, S = asz[i], osz[i], model.n_states
    others = [j for j in range(n) if j != i]
    astr, ostr = joint_strides(asz), joint_strides(osz)
    oth_sizes = [osz[j] for j in others]
    O_oth = int(np.prod(oth_sizes)) if others else 1
    oth_comps = joint_component_table(oth_sizes) if others else np.zeros((1, 0), dtype=np.int64)
    jo_map = (np.arange(Oi)[:, None] * ostr[i]
              + sum(oth_comps[:, k] * ostr[j] for k, j in enumerate(others))[None, :]
              if others else np.arange(Oi)[:, None] * ostr[i])                     # (Oi, O_oth)
    state_only = model.reward.shape[1] == 1
    a_idx = np.arange(Ai, dtype=np.int64)

    alpha = model.initial_belief[None, :, None].astype(float)       # (N=1, S, H=1)
    ind = [np.zeros(1, dtype=np.int64) for _ in others]              # others' history index within length t
    rewards: list[np.ndarray] = []
    final = None
    for t in range(h):
        rest = np.zeros(len(ind[0]) if others else 1, dtype=np.int64)
        for k, j in enumerate(others):
            rest += policy.actions[j][history_offset(osz[j], t) + ind[k]] * astr[j]
        ja = a_idx[:, None] * astr[i] + rest[None, :]                # (Ai, H)
        if state_only:
            r = np.einsum("nsh,s->n", alpha, model.reward[:, 0])[:, None].repeat(Ai, axis=1)
        else:
            r = np.einsum("nsh,sah->na", alpha, model.reward[:, ja])
        rewards.append(r * discount ** t)
        if t == h - 1:
            break
        Tg = _gather(model.transition, ja)                           # (Ai, H, S, S')
        if state_only and t == h - 2:
            G = np.einsum("nsh,ahsz->naz", alpha, Tg)
            final = (G @ model.reward[:, 0]) * discount ** (h - 1)  # (N, Ai)
            break
        N, H = alpha.shape[0], alpha.shape[2]
        size = N * Ai * Oi * S * H * O_oth
        if size > max_elements:
            raise SolverLimitError(f"best response at stage {t + 1} needs {size:,} doubles "
                                   f"(limit {max_elements:,}): horizon {h} is too long for DP-JESP "
                                   f"on {model.name}", field="horizon")
        G = np.einsum("nsh,ahsz->nahz", alpha, Tg)                   # (N, Ai, H, S')
        if model.observation.shape[0] == 1:
            Og = model.observation[0][:, jo_map]                     # (S', Oi, O_oth)
            alpha = np.einsum("nahz,zpq->napzhq", G, Og)
        else:
            Og = model.observation[ja][..., jo_map]                  # (Ai, H, S', Oi, O_oth)
            alpha = np.einsum("nahz,ahzpq->napzhq", G, Og)
        alpha = alpha.reshape(N * Ai * Oi, S, H * O_oth)
        ind = [(ind[k][:, None] * osz[j] + oth_comps[None, :, k]).reshape(-1)
               for k, j in enumerate(others)]

    # backward pass over the stored stages
    best: list[np.ndarray] = [None] * len(rewards)
    val = None
    for t in range(len(rewards) - 1, -1, -1):
        q = rewards[t]
        if final is not None and t == len(rewards) - 1:
            q = q + final
        elif val is not None:
            q = q + val.reshape(q.shape[0], Ai, Oi).sum(axis=2)
        best[t] = q.argmax(axis=1)
        val = q.max(axis=1)

    # read the tree off the DP: follow the chosen actions from the root
    new = policy.actions[i].copy()
    node = np.zeros(1, dtype=np.int64)
    for t in range(len(rewards)):
        act = best[t][node]
        off = history_offset(Oi, t)
        new[off:off + len(node)] = act
        node = ((node * Ai + act)[:, None] * Oi + np.arange(Oi)[None, :]).reshape(-1)
    return new, float(val[0])


class _Cut(Exception):
    """``stop`` was set halfway through a climb: the restart is dropped."""


def _climb(model: DecPOMDP, policy: TreePolicy, discount: float, respond,
           stop: Stop | None = None) -> tuple[TreePolicy, float, int]:
    """Alternate best responses until a whole round improves nothing (a Nash equilibrium).
    ``stop`` is polled before each best response (one can take seconds: hybrid N = 4, h = 3);
    :class:`_Cut` when it is set."""
    value = evaluate_tree(model, policy, discount).value
    rounds = 0
    improved = True
    while improved:
        improved = False
        rounds += 1
        for i in range(model.n_agents):
            if stopped(stop):
                raise _Cut
            new, v = respond(policy, i)
            if v > value + IMPROVE_TOL * max(1.0, abs(value)):
                acts = list(policy.actions)
                acts[i] = new
                policy, value, improved = TreePolicy(policy.horizon, tuple(acts)), v, True
    return policy, value, rounds


def _restarts(model: DecPOMDP, horizon: int, g: float, respond, name: str, restarts: int,
              seed: int, deadline: float | None, stop: Stop | None,
              progress: Progress | None) -> tuple[TreePolicy | None, list[float]]:
    """The seeded random restarts of JESP and DP-JESP: (best policy, each finished restart's
    value). ``deadline``: none starts after it, but the first always runs; ``stop`` set: none
    starts, and the one under way ends at its next best response, dropped (so the best policy
    is None when it was the first)."""
    rng = np.random.default_rng(seed)
    total = max(1, restarts)
    best, best_v, values = None, -math.inf, []
    for k in range(total):
        if values and deadline is not None and time.perf_counter() > deadline:
            break
        if stopped(stop):
            break
        if progress is not None:
            progress(f"{name}: restart {k + 1}/{total}, best "
                     + ("n/a" if best is None else f"{best_v:.6g}"))
        try:
            pol, v, _ = _climb(model, random_tree_policy(model, horizon, rng), g, respond, stop)
        except _Cut:
            break
        values.append(v)
        if v > best_v:
            best, best_v = pol, v
    if progress is not None and values:
        progress(f"{name}: {len(values)}/{total} restarts, best {best_v:.6g}")
    return best, values


def _nothing_found(name: str) -> SolverInterrupted:
    return SolverInterrupted(f"{name} was stopped before its first restart finished")


def dp_jesp(model: DecPOMDP, horizon: int, discount: float | None = None, restarts: int = 1,
            seed: int = 0, deadline: float | None = None, stop: Stop | None = None,
            progress: Progress | None = None) -> SolverResult:
    """``deadline`` (a ``time.perf_counter()`` instant): start no further restart after it
    (the first always runs); the exact solver passes its time limit's. ``stop`` (a Ctrl-C's
    :class:`~formation.signals.StopFlag`): start no further restart, and drop the one under
    way at its next best response; :class:`SolverInterrupted` if none had finished.
    ``progress`` is told of each restart."""
    started = time.perf_counter()
    g = resolve_discount(model, discount)
    horizon = check_horizon(model, horizon, "DP-JESP")
    best, values = _restarts(model, horizon, g, lambda p, i: best_response(model, p, i, g),
                             "dp-jesp", restarts, seed, deadline, stop, progress)
    if best is None:
        raise _nothing_found("DP-JESP")
    return finish(model, best, "dp-jesp", started, g, settle=True,
                  restarts=len(values), seed=seed,
                  restart_values=values)


def _exhaustive_response(model: DecPOMDP, policy: TreePolicy, agent: int, discount: float,
                         limit: int) -> tuple[np.ndarray, float]:
    nh = n_histories(model.observation_sizes[agent], policy.horizon)
    log10 = nh * math.log10(model.action_sizes[agent])
    count = model.action_sizes[agent] ** nh if log10 < 18 else None
    if count is None or count > limit:
        raise SolverLimitError(f"exhaustive JESP would evaluate {count_text(log10, count)} trees for agent {agent} "
                               f"(limit {limit:,}); use dp-jesp", field="solver")
    best, best_v = None, -math.inf
    acts = list(policy.actions)
    nh = n_histories(model.observation_sizes[agent], policy.horizon)
    for tree in itertools.product(range(model.action_sizes[agent]), repeat=nh):
        acts[agent] = np.array(tree, dtype=np.int64)
        v = evaluate_tree(model, TreePolicy(policy.horizon, tuple(acts)), discount).value
        if v > best_v:
            best, best_v = acts[agent], v
    return best, best_v


def jesp_exhaustive(model: DecPOMDP, horizon: int, discount: float | None = None, restarts: int = 1,
                    seed: int = 0, limit: int = 20_000,
                    deadline: float | None = None, stop: Stop | None = None,
                    progress: Progress | None = None) -> SolverResult:
    """``deadline``, ``stop`` and ``progress`` as for :func:`dp_jesp`."""
    started = time.perf_counter()
    g = resolve_discount(model, discount)
    horizon = check_horizon(model, horizon, "exhaustive JESP")
    best, values = _restarts(model, horizon, g,
                             lambda p, i: _exhaustive_response(model, p, i, g, limit),
                             "jesp", restarts, seed, deadline, stop, progress)
    if best is None:
        raise _nothing_found("JESP")
    return finish(model, best, "jesp", started, g, settle=True,
                  restarts=len(values), seed=seed,
                  restart_values=values)
