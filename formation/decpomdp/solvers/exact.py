"""Exact finite-horizon planning: GMAA* with lossless clustering, as depth-first branch and bound.

The search follows Oliehoek et al. (2013), "Incremental clustering and expansion for faster
optimal planning in Dec-POMDPs" (GMAA*-ICE), with two simplifications that keep it short and
still exact:

- Nodes are partial joint policies phi^t (decision rules for stages 0..t-1). Expanding a node
  builds the collaborative Bayesian game (CBG) of stage t: types are agents' observation
  histories, *losslessly clustered* (two histories of agent i are merged when they induce the
  same distribution over (state, other agents' types) -- Oliehoek et al. 2009), joint types
  carry P(s, joint type), and payoffs are an admissible heuristic Q^(b, ja) (Q_BG, else
  Q_POMDP, else Q_MDP -- each an upper bound on the optimal decentralised continuation).
- Search is depth first over children sorted by heuristic value, pruning every child whose
  upper bound does not beat the incumbent. The incumbent starts from DP-JESP with restarts,
  so pruning bites from the first node. At the last stage only the best CBG solution is
  needed (ICE's key saving): it is solved exactly, and its value is the node's exact value.

CBGs are solved by enumerating the decision rules of agents 0..n-2 over their (clustered)
types in numpy batches and best-responding the last agent type by type, which is exact. A
CBG whose payoff does not depend on the action (state-only rewards at the last stage: the
last action cannot change the value) is solved by any decision rule -- detected numerically
from the payoff table, not assumed. Where the enumeration would exceed ``max_combos``, a
last-stage game goes to the type-group branch and bound of :mod:`.group_bnb` (exact; capped at
``bnb_nodes``), and expanding a node whose children all had to be listed raises
SolverLimitError rather than guessing.

Siblings whose decision rules lead to the same next stage (same joint types, joint-type
distributions equal within a bound on the value they can change, same stage reward) have the
same subtree optimum; only the first is searched.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from formation.decpomdp.evaluate import (TreePolicy, history_offset, joint_component_table,
                                         joint_strides, n_histories)
from formation.decpomdp.model import DecPOMDP
from formation.decpomdp.solvers.base import (Progress, SolverInterrupted, SolverLimitError,
                                            SolverResult, Stop, check_horizon, finish,
                                            resolve_discount, stopped)
from formation.decpomdp.solvers.group_bnb import GameStopped, GroupTableTooLarge, group_bnb_best
from formation.decpomdp.solvers.jesp import dp_jesp

MAX_COMBOS = 2_000_000       # decision rules of agents 0..n-2 enumerated per CBG
BATCH_ELEMENTS = 4_000_000   # doubles per numpy batch while enumerating
# Children (decision rules above the incumbent) one search node keeps, ~100 bytes each. The
# benchmarks need up to 1,048,576 (boxPushingUAI07 h = 4: 98.5936 in ~40 s, ~0.8 GB);
# Grid3x3corners h = 4 listed them without bound and passed 9 GB.
MAX_CHILDREN = 2_000_000
CLUSTER_DECIMALS = 10        # conditional distributions equal to 1e-10 are merged
PAYOFF_LIMIT = 60_000_000    # doubles in one CBG payoff table (~480 MB)
QMDP_CHUNK = 65_536          # joint actions per chunk when a heuristic sweeps all of them


@dataclass
class _Stage:
    alpha: np.ndarray          # (K, S): P(joint type row, s)
    types: np.ndarray          # (K, n): type id of each agent in each row
    n_types: list[int]
    hist_type: list[np.ndarray]  # per agent: type id of each observation history of length t (-1: unreachable)


# --------------------------------------------------------------------------- CBG solving
def _decode(combos: np.ndarray, radices: list[int]) -> np.ndarray:
    """Mixed-radix digits (most significant first) of each combo: (B, len(radices))."""
    out = np.empty((len(combos), len(radices)), dtype=np.int64)
    rem = combos.copy()
    for d in range(len(radices) - 1, -1, -1):
        out[:, d] = rem % radices[d]
        rem //= radices[d]
    return out


def _out_of_time(deadline: float | None, stop: Stop | None) -> bool:
    return deadline is not None and time.perf_counter() > deadline or stopped(stop)


class _OutOfTime(Exception):
    """The search's deadline passed, or its stop was set, inside a Bayesian game (one can
    enumerate for ~15 s)."""


class _CBG:
    """payoff[row, ja] with row -> joint type; decision rule = action per (agent, type)."""

    def __init__(self, payoff, types, n_types, action_sizes, max_combos=MAX_COMBOS,
                 deadline: float | None = None, stop: Stop | None = None):
        self.U = payoff
        self.deadline = deadline
        self.stop = stop
        self.types = types
        self.n_types = list(n_types)
        self.asz = list(action_sizes)
        self.n = len(self.asz)
        self.L = self.n - 1
        self.first_digits = [self.asz[j] for j in range(self.L) for _ in range(self.n_types[j])]
        self.n_combos = math.prod(self.first_digits) if self.first_digits else 1
        self.max_combos = max_combos
        AL = self.asz[self.L]
        self.U3 = payoff.reshape(len(payoff), -1, AL)            # (K, JA / A_L, A_L)
        fstr = joint_strides(self.asz[:self.L]) if self.L else np.zeros(0, dtype=np.int64)
        self.fstr = fstr
        self.onehot = np.zeros((len(payoff), self.n_types[self.L]))
        self.onehot[np.arange(len(payoff)), types[:, self.L]] = 1.0
        self.type_offsets = np.concatenate([[0], np.cumsum(self.n_types[:self.L])]).astype(int)

    def _first_rules(self, combos):
        digits = _decode(combos, self.first_digits) if self.first_digits else np.zeros((len(combos), 0), int)
        return [digits[:, self.type_offsets[j]:self.type_offsets[j + 1]] for j in range(self.L)]

    def _last_table(self, combos):
        """c[b, type_L, a_L]: payoff of each last-agent choice given first agents' rules b."""
        rules = self._first_rules(combos)
        f = np.zeros((len(combos), len(self.U)), dtype=np.int64)
        for j in range(self.L):
            f += rules[j][:, self.types[:, j]] * self.fstr[j]
        vals = self.U3[np.arange(len(self.U))[None, :], f]    # (B, K, A_L)
        return np.einsum("bka,kt->bta", vals, self.onehot)

    def _check_enumerable(self):
        if self.n_combos > self.max_combos:
            raise SolverLimitError(
                f"a Bayesian game with types {self.n_types} and actions {self.asz} needs "
                f"{self.n_combos:,} decision rules enumerated (limit {self.max_combos:,})",
                field="horizon")

    def out_of_time(self) -> bool:
        return _out_of_time(self.deadline, self.stop)

    def _batches(self):
        self._check_enumerable()
        per = max(1, BATCH_ELEMENTS // max(1, len(self.U) * self.asz[self.L]))
        for start in range(0, self.n_combos, per):
            if self.out_of_time():
                raise _OutOfTime
            yield np.arange(start, min(self.n_combos, start + per), dtype=np.int64)

    def _rules(self, combo, last):
        rules = [r[0] for r in self._first_rules(np.array([combo]))]
        return rules + [np.asarray(last, dtype=np.int64)]

    def trivial(self) -> bool:
        scale = max(1.0, float(np.abs(self.U).max(initial=0.0)))
        return bool(np.all(np.ptp(self.U, axis=1) <= 1e-12 * scale))

    def best_above(self, threshold: float, node_limit: int):
        """The best decision rule if it is worth more than ``threshold``, else None.

        Enumeration when small enough; else the type-group branch and bound
        (:mod:`.group_bnb`: duplicate actions merged, columns shared by the rows they decide,
        candidate propagation), seeded with alternating best responses; the per-entry branch and
        bound (:func:`_bnb_best`) only where the group search's work table would be too big.
        Either search past the deadline or the stop raises :class:`GameStopped` with its best
        rule so far; enumeration raises :class:`_OutOfTime`."""
        self.bnb_nodes = 0
        if self.n_combos <= self.max_combos or self.trivial():
            v, rules = self.best()
            return (v, rules) if v > threshold else None
        K = len(self.U)
        U4 = self.U.reshape((K,) + tuple(self.asz))
        start = max((_alternate(U4, self.types, self.n_types, self.asz, st)
                     for st in _starts(self.n_types, self.asz)), key=lambda vr: vr[0])
        try:
            v, rules, self.bnb_nodes = group_bnb_best(self.U, self.types, self.n_types, self.asz,
                                                      threshold, node_limit, start_rules=start,
                                                      should_stop=self.out_of_time)
        except GroupTableTooLarge:
            return _bnb_best(self.U, self.types, self.n_types, self.asz, threshold, node_limit,
                             should_stop=self.out_of_time)
        return None if v is None else (v, rules)

    def best(self) -> tuple[float, list[np.ndarray]]:
        if self.trivial():   # payoff independent of the action: every decision rule is optimal
            return float(self.U[:, 0].sum()), [np.zeros(k, dtype=np.int64) for k in self.n_types]
        best_v, best_rule = -math.inf, None
        for combos in self._batches():
            c = self._last_table(combos)
            tot = c.max(axis=2).sum(axis=1)
            b = int(tot.argmax())
            if tot[b] > best_v:
                best_v, best_rule = float(tot[b]), self._rules(int(combos[b]), c[b].argmax(axis=1))
        return best_v, best_rule

    def above(self, threshold: float, limit: int = MAX_CHILDREN) -> "_Children":
        """Every decision rule worth more than ``threshold``, best first; SolverLimitError
        when there are more than ``limit`` (each is a child the search keeps in memory)."""
        values, combos_kept, lasts, count = [], [], [], 0
        for combos in self._batches():
            c = self._last_table(combos)
            tot = c.max(axis=2).sum(axis=1)
            for b in np.nonzero(tot > threshold)[0]:
                found = _assignments_above(c[b], threshold, limit - count)
                if found is None:
                    raise _too_many_children(limit)
                v, last = found
                values.append(v)
                lasts.append(last)
                combos_kept.append(np.full(len(v), combos[b], dtype=np.int64))
                count += len(v)
        return _Children(self, values, combos_kept, lasts, self.n_types[self.L])


class _Children:
    """The children of a search node as arrays (value, first agents' combo, last agent's
    choices), best first; ``children[k]`` is ``(value, rules)``, the rules built on access.
    ~100 bytes a child instead of ~700 for a list of tuples of rule arrays."""

    def __init__(self, cbg: _CBG, values, combos, lasts, n_last: int):
        v = np.concatenate(values) if values else np.zeros(0)
        order = np.argsort(-v, kind="stable")        # ties keep the enumeration order
        self.cbg = cbg
        self.values = v[order]
        self.combos = (np.concatenate(combos) if combos else np.zeros(0, dtype=np.int64))[order]
        self.lasts = (np.concatenate(lasts) if lasts else
                      np.zeros((0, n_last), dtype=np.int64))[order]

    def __len__(self) -> int:
        return len(self.values)

    def __getitem__(self, k: int) -> tuple[float, list[np.ndarray]]:
        if not -len(self) <= k < len(self):
            raise IndexError(k)
        return float(self.values[k]), self.cbg._rules(int(self.combos[k]), self.lasts[k])

    def __iter__(self):
        for k in range(len(self)):
            yield self[k]


BNB_TABLE_LIMIT = 40_000_000   # doubles in the per-row max tables of the branch and bound
BNB_NODE_LIMIT = 200_000      # ~0.2 ms per node: gives up after ~a minute per game


def _alternate(U4, types, n_types, asz, rules):
    """Alternating best responses on a CBG from ``rules`` (a lower bound for the B&B)."""
    n, K = len(asz), len(types)
    rows = np.arange(K)
    while True:
        moved = False
        for i in range(n):
            idx = [rules[j][types[:, j]] for j in range(n)]
            idx[i] = slice(None)
            vals = U4[(rows[:, None],) + tuple(x[:, None] if not isinstance(x, slice) else
                                              np.arange(asz[i])[None, :] for x in idx)]  # (K, A_i)
            table = np.zeros((n_types[i], asz[i]))
            np.add.at(table, types[:, i], vals)
            best = table.argmax(axis=1)
            now = table[np.arange(n_types[i]), rules[i]]
            if (table[np.arange(n_types[i]), best] > now + 1e-12 * max(1.0, np.abs(now).max())).any():
                rules[i] = best
                moved = True
        if not moved:
            acts = tuple(rules[j][types[:, j]] for j in range(n))
            return float(U4[(rows,) + acts].sum()), rules


def _starts(n_types, asz, n_random=4):
    """Starting rules for alternating best responses: all-zero and a few seeded random ones."""
    rng = np.random.default_rng(0)
    starts = [[np.zeros(k, dtype=np.int64) for k in n_types]]
    starts += [[rng.integers(0, asz[j], n_types[j]) for j in range(len(asz))] for _ in range(n_random)]
    return starts


def _bnb_best(U, types, n_types, asz, threshold, node_limit=BNB_NODE_LIMIT, should_stop=None):
    """Exact CBG solution by depth-first branch and bound over (agent, type) -> action.

    Bound: for every joint type (row) the best payoff over the joint actions still consistent
    with the partial assignment, summed over rows -- read in O(1) per row from precomputed
    max-tables, one per set of still-free agents. Incumbent: alternating best responses from
    a few starts. Returns (value, rules) if the optimum beats ``threshold``, else None.
    ``should_stop`` returning true at a node raises :class:`GameStopped` with the best so far.
    """
    K, n = types.shape
    asz = list(asz)
    if K * math.prod(a + 1 for a in asz) > BNB_TABLE_LIMIT:
        raise SolverLimitError(f"branch and bound tables for a Bayesian game with {K} joint types "
                               f"and actions {asz} exceed {BNB_TABLE_LIMIT:,} doubles", field="horizon")
    U4 = U.reshape((K,) + tuple(asz))
    tables = {}
    for mask in range(1 << n):            # bit j set: agent j still free at that row
        free = tuple(1 + j for j in range(n) if mask >> j & 1)
        tab = U4.max(axis=free) if free else U4
        fixed = [j for j in range(n) if not mask >> j & 1]
        fstr = {}
        stride = 1
        for j in reversed(fixed):
            fstr[j] = stride
            stride *= asz[j]
        tables[mask] = (tab.reshape(K, -1), fstr)
    # incumbent
    best_v, best_rules = threshold, None
    for st in _starts(n_types, asz):
        v, rules = _alternate(U4, types, n_types, asz, st)
        if v > best_v:
            best_v, best_rules = v, [r.copy() for r in rules]
    # variables: (agent, type), the ones whose choice matters most first
    spread = np.ptp(U, axis=1)
    order = sorted(((i, k) for i in range(n) for k in range(n_types[i])),
                   key=lambda ik: -spread[types[:, ik[0]] == ik[1]].sum())
    rows_of = {ik: np.nonzero(types[:, ik[0]] == ik[1])[0] for ik in order}
    assign = [np.full(k, -1, dtype=np.int64) for k in n_types]
    rowmax = tables[(1 << n) - 1][0][:, 0].copy()
    nodes = 0

    def candidates(rows, i):
        acts = np.stack([assign[j][types[rows, j]] for j in range(n)], axis=1)
        acts[:, i] = 0
        masks = sum(((acts[:, j] < 0).astype(np.int64) << j) for j in range(n))
        out = np.empty((len(rows), asz[i]))
        for mask in np.unique(masks):
            sel = masks == mask
            tab, fstr = tables[int(mask)]
            base = np.zeros(int(sel.sum()), dtype=np.int64)
            for j, st_ in fstr.items():
                if j != i:
                    base += acts[sel, j] * st_
            idx = base[:, None] + np.arange(asz[i])[None, :] * fstr[i]
            out[sel] = tab[rows[sel][:, None], idx]
        return out

    def dfs(depth, total):
        nonlocal best_v, best_rules, nodes
        if should_stop is not None and should_stop():
            raise GameStopped(None if best_rules is None else (best_v, best_rules), nodes)
        nodes += 1
        if nodes > node_limit:
            raise SolverLimitError(f"branch and bound on a Bayesian game with types {n_types} and "
                                   f"actions {asz} exceeded {node_limit:,} nodes", field="horizon")
        if depth == len(order):
            if total > best_v:
                best_v, best_rules = total, [a.copy() for a in assign]
            return
        i, k = order[depth]
        rows = rows_of[(i, k)]
        new = candidates(rows, i)
        old = rowmax[rows].copy()
        bounds = total - old.sum() + new.sum(axis=0)
        tol = 1e-9 * max(1.0, abs(best_v))
        for a in np.argsort(-bounds):
            if bounds[a] <= best_v + tol:
                break
            assign[i][k] = a
            rowmax[rows] = new[:, a]
            dfs(depth + 1, float(bounds[a]))
        assign[i][k] = -1
        rowmax[rows] = old

    dfs(0, float(rowmax.sum()))
    if best_rules is None:
        return None
    return best_v, best_rules


def _assignments_above(c: np.ndarray, threshold: float, limit: int | None = None):
    """All rows-of-choices a (one per type) with sum_t c[t, a_t] > threshold (c: (T, A)), as
    (values (m,), choices (m, T)).

    Every prefix kept has a completion above the threshold (the rest at its maximum), so the
    prefixes never outnumber the answers: None as soon as there are more than ``limit``."""
    T, A = c.shape
    best_rest = np.concatenate([np.cumsum(c.max(axis=1)[::-1])[::-1], [0.0]])
    partial = np.zeros(1)
    choice = np.zeros((1, 0), dtype=np.int64)
    for t in range(T):
        cand = (partial[:, None] + c[t][None, :]).reshape(-1)
        keep = cand + best_rest[t + 1] > threshold
        choice = np.concatenate([np.repeat(choice, A, axis=0),
                                 np.tile(np.arange(A), len(partial))[:, None]], axis=1)[keep]
        partial = cand[keep]
        if limit is not None and len(partial) > limit:
            return None
    return partial, choice


def _too_many_children(limit: int) -> SolverLimitError:
    return SolverLimitError(f"a Bayesian game has more decision rules worth more than the "
                            f"incumbent than the {limit:,} children a search node may keep",
                            field="horizon")


# --------------------------------------------------------------------------- heuristics
class _Heuristic:
    """Admissible Q^_t(b, ja): Q_BG where its one-step Bayesian games are small, else Q_POMDP,
    else Q_MDP. Memoised on (stage, belief)."""

    def __init__(self, model: DecPOMDP, horizon: int, g: float, kind: str | None = None):
        self.m, self.h, self.g = model, horizon, g
        JA, JO = model.n_joint_actions, model.n_joint_observations
        bg_combos = math.prod(model.action_sizes[j] ** model.observation_sizes[j]
                              for j in range(model.n_agents - 1))
        if kind is None:
            if JA * JO * JA <= 2_000_000 and bg_combos <= 5_000:
                kind = "qbg"
            elif JA * JO * JA <= 2_000_000:
                kind = "qpomdp"
            else:
                kind = "qmdp"
        self.kind = kind
        # a view, not a copy: state-only rewards broadcast over 27^N joint actions
        self.R = model.reward if model.reward.shape[1] > 1 else \
            np.broadcast_to(model.reward, (model.n_states, JA))
        self.memo: dict[tuple[int, bytes], np.ndarray] = {}
        if kind == "qmdp":
            self.V = self._qmdp_values()
        else:   # Q_BG / Q_POMDP recurse over all joint actions; they are only chosen when JA is small
            T = model.transition
            self.T = T if isinstance(T, np.ndarray) else T[np.arange(JA)]
        if kind == "qbg":
            self.comps = joint_component_table(model.observation_sizes)
            self.bg_digits = [model.action_sizes[j] for j in range(model.n_agents - 1)
                              for _ in range(model.observation_sizes[j])]
            self.bg_rules = _decode(np.arange(bg_combos, dtype=np.int64), self.bg_digits)
            astr = joint_strides(model.action_sizes)
            AL = model.action_sizes[-1]
            f = np.zeros((bg_combos, JO), dtype=np.int64)
            off = 0
            for j in range(model.n_agents - 1):
                Oj = model.observation_sizes[j]
                f += self.bg_rules[:, off + self.comps[:, j]] * (astr[j] // AL)
                off += Oj
            self.bg_f = f                                          # (C, JO) first-agents' joint action / A_L
            OL = model.observation_sizes[-1]
            self.bg_onehot = np.zeros((JO, OL))
            self.bg_onehot[np.arange(JO), self.comps[:, -1]] = 1.0

    def _chunks(self):
        JA = self.m.n_joint_actions
        for start in range(0, JA, QMDP_CHUNK):
            yield np.arange(start, min(JA, start + QMDP_CHUNK))

    def _contract(self, V):
        """(joint actions, (T_a V)(s)) in blocks; from the factors when T is computed on demand."""
        T = self.m.transition
        if hasattr(T, "contract_blocks"):
            yield from T.contract_blocks(V)
            return
        for ja in self._chunks():
            yield ja, np.einsum("asz,z->as", self._T(ja), V)

    def _T(self, ja):
        T = self.m.transition
        return np.broadcast_to(T[0], (len(ja),) + T.shape[1:]) if T.shape[0] == 1 else T[ja]

    def _qmdp_values(self):
        """V_t(s) of the underlying MDP for t = 1..h-1 (V_h = 0), in chunks of joint actions so
        that neither Q (S x JA) nor T is ever held whole."""
        S = self.m.n_states
        V = [None] * (self.h + 1)
        V[self.h] = np.zeros(S)
        for t in range(self.h - 1, 0, -1):
            if t == self.h - 1:   # V_h = 0: the last stage is the best immediate reward, no T needed
                V[t] = np.asarray(self.R.max(axis=1), dtype=float)
                continue
            best = np.full(S, -np.inf)
            for ja, TV in self._contract(V[t + 1]):
                q = self.R[:, ja] + self.g * TV.T
                best = np.maximum(best, q.max(axis=1))
            V[t] = best
        return V

    def payoff(self, alpha: np.ndarray, t: int) -> np.ndarray:
        """(K, JA): sum_s alpha[k, s] Q^_t(b_k, ja)."""
        if t == self.h - 1:
            return alpha @ self.R
        if self.kind == "qmdp":
            out = np.empty((len(alpha), self.m.n_joint_actions))
            for ja, TV in self._contract(self.V[t + 1]):
                out[:, ja] = alpha @ self.R[:, ja] + self.g * (alpha @ TV.T)
            return out
        mass = alpha.sum(axis=1)
        return np.stack([mass[k] * self.q(alpha[k] / mass[k], t) for k in range(len(alpha))])

    def q(self, b: np.ndarray, t: int) -> np.ndarray:
        key = (t, np.round(b, 12).tobytes())
        hit = self.memo.get(key)
        if hit is not None:
            return hit
        m = self.m
        imm = b @ self.R
        if t == self.h - 1:
            self.memo[key] = imm
            return imm
        nb = np.einsum("s,asz->az", b, self.T)                     # (JA|1, S')
        P = nb[:, :, None] * m.observation                         # (JA, S', JO)
        if P.shape[0] == 1:
            P = np.broadcast_to(P, (m.n_joint_actions,) + P.shape[1:])
        if t + 1 == self.h - 1:
            M = np.einsum("azo,zb->aob", P, self.R)                # (JA, JO, JA'), weighted by P(jo)
        else:
            pj = P.sum(axis=1)
            M = np.zeros((m.n_joint_actions, m.n_joint_observations, m.n_joint_actions))
            for a, o in zip(*np.nonzero(pj > 0)):
                M[a, o] = pj[a, o] * self.q(P[a, :, o] / pj[a, o], t + 1)
        if self.kind == "qpomdp":
            fut = M.max(axis=2).sum(axis=1)
        else:
            fut = self._bg(M)
        out = imm + self.g * fut
        self.memo[key] = out
        return out

    def _bg(self, M: np.ndarray) -> np.ndarray:
        """Value of the one-step decentralised game for each ja: max_beta sum_jo M[ja, jo, beta(jo)]."""
        AL = self.m.action_sizes[-1]
        M4 = M.reshape(M.shape[0], M.shape[1], -1, AL)             # (JA, JO, JA/AL, AL)
        jo = np.arange(M.shape[1])
        vals = M4[:, jo[None, :], self.bg_f]                        # (JA, C, JO, AL)
        c = np.einsum("bcoa,ot->bcta", vals, self.bg_onehot)
        return c.max(axis=3).sum(axis=2).max(axis=1)


# --------------------------------------------------------------------------- stages
class _Search:
    def __init__(self, model: DecPOMDP, horizon: int, g: float, heuristic: str | None,
                 max_combos: int, time_limit_s: float | None, stop: Stop | None = None,
                 progress: Progress | None = None):
        self.m, self.h, self.g = model, horizon, g
        self.heur = _Heuristic(model, horizon, g, heuristic)
        self.max_combos = max_combos
        self.astr = joint_strides(model.action_sizes)
        self.comps = joint_component_table(model.observation_sizes)
        self.deadline = None if time_limit_s is None else time.perf_counter() + time_limit_s
        self.stop = stop
        self.progress = progress
        self.timed_out = False
        self.nodes = 0
        self.best_v = -math.inf
        self.best_policy: TreePolicy | None = None
        self.root_bound = math.inf
        self.bnb_nodes = BNB_NODE_LIMIT
        self.game_nodes = 0      # branch-and-bound nodes spent inside Bayesian games
        self.duplicates = 0      # children skipped as equal to a searched sibling (_same_as_searched)

    def root(self) -> _Stage:
        n = self.m.n_agents
        return _Stage(self.m.initial_belief[None, :].astype(float), np.zeros((1, n), dtype=np.int64),
                      [1] * n, [np.zeros(1, dtype=np.int64) for _ in range(n)])

    def joint_actions(self, st: _Stage, rules) -> np.ndarray:
        ja = np.zeros(len(st.alpha), dtype=np.int64)
        for i, r in enumerate(rules):
            ja += r[st.types[:, i]] * self.astr[i]
        return ja

    def advance(self, st: _Stage, rules) -> _Stage:
        m, n = self.m, self.m.n_agents
        osz = m.observation_sizes
        ja = self.joint_actions(st, rules)
        T = m.transition[ja] if m.transition.shape[0] > 1 else np.broadcast_to(m.transition[0], (len(ja),) + m.transition.shape[1:])
        nxt = np.einsum("ks,ksz->kz", st.alpha, T)
        O = m.observation[ja] if m.observation.shape[0] > 1 else np.broadcast_to(m.observation[0], (len(ja),) + m.observation.shape[1:])
        alpha = (nxt[:, :, None] * O).transpose(0, 2, 1).reshape(-1, m.n_states)
        keys = np.stack([(st.types[:, i][:, None] * osz[i] + self.comps[None, :, i]).reshape(-1)
                         for i in range(n)], axis=1)
        keep = alpha.sum(axis=1) > 0.0
        alpha, keys = alpha[keep], keys[keep]
        n_keys = [st.n_types[i] * osz[i] for i in range(n)]
        types, n_types, maps = cluster(alpha, keys, n_keys)
        # rows sharing a joint type behave identically from here on: merge them
        uniq, inv = np.unique(types, axis=0, return_inverse=True)
        merged = np.zeros((len(uniq), m.n_states))
        np.add.at(merged, inv.reshape(-1), alpha)
        hist = []
        for i in range(n):
            prev = st.hist_type[i]
            k = (prev[:, None] * osz[i] + np.arange(osz[i])[None, :]).reshape(-1)
            valid = (np.repeat(prev, osz[i]) >= 0)
            out = np.full(len(k), -1, dtype=np.int64)
            out[valid] = maps[i][k[valid]]
            hist.append(out)
        return _Stage(merged, uniq, n_types, hist)

    def stage_reward(self, st: _Stage, rules, t: int) -> float:
        ja = self.joint_actions(st, rules)
        R = self.m.reward
        cols = R[:, ja] if R.shape[1] > 1 else np.broadcast_to(R[:, :1], (R.shape[0], len(ja)))
        return float(np.einsum("ks,sk->", st.alpha, cols)) * self.g ** t

    def build_policy(self, path) -> TreePolicy:
        m = self.m
        acts = []
        for i in range(m.n_agents):
            Oi = m.observation_sizes[i]
            arr = np.zeros(n_histories(Oi, self.h), dtype=np.int64)
            for t, (st, rules) in enumerate(path):
                off = history_offset(Oi, t)
                ht = st.hist_type[i]
                arr[off:off + len(ht)] = np.where(ht >= 0, rules[i][np.maximum(ht, 0)], 0)
            acts.append(arr)
        return TreePolicy(self.h, tuple(acts))

    def out_of_time(self) -> bool:
        """The time limit has passed or the stop is set: start no further search step."""
        return _out_of_time(self.deadline, self.stop)

    def tell(self) -> None:
        if self.progress is not None:
            bound = f", bound {self.root_bound:.6g}" if math.isfinite(self.root_bound) else ""
            best = "n/a" if self.best_policy is None else f"{self.best_v:.6g}"
            self.progress(f"exact: search node {self.nodes:,}, best {best}{bound}")

    def tol(self) -> float:
        return 1e-9 * max(1.0, abs(self.best_v)) if math.isfinite(self.best_v) else 0.0

    def _same_as_searched(self, searched: dict, nxt: _Stage, r: float, t: int) -> bool:
        """Has a sibling already searched reached (nearly) the same stage with the same reward?

        Then its subtree optimum is this one's, and the incumbent already covers it. The hybrid's
        48 promising a_0 at h = 3 reach 3 such stage-1 games (alpha_d = -1 and +1 share T_d, so
        do agent 2's alpha_w = -1 and +1), equal up to the round-off of the Hadamard products'
        order. "Nearly" is made rigorous: the stages' values differ by at most
        sum |d alpha| x (stages left) x max |R| + |d r|, and a sibling is skipped only when that is
        below a thousandth of the search's tolerance. Otherwise it is recorded (bucketed by its
        joint types) for the siblings after it."""
        key = nxt.types.tobytes() + repr(nxt.alpha.shape).encode()
        rmax = float(np.abs(self.m.reward).max(initial=0.0))
        stages_left = self.h - t - 1
        for alpha, r0 in searched.get(key, []):
            gap = float(np.abs(alpha - nxt.alpha).sum()) * stages_left * rmax + abs(r - r0)
            if gap <= 1e-3 * self.tol():
                return True
        searched.setdefault(key, []).append((nxt.alpha, r))
        return False

    def dfs(self, st: _Stage, t: int, v_sofar: float, path) -> None:
        if self.nodes == 0 and stopped(self.stop):
            # stopped during the DP-JESP incumbent: the root's game would be built for nothing
            self.timed_out = True
            return
        self.nodes += 1
        self.tell()
        if t == self.h - 1 and self.m.reward.shape[1] == 1:
            # State-only rewards: the last action changes neither R(s_{h-1}) (fixed before it is
            # taken) nor anything later (there is no later stage), so every last-stage decision
            # rule is optimal. Same answer as the CBG below, without a K x JA payoff table.
            val = float(st.alpha.sum(axis=0) @ self.m.reward[:, 0]) * self.g ** t
            rules = [np.zeros(k, dtype=np.int64) for k in st.n_types]
            if v_sofar + val > self.best_v + self.tol():
                self.best_v = v_sofar + val
                self.best_policy = self.build_policy(path + [(st, rules)])
            return
        if len(st.alpha) * self.m.n_joint_actions > PAYOFF_LIMIT:
            raise SolverLimitError(f"the stage-{t} Bayesian game has {len(st.alpha):,} joint types x "
                                   f"{self.m.n_joint_actions:,} joint actions (payoff table limit "
                                   f"{PAYOFF_LIMIT:,} doubles)", field="horizon")
        U = self.heur.payoff(st.alpha, t) * self.g ** t
        cbg = _CBG(U, st.types, st.n_types, self.m.action_sizes, self.max_combos, self.deadline,
                   self.stop)
        state_only = self.m.reward.shape[1] == 1
        if t == self.h - 1 or (state_only and t == self.h - 2):
            # Last stage: the payoff is R itself. Penultimate stage with state-only rewards: the
            # heuristic is exact there (what follows is sum_s P(s_{h-1}) R(s) whatever is done,
            # and every heuristic here includes exactly that), so the best CBG solution is the
            # node's exact value and no other child needs expanding.
            try:
                res = cbg.best_above(self.best_v + self.tol() - v_sofar, self.bnb_nodes)
                self.game_nodes += cbg.bnb_nodes
            except _OutOfTime:
                self.timed_out = True
                return
            except GameStopped as exc:
                # a game cut short: the rule it had found still beats the incumbent
                self.timed_out = True
                self.game_nodes += exc.nodes
                res = exc.best
            if res is not None:
                val, rules = res
                self.best_v = v_sofar + val
                tail = [(st, rules)]
                if t == self.h - 2:
                    nxt = self.advance(st, rules)
                    tail.append((nxt, [np.zeros(k, dtype=np.int64) for k in nxt.n_types]))
                self.best_policy = self.build_policy(path + tail)
            return
        try:
            children = cbg.above(self.best_v + self.tol() - v_sofar)
        except _OutOfTime:
            self.timed_out = True
            return
        if t == 0:
            self.root_bound = max(v_sofar + children[0][0] if children else -math.inf, self.best_v)
        searched: dict[bytes, list] = {}
        for F, rules in children:
            if v_sofar + F <= self.best_v + self.tol():
                break   # sorted: nothing further can beat the incumbent
            if self.out_of_time():
                self.timed_out = True
                return
            r = self.stage_reward(st, rules, t)
            nxt = self.advance(st, rules)
            if self._same_as_searched(searched, nxt, r, t):
                self.duplicates += 1
                continue
            self.dfs(nxt, t + 1, v_sofar + r, path + [(st, rules)])


def cluster(alpha: np.ndarray, keys: np.ndarray, n_keys: list[int]):
    """Lossless clustering of individual histories, agent by agent until nothing merges.

    Two histories of agent i are merged when P(s, other agents' types | history) agree to
    CLUSTER_DECIMALS decimals. Returns (types, n_types, maps) where ``maps[i]`` sends agent i's
    pre-clustering key to its cluster id (-1 where unreachable).
    """
    n = keys.shape[1]
    types = keys.copy()
    maps = [np.arange(k, dtype=np.int64) for k in n_keys]
    for i in range(n):       # first compact ids to 0..m-1 (unreached keys -> -1)
        own, inv = np.unique(types[:, i], return_inverse=True)
        mp = np.full(n_keys[i], -1, dtype=np.int64)
        mp[own] = np.arange(len(own))
        maps[i] = mp
        types[:, i] = inv.reshape(-1)
    n_types = [int(types[:, i].max()) + 1 if len(types) else 0 for i in range(n)]
    changed = True
    while changed:
        changed = False
        for i in range(n):
            others = np.delete(types, i, axis=1)
            if others.shape[1]:
                _, oth = np.unique(others, axis=0, return_inverse=True)
                oth = oth.reshape(-1)
                n_oth = int(oth.max()) + 1
            else:
                oth, n_oth = np.zeros(len(types), dtype=np.int64), 1
            C = np.zeros((n_types[i], n_oth, alpha.shape[1]))
            np.add.at(C, (types[:, i], oth), alpha)
            C = C.reshape(n_types[i], -1)
            C /= C.sum(axis=1, keepdims=True)
            _, cl = np.unique(np.round(C, CLUSTER_DECIMALS), axis=0, return_inverse=True)
            cl = cl.reshape(-1)
            new_n = int(cl.max()) + 1
            if new_n < n_types[i]:
                changed = True
                types[:, i] = cl[types[:, i]]
                maps[i] = np.where(maps[i] >= 0, cl[np.maximum(maps[i], 0)], -1)
                n_types[i] = new_n
    return types, n_types, maps


def exact(model: DecPOMDP, horizon: int, discount: float | None = None, restarts: int = 10,
          seed: int = 0, heuristic: str | None = None, max_combos: int = MAX_COMBOS,
          time_limit_s: float | None = None, bnb_nodes: int = BNB_NODE_LIMIT,
          stop: Stop | None = None, progress: Progress | None = None) -> SolverResult:
    """Optimal joint policy tree for ``horizon`` decisions (discount applied).

    ``bnb_nodes`` caps the branch and bound used for a Bayesian game too large to enumerate.
    ``stop`` set (a Ctrl-C's :class:`~formation.signals.StopFlag`) acts as the time limit
    running out then: the incumbent is returned flagged ``optimal=False``;
    :class:`SolverInterrupted` when there is none yet. ``progress`` is told of the incumbent's
    restarts and of each search node."""
    started = time.perf_counter()
    g = resolve_discount(model, discount)
    horizon = check_horizon(model, horizon, "the exact solver")
    search = _Search(model, horizon, g, heuristic, max_combos, time_limit_s, stop, progress)
    search.bnb_nodes = bnb_nodes
    # incumbent from DP-JESP: a good lower bound makes the first pruning decisions count
    try:
        # its restarts count against the time limit (hybrid N = 4, h = 3: 70 s of them)
        seed_result = dp_jesp(model, horizon, g, restarts=restarts, seed=seed,
                              deadline=search.deadline, stop=stop,
                              progress=None if progress is None else
                              (lambda text: progress(f"exact: incumbent {text}")))
        search.best_v, search.best_policy = seed_result.value, seed_result.policy
        lb = seed_result.value
    except (SolverLimitError, SolverInterrupted):
        lb = None
    try:
        search.dfs(search.root(), 0, 0.0, [])
    except SolverLimitError as exc:
        # say what is known when the search cannot go on: the incumbent and the root bound
        bound = search.root_bound if math.isfinite(search.root_bound) else None
        incumbent = (f"DP-JESP incumbent {lb}" if lb is not None
                     else "DP-JESP gave no incumbent: beyond its limits")
        raise SolverLimitError(f"{exc.message}; exact search abandoned after {search.nodes} nodes "
                               f"({incumbent}, heuristic upper bound "
                               f"{bound if bound is not None else 'n/a'} with {search.heur.kind})",
                               field=exc.field) from None
    if search.best_policy is None and stopped(stop):
        raise SolverInterrupted(f"the exact solver was stopped before it found any policy "
                                f"({search.nodes} search nodes)")
    if search.best_policy is None:
        # only when the time limit stopped the search before its first leaf and DP-JESP gave
        # no incumbent (it was a TypeError traceback from finish(None))
        bound = search.root_bound if math.isfinite(search.root_bound) else None
        raise SolverLimitError(f"the time limit ran out before the exact search found any policy "
                               f"({search.nodes} nodes; DP-JESP gave no incumbent: beyond its "
                               f"limits; heuristic upper bound "
                               f"{bound if bound is not None else 'n/a'}); allow more time",
                               field="time-limit")
    return finish(model, search.best_policy, "exact", started, g, settle=True,
                  heuristic=search.heur.kind,
                  nodes=search.nodes, game_nodes=search.game_nodes,
                  duplicate_children=search.duplicates, optimal=not search.timed_out,
                  # no bound when the time ran out inside the root's own game
                  upper_bound=(search.root_bound if search.timed_out
                               and math.isfinite(search.root_bound) else None),
                  jesp_lower_bound=lb)
