"""What every solver returns, and the limits that keep a solver from running away."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

from formation.decpomdp.evaluate import (MAX_TREE_NODES, StationaryPolicy, TreePolicy, evaluate,
                                         tree_too_large)
from formation.decpomdp.model import DecPOMDP
from formation.errors import EXIT_INTERRUPTED, ConfigError, FormationError


class SolverLimitError(ConfigError):
    """The requested problem is beyond what this solver can do within its stated limits."""


class Stop(Protocol):
    """What a solver's ``stop`` is: polled at the solver's checks (between restarts, between
    best responses, between search steps); :class:`formation.signals.StopFlag` is one, set by a
    Ctrl-C. Passed down, never kept anywhere global."""

    def is_set(self) -> bool: ...


Progress = Callable[[str], None]   # one line of where a solver is, for a terminal


class SolverInterrupted(FormationError):
    """``stop`` was set before the solver had any policy to return (a restart cut short is
    dropped, not half kept)."""

    exit_code = EXIT_INTERRUPTED


def stopped(stop: Stop | None) -> bool:
    return stop is not None and stop.is_set()


# MAX_TREE_NODES (evaluate.py): nodes per agent's policy tree. Checked before anything
# horizon-sized is built (or a power like O**(h-1) is even computed), so a huge --horizon is a
# one-line refusal instead of hours of big-integer arithmetic or an exhausted machine.


def check_horizon(model: DecPOMDP, horizon, solver: str,
                  max_nodes: int = MAX_TREE_NODES) -> int:
    """``horizon`` as an int >= 1 whose policy trees have at most ``max_nodes`` nodes per agent;
    :class:`SolverLimitError` (field ``horizon``) otherwise."""
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)):
        raise SolverLimitError(f"{solver} needs an integer horizon, not {horizon!r}",
                               field="horizon")
    h = int(horizon)
    if h < 1:
        raise SolverLimitError(f"horizon must be at least 1, not {h}", field="horizon")
    for i, o in enumerate(model.observation_sizes):
        if tree_too_large(o, h, max_nodes):
            raise SolverLimitError(f"horizon {h} is too long for {solver} on {model.name}: "
                                   f"agent {i}'s policy tree would have more than "
                                   f"{max_nodes:,} nodes ({o} observations)", field="horizon")
    return h


def count_text(log10: float, count: int | None) -> str:
    """A count for a message: exact with separators when small, else its order of magnitude
    (str() of an int beyond 4,300 digits raises in Python >= 3.11)."""
    if count is not None and log10 < 18:
        return f"{count:,}"
    return f"about 10^{log10:.0f}"


@dataclass
class SolverResult:
    policy: TreePolicy | StationaryPolicy
    value: float                    # discount applied (first reward undiscounted)
    value_undiscounted: float | None  # plain sum of expected rewards (MADP's JESP/brute force); None for inf horizon
    solver: str
    horizon: int | None             # None = infinite
    time_s: float
    discount: float
    extras: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {"value": self.value, "value_undiscounted": self.value_undiscounted,
                "solver": self.solver, "horizon": self.horizon, "time_s": self.time_s,
                "discount": self.discount, **{k: v for k, v in self.extras.items()}}


def finish(model: DecPOMDP, policy, solver: str, started: float, discount: float,
           settle: bool = False, **extras) -> SolverResult:
    """Re-evaluate the returned policy from scratch so every reported value is the evaluator's,
    not the solver's own bookkeeping. ``settle``: replace value-irrelevant last-stage actions
    by :func:`settle_last_stage`'s look-ahead choice (checked not to change the value)."""
    ev = evaluate(model, policy, discount)
    if settle and isinstance(policy, TreePolicy) and model.reward.shape[1] == 1:
        settled, changed = settle_last_stage(model, policy, discount)
        if changed:
            ev2 = evaluate(model, settled, discount)
            if abs(ev2.value - ev.value) > 1e-9 * max(1.0, abs(ev.value)):
                raise RuntimeError(f"last-stage settling changed the value {ev.value} -> {ev2.value}")
            policy, ev = settled, ev2
        extras["last_stage"] = "free (state-only rewards): one-step look-ahead choice"
    return SolverResult(policy, ev.value, ev.value_undiscounted, solver, policy.horizon,
                        time.perf_counter() - started, discount, dict(extras))


def resolve_discount(model: DecPOMDP, discount: float | None) -> float:
    g = model.discount if discount is None else float(discount)
    if not 0.0 <= g <= 1.0:
        raise ConfigError(f"discount {g} outside [0, 1]", field="discount")
    return g


def settle_last_stage(model: DecPOMDP, policy: TreePolicy, discount: float,
                      max_rounds: int = 20) -> tuple[TreePolicy, bool]:
    """Choose the last-stage actions of a tree when they cannot change its value.

    With state-only rewards the action at t = h-1 affects nothing inside the horizon, so any
    choice is optimal -- and a solver's arbitrary choice (action 0, a random JESP start) is what
    a controller would execute at every h-th step. This picks instead, by alternating best
    responses over the last-stage histories, actions that maximise the expected reward one step
    *past* the horizon, gamma^h E[R(s_h)]: the choice planning with h+1 decisions would make
    myopically. The h-step value is unchanged (asserted by the caller's re-evaluation).
    Returns (policy, changed). Models whose reward depends on the action are returned as is.
    """
    from formation.decpomdp.evaluate import forward_stages, history_offset, joint_strides
    if model.reward.shape[1] != 1 or not isinstance(policy, TreePolicy):
        return policy, False
    h, n = policy.horizon, model.n_agents
    *_, (t, alpha, ind, ja) = forward_stages(model, policy)
    R = model.reward[:, 0]
    astr = joint_strides(model.action_sizes)
    acts = [a.copy() for a in policy.actions]
    offs = [history_offset(model.observation_sizes[i], h - 1) for i in range(n)]
    T = model.transition

    JA, S = model.n_joint_actions, model.n_states
    if T.shape[0] == 1:
        W_all = np.broadcast_to(T[0] @ R, (JA, S))
    elif JA * S <= 20_000_000 and hasattr(T, "contract_blocks"):   # on-demand T: from the factors
        W_all = np.empty((JA, S))
        for ja_c, TV in T.contract_blocks(R):
            W_all[ja_c] = TV
    elif JA * S <= 20_000_000:   # (T_a R)(s) for every joint action, once, in chunks
        W_all = np.empty((JA, S))
        for start in range(0, JA, 65_536):
            ja_c = np.arange(start, min(JA, start + 65_536))
            W_all[ja_c] = np.einsum("asz,z->as", T[ja_c], R)
    else:
        W_all = None

    def w_rows(jas: np.ndarray) -> np.ndarray:        # (T_ja R)(s) per row
        if W_all is not None:
            return W_all[jas]
        u, inv = np.unique(jas, return_inverse=True)
        return np.einsum("usz,z->us", T[u], R)[inv.reshape(-1)]

    changed = False
    for _ in range(max_rounds):
        moved = False
        for i in range(n):
            cur = acts[i][offs[i] + ind[i]]
            ja = sum(acts[j][offs[j] + ind[j]] * astr[j] for j in range(n))
            base = ja - cur * astr[i]
            H = int(ind[i].max()) + 1
            # rows that share (others' actions, own history) differ only in alpha: add them up
            key, inv = np.unique(base * H + ind[i], return_inverse=True)
            inv = inv.reshape(-1)
            agg = np.zeros((len(key), S))
            np.add.at(agg, inv, alpha)
            kb, kh = key // H, key % H
            table = np.zeros((H, model.action_sizes[i]))
            for a in range(model.action_sizes[i]):
                np.add.at(table[:, a], kh, np.einsum("ks,ks->k", agg, w_rows(kb + a * astr[i])))
            now = table[np.arange(H), acts[i][offs[i]:offs[i] + H]]
            best = table.argmax(axis=1)
            better = table[np.arange(H), best] > now + 1e-12 * max(1.0, float(np.abs(now).max()))
            if better.any():
                seg = acts[i][offs[i]:offs[i] + H]
                seg[better] = best[better]
                moved = changed = True
        if not moved:
            break
    return TreePolicy(h, tuple(acts)), changed
