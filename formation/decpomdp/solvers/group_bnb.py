"""Exact collaborative Bayesian games by branch and bound over *type groups*, with propagation.

A CBG here is a payoff table ``U[k, ja]`` over rows k (joint types ``types[k]``, one type per
agent) and joint actions; a decision rule gives every (agent, type) an action and is worth
sum_k U[k, (rule_i(types[k, i]))_i]. The seed's hybrid model at h = 3 asks for one with 8 types x
27 actions for each of 3 agents (27^24 joint rules). Three observations make it tractable:

1. **Duplicate actions.** Agent actions whose payoff slices coincide (the hybrid's alpha_d = -1
   and +1 share T_d, so do agent 2's alpha_w = -1 and +1, and the Hadamard product commutes)
   are one action: the game is solved over the distinct ones (27 -> 18 / 9 / 18) and the rule
   mapped back. Exact up to the merge tolerance (payoffs equal to 1e-12 relative).
2. **Branch on type groups, not single entries.** Group g is the type index g of *every* agent:
   its "column" c_g is the joint action (rule_0(g), ..., rule_{n-1}(g)). In the hybrid model the
   types are the observed states, and a row's mass sits mostly on the state all (or most) agents
   observe, so the rows (g, g, g), (g, g, x), ... are decided mostly by one column. Each row is
   *owned* by the undecided group holding most of its agents; the bound is
       sum(decided rows) + sum_g max_{c in cand_g} F_g(c),
       F_g(c) = sum_{rows owned by g} max over the row's other undecided entries of U,
   valid because every row is counted once and each max runs over a superset of what a rule in
   this subtree can do. Unlike a per-row max, the rows a group owns must agree on its column.
3. **Candidate propagation.** With slack = bound - incumbent, a column c of group g can only be
   part of a better rule if F_g(c) > max F_g - slack; the others are dropped, which shrinks the
   action sets the other groups' maxima run over, so the bound is recomputed until nothing
   changes. Branching then takes the group with the fewest candidates, best F first.

Agents with fewer types than the largest count simply have no entry in the higher groups
(their column component is pinned to action 0 and ignored). The search is exact: it returns the
best rule worth more than ``threshold`` (ties within 1e-9 relative), or None when no rule is;
``node_limit`` turns a search that runs away into SolverLimitError instead of a guess, and
``should_stop`` (polled at every node, ~10 ms of work each in the hybrid model) abandons it with
:class:`GameStopped`, which carries the best rule found so far: a game can take minutes up to
its node cap, longer than a Ctrl-C or a time limit should wait.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np

from formation.decpomdp.solvers.base import SolverLimitError

GROUP_TABLE_LIMIT = 30_000_000   # doubles in K x (distinct joint actions): the per-node work array
MERGE_RTOL = 1e-12               # payoff slices equal to this (relative to max |U|) are one action


class GroupTableTooLarge(SolverLimitError):
    """The game is too big for this search's work table (the caller may try another method)."""


class GameStopped(Exception):
    """A branch and bound abandoned because its ``should_stop`` said so.

    ``best`` is ``(value, rules)`` of the best decision rule found worth more than the
    threshold (exact value, original action indices), or None; ``nodes`` the nodes searched."""

    def __init__(self, best, nodes: int) -> None:
        super().__init__(f"branch and bound stopped after {nodes:,} nodes")
        self.best, self.nodes = best, nodes


def distinct_actions(U4: np.ndarray, rtol: float = MERGE_RTOL):
    """Per agent, one representative of each class of actions with equal payoff slices, and
    each action's class (position of its representative).

    Candidates are found by a random projection and confirmed by the full slice comparison, so
    two actions are merged only when every payoff agrees to ``rtol`` x max |U|."""
    n = U4.ndim - 1
    scale = max(1.0, float(np.abs(U4).max(initial=0.0)))
    rng = np.random.default_rng(12345)
    keeps, classes = [], []
    for i in range(n):
        X = np.moveaxis(U4, 1 + i, 0).reshape(U4.shape[1 + i], -1)
        proj = X @ rng.standard_normal(X.shape[1])
        reps: list[int] = []
        cls = np.empty(len(X), dtype=np.int64)
        for a in range(len(X)):
            for c, r in enumerate(reps):
                if abs(proj[a] - proj[r]) <= 1e-6 * scale * math.sqrt(X.shape[1]) and \
                        np.abs(X[a] - X[r]).max() <= rtol * scale:
                    cls[a] = c
                    break
            else:
                cls[a] = len(reps)
                reps.append(a)
        keeps.append(np.array(reps, dtype=np.int64))
        classes.append(cls)
    return keeps, classes


class GroupBnB:
    """Branch and bound over type groups for one CBG (see the module docstring)."""

    def __init__(self, U: np.ndarray, types: np.ndarray, n_types, action_sizes,
                 node_limit: int, should_stop: Callable[[], bool] | None = None):
        K, n = types.shape
        self.n, self.K = n, K
        self.types = types
        self.n_types = list(n_types)
        full = U.reshape((K,) + tuple(action_sizes))
        self.keeps, self.classes = distinct_actions(full)
        self.asz = tuple(len(k) for k in self.keeps)
        JA = math.prod(self.asz)
        if K * JA > GROUP_TABLE_LIMIT:
            raise GroupTableTooLarge(f"a Bayesian game with {K} joint types and {JA:,} distinct joint "
                                   f"actions exceeds the group branch and bound's "
                                   f"{GROUP_TABLE_LIMIT:,}-double table", field="horizon")
        self.U4 = full[np.ix_(np.arange(K), *self.keeps)]
        self.T = max(self.n_types)
        self.inrow = [types == g for g in range(self.T)]          # (K, n): agents of group g per row
        self.cols = np.array(list(itertools.product(*[range(a) for a in self.asz])),
                             dtype=np.int64).reshape(JA, n)
        self.node_limit = node_limit
        self.should_stop = should_stop
        self.nodes = 0
        self.best_v = -math.inf
        self.best_cols: list[int] | None = None

    # ------------------------------------------------------------------ bound
    def initial_candidates(self) -> list[np.ndarray]:
        """Every column, except that an (agent, type) no row uses is pinned to action 0."""
        cand = []
        for g in range(self.T):
            ok = np.ones(len(self.cols), dtype=bool)
            for i in range(self.n):
                if not self.inrow[g][:, i].any():
                    ok &= self.cols[:, i] == 0
            cand.append(np.nonzero(ok)[0])
        return cand

    def bound(self, cand: list[np.ndarray]) -> tuple[float, dict[int, np.ndarray]]:
        n, K, T = self.n, self.K, self.T
        Up = self.U4.copy()
        for i in range(n):   # -inf where (agent i, its type in the row) cannot take the action
            P = np.full((T, self.asz[i]), -np.inf)
            for g in range(T):
                P[g, np.unique(self.cols[cand[g], i])] = 0.0
            shape = [K] + [1] * n
            shape[1 + i] = self.asz[i]
            Up += P[self.types[:, i]].reshape(shape)
        open_ = [g for g in range(T) if len(cand[g]) > 1]
        count = np.zeros((K, T), dtype=np.int64)
        for g in open_:
            count[:, g] = self.inrow[g].sum(axis=1)
        owner = np.where(count.max(axis=1) > 0, count.argmax(axis=1), -1)
        decided = owner < 0
        total = float(Up[decided].reshape(int(decided.sum()), -1).max(axis=1).sum()) if decided.any() else 0.0
        F: dict[int, np.ndarray] = {}
        for g in open_:
            rows = np.nonzero(owner == g)[0]
            vec = np.zeros(self.asz)
            pats, inv = np.unique(self.inrow[g][rows], axis=0, return_inverse=True)
            inv = inv.reshape(-1)
            for p, pat in enumerate(pats):
                free = tuple(1 + i for i in range(n) if not pat[i])
                X = Up[rows[inv == p]]
                X = (X.max(axis=free) if free else X).sum(axis=0)
                vec = vec + X.reshape([self.asz[i] if pat[i] else 1 for i in range(n)])
            F[g] = vec.reshape(-1)[cand[g]]
        total += sum(float(F[g].max()) for g in open_)
        return total, F

    # ------------------------------------------------------------------ search
    def tol(self) -> float:
        return 1e-9 * max(1.0, abs(self.best_v)) if math.isfinite(self.best_v) else 0.0

    def search(self, cand: list[np.ndarray]) -> None:
        if self.should_stop is not None and self.should_stop():
            raise GameStopped(None, self.nodes)   # group_bnb_best adds the best rule so far
        self.nodes += 1
        if self.nodes > self.node_limit:
            raise SolverLimitError(f"group branch and bound on a Bayesian game with types "
                                   f"{self.n_types} and distinct actions {list(self.asz)} exceeded "
                                   f"{self.node_limit:,} nodes", field="horizon")
        while True:   # propagate: drop columns that cannot beat the incumbent, re-bound
            b, F = self.bound(cand)
            if not b > self.best_v + self.tol():
                return
            slack = b - self.best_v
            changed = False
            cand = list(cand)
            for g, f in F.items():
                keep = f > f.max() - slack + self.tol()
                if not keep.all():
                    cand[g], F[g], changed = cand[g][keep], f[keep], True
            if not changed:
                break
        open_ = [g for g in F if len(cand[g]) > 1]
        if not open_:   # every group decided: b is the rule's exact value
            self.best_v, self.best_cols = b, [int(c[0]) for c in cand]
            return
        g = min(open_, key=lambda h: (len(cand[h]), h))
        for j in np.argsort(-F[g], kind="stable"):
            child = list(cand)
            child[g] = cand[g][j:j + 1]
            self.search(child)

    def rules(self) -> list[np.ndarray]:
        """Decision rules (original action indices) of the best columns found."""
        out = []
        for i in range(self.n):
            r = np.zeros(self.n_types[i], dtype=np.int64)
            for t in range(self.n_types[i]):
                r[t] = self.keeps[i][self.cols[self.best_cols[t], i]]
            out.append(r)
        return out

    def column_of(self, rules) -> list[int]:
        """Column indices (reduced actions) of given decision rules (for a starting incumbent)."""
        strides = [math.prod(self.asz[i + 1:]) for i in range(self.n)]
        out = []
        for g in range(self.T):
            idx = 0
            for i in range(self.n):
                c = int(self.classes[i][int(rules[i][g])]) if g < self.n_types[i] else 0
                idx += c * strides[i]
            out.append(idx)
        return out


def group_bnb_best(U: np.ndarray, types: np.ndarray, n_types, action_sizes, threshold: float,
                   node_limit: int, start_rules=None,
                   should_stop: Callable[[], bool] | None = None):
    """The best decision rule of the CBG if it is worth more than ``threshold``, else None.

    ``start_rules`` (optional, e.g. from alternating best responses) with its value seeds the
    incumbent: only the best joint rule is wanted, so a good start prunes from the first node.
    Returns (value, rules, nodes) or (None, None, nodes); raises :class:`GameStopped` when
    ``should_stop`` returns true at a node."""
    bb = GroupBnB(U, types, n_types, action_sizes, node_limit, should_stop)
    bb.best_v = threshold
    if start_rules is not None:
        v, rules = start_rules
        if v > threshold:
            bb.best_v, bb.best_cols = v, bb.column_of(rules)
    try:
        bb.search(bb.initial_candidates())
    except GameStopped:
        best = None if bb.best_cols is None else (bb.best_v, bb.rules())
        raise GameStopped(best, bb.nodes) from None
    if bb.best_cols is None:
        return None, None, bb.nodes
    return bb.best_v, bb.rules(), bb.nodes
