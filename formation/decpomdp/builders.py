"""The seed's two Dec-POMDP models (Floriano 2019) for any number of agents N >= 2.

Agents are numbered 0..N-1 here; the seed's agents 1, 2, 3 are our agents 0, 1, 2. Joint
indices follow :mod:`formation.decpomdp.model` (mixed radix, agent 0 most significant).

``detached(n_agents=3)`` — §3.3, §4.1.1, Appendix I.1
    States 0 collision danger, 1 formation, 2 approximation, 3 communication failure; the
    individual observations mirror them. Actions 0 = steer to the nearest formation point,
    1 = steer away from the nearest agent. Rewards R(s) = [-20, 50, 5, -10], gamma 0.9,
    uniform b0. T depends only on k, the number of agents taking action 1 (the seed numbers
    joint actions in binary a3 a2 a1; since only the count of 1s matters the mapping to our
    radix is immaterial). The seed's four matrices are the classes "nobody" (T(0)), "one"
    (T(1)=T(2)=T(4)), "two" (T(3)=T(5)=T(6)) and "all" (T(7)).
    *Generalisation to N agents*: k = 0 -> T(0); k = N -> T(7); 0 < k <= N/2 -> T(1)
    ("a minority"); N/2 < k < N -> T(3) ("a majority but not all"). For N = 3 this is the seed.
    Observations: s' = 0 -> uniform over joint observations in which at least two agents observe
    0 (10 for N = 3); s' = 3 -> uniform over those in which at least one agent observes 3
    (4^N - 3^N; 37 for N = 3); s' = 1 -> every agent observes 1; s' = 2 -> every agent observes 2.
    The same wording is used for every N.

``hybrid(n_agents=3, wrong_observation="uniform", zero_rows="error")`` — §3.4.1, §4.2.1, I.2
    States 0 collision danger, 1/2 inside eps_r nearer the main/alternative formation, 3/4 all at
    the main/alternative points, 5/6 like 1/2 between eps_r and eps_c, 7 communication lost.
    Individual action a_i = [alpha_v, alpha_w, alpha_d] in {-1, 0, 1}^3 with
    ``index = 9*(alpha_v+1) + 3*(alpha_w+1) + (alpha_d+1)`` (so 13 = [0, 0, 0]); names like
    ``vmw0dp`` (m = -1, 0, p = +1).
    T^i_{a_i} = beta_i(T_v^i(alpha_v) o T_w^i(alpha_w) o T_d^i(alpha_d)) (eq 3.4) and
    T_a = beta(T^1 o ... o T^N) (eq 3.5), o the Hadamard product, beta row normalisation.
    Appendix I.2 gives agent 1's T_v, T_w, T_d and the symmetries T_v^2(+-1) = T_v^1(-+1),
    T_v^3 = T_v^1, T_w^2(1) = T_w^2(-1), T_w^3(+-1) = T_w^1(-+1); every *(0) matrix is
    0.8 I + 0.2/7 (1 - I). The seed gives T_d only for agent 1: we use T_d^i = T_d^1 for all
    agents (altitude has no left/right asymmetry).
    *Generalisation to N agents*: agent i takes the role of seed agent (i mod 3) + 1, i.e. the
    pattern wing / centre / other wing repeats.
    *Rows whose product is all zeros* (no next state is possible under every agent's matrix):
    detected and, by default (``zero_rows="error"``), refused with their count; ``"stay"``
    replaces such a row by staying in s, ``"uniform"`` by a uniform row. For the seed's matrices
    no such row occurs for N = 2, 3, 4, 5 (the count is in ``metadata['zero_rows_found']``).
    Observations (action-independent, stored as (1, S, JO)): the seed gives, per true state s,
    the probability that all three agents observe s, that exactly two do and that exactly one
    does: 0.9/0.09/0.01 for s = 0, 0.8/0.15/0.05 for s = 1..4, 0.7/0.2/0.1 for s = 5, 6,
    0.85/0.1/0.05 for s = 7, each "divided equally". These sum to 1 for every s, so "nobody
    right" gets 0. Each class's mass is divided equally over the C(N, w) sets of wrong agents,
    and a wrong agent's observation is drawn from ``wrong_observation``: ``"uniform"`` (default:
    uniform over the other 7 observations) or an 8 x 8 row-stochastic matrix with zero diagonal
    (row s = distribution of a wrong agent's observation when the truth is s). With the uniform
    rule every joint observation with exactly w wrong agents gets p_w / (C(N, w) 7^w).
    *Generalisation to N agents*: the three numbers are read as "0, 1 and 2 agents wrong"; any
    mass they leave (none for the seed's numbers) goes to "3 or more wrong", divided equally
    over those agent sets; if N < 3 and mass is left, the builder refuses.
    Rewards R_s = [-100, 50, 20, 100, 40, 80, 20, -80], gamma 0.9, uniform b0.
    *Size*: JA = 27^N. Dense T needs 27^N * 64 * 8 bytes: 0.37 MB (N=2), 10 MB (N=3),
    272 MB (N=4), 7.3 GB = 6.8 GiB (N=5). ``hybrid()`` builds dense T up to ``max_bytes`` (1 GiB) and
    otherwise raises with the estimate; :func:`hybrid_factored` always works and returns a
    :class:`FactoredModel` whose :class:`FactoredTransition` computes any T_a on demand.
    Every dense hybrid model carries its factored form in ``metadata['factored']`` too.

Cross-check (the figures come from MADP on files written from these definitions): with
state-only rewards and h = 2 the value is b0.R + b0 T_a0 R, so MADP's brute force on
``detached(3)`` gives 31.5 and DP-JESP on ``hybrid(3)`` 35.5953 (MADP's JESP and brute force
report undiscounted sums).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from math import comb
from typing import Callable

import numpy as np

from formation.decpomdp.model import DecPOMDP
from formation.errors import ModelError

DEFAULT_MAX_BYTES = 1024**3
MIN_AGENTS = 2
SOURCE = "formation.decpomdp.builders"   # ModelError.source: the model comes from code, not a file

# ------------------------------------------------------------------ detached model (I.1)
DETACHED_STATES = ("collision-danger", "formation", "approximation", "comm-failure")
DETACHED_OBSERVATIONS = ("danger", "in-formation", "approaching", "no-data")
DETACHED_ACTIONS = ("to-formation", "away-from-nearest")
DETACHED_REWARDS = (-20.0, 50.0, 5.0, -10.0)
DETACHED_DISCOUNT = 0.9

# T(0), T(1)=T(2)=T(4), T(3)=T(5)=T(6), T(7): rows s, columns s'.
DETACHED_T = np.array([
    [[0.6, 0.4, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.8, 0.2, 0.0], [0.0, 0.0, 0.8, 0.2]],
    [[0.4, 0.1, 0.5, 0.0], [0.0, 0.0, 0.7, 0.3], [0.0, 0.0, 0.4, 0.6], [0.0, 0.0, 0.1, 0.9]],
    [[0.2, 0.1, 0.7, 0.0], [0.0, 0.0, 0.6, 0.4], [0.0, 0.0, 0.3, 0.7], [0.0, 0.0, 0.0, 1.0]],
    [[0.2, 0.0, 0.8, 0.0], [0.0, 0.0, 0.3, 0.7], [0.0, 0.0, 0.2, 0.8], [0.0, 0.0, 0.0, 1.0]],
])


def detached_class(k: int, n_agents: int) -> int:
    """Index into DETACHED_T for k of n agents taking action 1 (see module docstring)."""
    if k == 0:
        return 0
    if k == n_agents:
        return 3
    return 1 if 2 * k <= n_agents else 2


def _check_agents(n_agents) -> int:
    if not isinstance(n_agents, (int, np.integer)) or isinstance(n_agents, bool) \
            or n_agents < MIN_AGENTS:
        raise ModelError(f"n_agents must be an integer >= {MIN_AGENTS}, got {n_agents!r}",
                         source=SOURCE)
    return int(n_agents)


def _check_joint_size(sizes: tuple[int, ...], per_element: int, what: str,
                      max_bytes: int = DEFAULT_MAX_BYTES) -> None:
    """Refuse (with the size) before building an array over every joint element: ``--agents
    12`` made ``detached`` allocate 4^12 x 12 components (a MemoryError traceback), and 30 or
    more agents asked numpy for more than 64 dimensions."""
    log_count = sum(math.log10(k) for k in sizes)
    log_bytes = log_count + math.log10(per_element * 8)
    if log_bytes > math.log10(max_bytes) + 1:   # far too big: no exact (possibly huge) product
        raise ModelError(f"{len(sizes)} agents: the about 10^{log_count:.0f} joint {what} would "
                         f"need about 10^{log_bytes - 30 * math.log10(2):.0f} GiB (limit "
                         f"{max_bytes / 2**30:.3g} GiB)", source=SOURCE, field="n_agents")
    count = math.prod(sizes)
    need = count * per_element * 8
    if need > max_bytes:
        raise ModelError(f"{len(sizes)} agents: the {count:,} joint {what} would need "
                         f"{need / 2**30:.3g} GiB (limit {max_bytes / 2**30:.3g} GiB)",
                         source=SOURCE, field="n_agents")


def _joint_components(sizes: tuple[int, ...]) -> np.ndarray:
    """(prod(sizes), n) array of components of every joint index, agent 0 most significant."""
    _check_joint_size(sizes, len(sizes), "elements")
    return np.indices(sizes).reshape(len(sizes), -1).T


def detached(n_agents: int = 3) -> DecPOMDP:
    n = _check_agents(n_agents)
    S = len(DETACHED_STATES)
    # per joint action: n components + an S x S matrix; per joint observation: n components,
    # S probabilities and a few masks
    _check_joint_size((2,) * n, n + S * S, "actions")
    _check_joint_size((S,) * n, n + 2 * S, "observations")
    actions = _joint_components((2,) * n)                      # (JA, n)
    k = actions.sum(axis=1)
    classes = np.array([detached_class(int(c), n) for c in range(n + 1)])
    transition = DETACHED_T[classes[k]]                          # (JA, S, S)

    obs = _joint_components((S,) * n)                            # (JO, n)
    JO = obs.shape[0]
    O = np.zeros((1, S, JO))
    masks = {0: (obs == 0).sum(axis=1) >= 2,
             1: (obs == 1).all(axis=1),
             2: (obs == 2).all(axis=1),
             3: (obs == 3).sum(axis=1) >= 1}
    for s, mask in masks.items():
        O[0, s, mask] = 1.0 / mask.sum()

    description = (
        f"Floriano 2019 detached Dec-POMDP (sec. 3.3/4.1.1, Appendix I.1) for {n} agents. "
        f"T by k = number of agents taking action 1: k=0 -> T(0); 0<k<=N/2 -> T(1); "
        f"N/2<k<N -> T(3); k=N -> T(7). O: s'=0 uniform over joint observations with >= 2 "
        f"agents observing 0 ({int(masks[0].sum())}); s'=3 uniform over those with >= 1 "
        f"observing 3 ({int(masks[3].sum())}); s'=1, 2 all agents observe s'.")
    return DecPOMDP(
        name=f"detached{n}",
        agent_names=tuple(f"uav{i + 1}" for i in range(n)),
        state_names=DETACHED_STATES,
        action_names=(DETACHED_ACTIONS,) * n,
        observation_names=(DETACHED_OBSERVATIONS,) * n,
        discount=DETACHED_DISCOUNT,
        initial_belief=np.full(S, 1.0 / S),
        transition=transition,
        observation=O,
        reward=np.array(DETACHED_REWARDS)[:, None],
        metadata={"builder": "detached", "n_agents": n, "description": description,
                  "transition_class_by_k": [int(c) for c in classes]},
    ).validate()


# ------------------------------------------------------------------ hybrid model (I.2)
HYBRID_STATES = ("collision-danger", "inside-main", "inside-alt", "at-main", "at-alt",
                 "outside-main", "outside-alt", "comm-lost")
HYBRID_OBSERVATIONS = HYBRID_STATES
HYBRID_REWARDS = (-100.0, 50.0, 20.0, 100.0, 40.0, 80.0, 20.0, -80.0)
HYBRID_DISCOUNT = 0.9
LEVELS = (-1, 0, 1)
_LEVEL_NAME = {-1: "m", 0: "0", 1: "p"}


def hybrid_action_index(alpha_v: int, alpha_w: int, alpha_d: int) -> int:
    """Individual action index of [alpha_v, alpha_w, alpha_d], each in {-1, 0, 1}."""
    for a in (alpha_v, alpha_w, alpha_d):
        if a not in LEVELS:
            raise ModelError(f"action component {a!r} not in {{-1, 0, 1}}", source=SOURCE)
    return 9 * (alpha_v + 1) + 3 * (alpha_w + 1) + (alpha_d + 1)


def hybrid_action_components(index: int) -> tuple[int, int, int]:
    """Inverse of :func:`hybrid_action_index`."""
    if not 0 <= index < 27:
        raise ModelError(f"hybrid action index {index} outside 0..26", source=SOURCE)
    return index // 9 - 1, (index // 3) % 3 - 1, index % 3 - 1


HYBRID_ACTIONS = tuple(f"v{_LEVEL_NAME[v]}w{_LEVEL_NAME[w]}d{_LEVEL_NAME[d]}"
                       for v, w, d in itertools.product(LEVELS, repeat=3))

_I8 = np.eye(8)
T_ZERO = 0.8 * _I8 + 0.2 / 7.0 * (np.ones((8, 8)) - _I8)   # every *(0) matrix
T_V1_MINUS = np.array([
    [0.2, 0.7, 0, 0.05, 0, 0.05, 0, 0],
    [0.1, 0.2, 0, 0.6, 0, 0.1, 0, 0],
    [0.6, 0.1, 0.2, 0, 0, 0, 0.1, 0],
    [0.2, 0, 0, 0.1, 0, 0.6, 0, 0.1],
    [0.1, 0.05, 0.6, 0, 0.1, 0, 0.1, 0.05],
    [0.05, 0, 0, 0, 0, 0.2, 0, 0.75],
    [0.05, 0, 0.05, 0, 0.6, 0.05, 0.2, 0.05],
    [0, 0, 0, 0, 0, 0.3, 0.3, 0.4]])
T_V1_PLUS = np.array([
    [0.2, 0, 0.7, 0, 0.05, 0, 0.05, 0],
    [0.6, 0.2, 0.1, 0, 0, 0.1, 0, 0],
    [0.1, 0, 0.2, 0, 0.6, 0, 0.1, 0],
    [0.1, 0.6, 0.05, 0.1, 0, 0.1, 0, 0.05],
    [0.2, 0, 0, 0, 0.1, 0, 0.6, 0.1],
    [0.05, 0.05, 0, 0.6, 0.05, 0.2, 0, 0.05],
    [0.05, 0, 0, 0, 0, 0, 0.2, 0.75],
    [0, 0, 0, 0, 0, 0.3, 0.3, 0.4]])
T_W1_MINUS = np.array([
    [0.2, 0.2, 0.2, 0.1, 0.1, 0.1, 0.1, 0],
    [0, 0.2, 0.1, 0.3, 0, 0.4, 0, 0],
    [0, 0.1, 0.2, 0, 0.3, 0, 0.4, 0],
    [0, 0, 0, 0.1, 0, 0.4, 0.2, 0.3],
    [0, 0, 0, 0, 0.1, 0.2, 0.4, 0.3],
    [0, 0, 0, 0, 0, 0.2, 0.1, 0.7],
    [0, 0, 0, 0, 0, 0.1, 0.2, 0.7],
    [0, 0, 0, 0, 0, 0.3, 0.3, 0.4]])
T_W1_PLUS = np.array([
    [1, 0, 0, 0, 0, 0, 0, 0],
    [0.8, 0.1, 0, 0, 0, 0.1, 0, 0],
    [0.8, 0, 0.1, 0, 0, 0, 0.1, 0],
    [0.5, 0.3, 0, 0, 0, 0.2, 0, 0],
    [0.5, 0, 0.3, 0, 0, 0, 0.2, 0],
    [0.1, 0.5, 0, 0.1, 0, 0.2, 0, 0.1],
    [0.1, 0, 0.5, 0, 0.1, 0, 0.2, 0.1],
    [0, 0, 0, 0, 0, 0.3, 0.3, 0.4]])
# T_w^2(-1) = T_w^2(1) and T_d^1(-1) = T_d^1(1) are the same matrix in the appendix.
T_W2_PM = np.array([
    [0.1, 0.45, 0.45, 0, 0, 0, 0, 0],
    [0, 0.2, 0, 0, 0, 0.8, 0, 0],
    [0, 0, 0.2, 0, 0, 0, 0.8, 0],
    [0, 0, 0, 0.2, 0, 0.8, 0, 0],
    [0, 0, 0, 0, 0.2, 0, 0.8, 0],
    [0, 0, 0, 0, 0, 0.3, 0, 0.7],
    [0, 0, 0, 0, 0, 0, 0.3, 0.7],
    [0, 0, 0, 0, 0, 0.3, 0.3, 0.4]])
T_D1_PM = T_W2_PM

# Per seed role (0, 1, 2 = seed agents 1, 2, 3): {level: matrix} for v, w, d.
ROLE_MATRICES = (
    {"v": {-1: T_V1_MINUS, 0: T_ZERO, 1: T_V1_PLUS},
     "w": {-1: T_W1_MINUS, 0: T_ZERO, 1: T_W1_PLUS},
     "d": {-1: T_D1_PM, 0: T_ZERO, 1: T_D1_PM}},
    {"v": {-1: T_V1_PLUS, 0: T_ZERO, 1: T_V1_MINUS},
     "w": {-1: T_W2_PM, 0: T_ZERO, 1: T_W2_PM},
     "d": {-1: T_D1_PM, 0: T_ZERO, 1: T_D1_PM}},
    {"v": {-1: T_V1_MINUS, 0: T_ZERO, 1: T_V1_PLUS},
     "w": {-1: T_W1_PLUS, 0: T_ZERO, 1: T_W1_MINUS},
     "d": {-1: T_D1_PM, 0: T_ZERO, 1: T_D1_PM}},
)

# Per state: P(0 wrong), P(1 wrong), P(2 wrong) — the seed's "all three / exactly two /
# exactly one right".
HYBRID_ACCURACY = np.array(
    [[0.9, 0.09, 0.01]] + [[0.8, 0.15, 0.05]] * 4 + [[0.7, 0.2, 0.1]] * 2 + [[0.85, 0.1, 0.05]])

ZERO_ROW_RULES = ("error", "stay", "uniform")


def seed_role(agent: int) -> int:
    """Seed agent role (0, 1, 2 = seed agents 1, 2, 3) taken by our agent ``agent``."""
    return agent % 3


def hybrid_agent_matrices(role: int) -> np.ndarray:
    """(27, 8, 8): T^i_{a_i} = beta_i(T_v o T_w o T_d) for every individual action (eq 3.4)."""
    mats = ROLE_MATRICES[role]
    out = np.empty((27, 8, 8))
    for index in range(27):
        v, w, d = hybrid_action_components(index)
        out[index] = mats["v"][v] * mats["w"][w] * mats["d"][d]
    sums = out.sum(axis=2, keepdims=True)
    if (sums == 0).any():
        a, s = (int(x) for x in np.argwhere(sums[..., 0] == 0)[0])
        raise ModelError(f"seed role {role + 1}: individual action {HYBRID_ACTIONS[a]} has an "
                         f"all-zero row for state {HYBRID_STATES[s]!r} (eq 3.4 undefined)",
                         source=SOURCE)
    return out / sums


@dataclass(eq=False)
class FactoredTransition:
    """Joint transition T_a = beta(T^1_{a_1} o ... o T^N_{a_N}) kept as its factors.

    ``agent_matrices[i]`` is (A_i, S, S), each row a distribution (beta_i applied; beta_i does
    not change the joint result because beta removes any per-row scale). ``zero_rows`` says what
    a joint row whose product is all zeros becomes ("error", "stay", "uniform").

    Solvers for large N should use :meth:`batch` (any set of joint actions) or :meth:`matrix`
    rather than :meth:`dense`, which needs JA x S x S doubles.
    """

    agent_matrices: tuple[np.ndarray, ...]
    zero_rows: str = "error"

    def __post_init__(self):
        self.agent_matrices = tuple(np.asarray(m, dtype=float) for m in self.agent_matrices)
        if self.zero_rows not in ZERO_ROW_RULES:
            raise ModelError(f"zero_rows must be one of {ZERO_ROW_RULES}, got "
                             f"{self.zero_rows!r}", source=SOURCE)
        shapes = {m.shape[1:] for m in self.agent_matrices}
        if len(shapes) != 1 or any(m.ndim != 3 or m.shape[1] != m.shape[2]
                                   for m in self.agent_matrices):
            raise ModelError("factored transition: agent matrices must all be (A_i, S, S) with "
                             "the same S", source=SOURCE)

    @property
    def n_states(self) -> int:
        return self.agent_matrices[0].shape[1]

    @property
    def action_sizes(self) -> tuple[int, ...]:
        return tuple(m.shape[0] for m in self.agent_matrices)

    @property
    def n_joint_actions(self) -> int:
        return int(np.prod(self.action_sizes))

    def dense_nbytes(self) -> int:
        return self.n_joint_actions * self.n_states ** 2 * 8

    def header(self) -> dict:
        return {"zero_rows": self.zero_rows}

    @classmethod
    def from_header(cls, spec: dict, matrices) -> "FactoredTransition":
        return cls(tuple(matrices), zero_rows=spec.get("zero_rows", "error"))

    def _finish(self, prod: np.ndarray, ja: np.ndarray | None) -> np.ndarray:
        """Normalise rows of prod (k, S, S) in place; apply the zero-row rule."""
        sums = prod.sum(axis=2, keepdims=True)
        zero = sums[..., 0] == 0
        if zero.any():
            if self.zero_rows == "error":
                k, s = (int(x) for x in np.argwhere(zero)[0])
                which = int(ja[k]) if ja is not None else k
                raise ModelError(f"joint action {which}: the product of the agents' rows for "
                                 f"state {s} is all zeros ({int(zero.sum())} such rows in this "
                                 f"batch); choose zero_rows='stay' or 'uniform'",
                                 source=SOURCE)
            sums[zero] = 1.0
            prod /= sums
            S = self.n_states
            k_idx, s_idx = np.nonzero(zero)
            if self.zero_rows == "uniform":
                prod[k_idx, s_idx, :] = 1.0 / S
            else:  # stay
                prod[k_idx, s_idx, :] = 0.0
                prod[k_idx, s_idx, s_idx] = 1.0
            return prod
        prod /= sums
        return prod

    def batch(self, joint_actions) -> np.ndarray:
        """(k, S, S) joint matrices for an array of joint-action indices."""
        ja = np.asarray(joint_actions, dtype=np.int64).ravel()
        if ja.size and (ja.min() < 0 or ja.max() >= self.n_joint_actions):
            raise ModelError(f"joint action index outside 0..{self.n_joint_actions - 1}",
                             source=SOURCE)
        comps = np.unravel_index(ja, self.action_sizes)   # C order: agent 0 most significant
        prod = self.agent_matrices[0][comps[0]].copy()
        for m, c in zip(self.agent_matrices[1:], comps[1:]):
            prod *= m[c]
        return self._finish(prod, ja)

    def matrix(self, ja: int) -> np.ndarray:
        return self.batch([ja])[0]

    def dense(self, max_bytes: int = DEFAULT_MAX_BYTES) -> np.ndarray:
        """(JA, S, S) as one array; refuses (with the size) above ``max_bytes``."""
        need = self.dense_nbytes()
        if need > max_bytes:
            raise ModelError(
                f"dense T for {self.n_joint_actions:,} joint actions x {self.n_states}^2 "
                f"states would need {need / 2**30:.2f} GiB (limit {max_bytes / 2**30:.2f} GiB); "
                f"use the factored form (FactoredTransition.batch / hybrid_factored) or raise "
                f"max_bytes", source=SOURCE)
        S = self.n_states
        acc = self.agent_matrices[0]
        # Outer product over agents, one agent at a time; the last step writes the final array.
        for m in self.agent_matrices[1:]:
            acc = (acc[:, None] * m[None, :]).reshape(-1, S, S)
        if acc is self.agent_matrices[0]:
            acc = acc.copy()
        return self._finish(acc, None)

    def count_zero_rows(self) -> int:
        """Number of (joint action, state) rows whose product is all zeros, without building T.

        Works on support bit masks: per state, the multiset of each agent's row supports is
        combined agent by agent (at most 2^S distinct masks), so N = 5 costs microseconds.
        """
        S = self.n_states
        weights = (1 << np.arange(S)).astype(np.int64)
        total = 0
        for s in range(S):
            acc = {(1 << S) - 1: 1}
            for m in self.agent_matrices:
                masks, counts = np.unique((m[:, s, :] > 0) @ weights, return_counts=True)
                new: dict[int, int] = {}
                for k, v in acc.items():
                    for k2, v2 in zip(masks.tolist(), counts.tolist()):
                        key = k & k2
                        new[key] = new.get(key, 0) + v * v2
                acc = new
            total += acc.get(0, 0)
        return total


def _wrong_matrix(wrong_observation, S: int) -> tuple[np.ndarray, str]:
    if isinstance(wrong_observation, str):
        if wrong_observation != "uniform":
            raise ModelError(f"wrong_observation must be 'uniform' or an {S}x{S} matrix, got "
                             f"{wrong_observation!r}", source=SOURCE)
        return (np.ones((S, S)) - np.eye(S)) / (S - 1), "uniform"
    q = np.asarray(wrong_observation, dtype=float)
    if q.shape != (S, S):
        raise ModelError(f"wrong_observation matrix has shape {q.shape}, expected ({S}, {S})",
                         source=SOURCE)
    if (q < 0).any() or np.abs(np.diag(q)).max() > 0 or np.abs(q.sum(axis=1) - 1).max() > 1e-12:
        raise ModelError("wrong_observation matrix must be non-negative with zero diagonal and "
                         "rows summing to 1 (row s: what a wrong agent observes when the truth "
                         "is s)", source=SOURCE)
    return q, "matrix"


def hybrid_observation(n_agents: int, wrong_observation="uniform",
                       accuracy: np.ndarray = HYBRID_ACCURACY) -> np.ndarray:
    """(1, S, S^N): O(jo | s') for the hybrid model (see module docstring)."""
    n = _check_agents(n_agents)
    acc = np.asarray(accuracy, dtype=float)
    S = len(HYBRID_STATES)
    if acc.shape != (S, 3) or (acc < 0).any():
        raise ModelError(f"accuracy must be a non-negative ({S}, 3) array", source=SOURCE)
    q, _ = _wrong_matrix(wrong_observation, S)
    _check_joint_size((S,) * n, 2 * n + S + 2, "observations")   # components, O, temporaries
    obs = _joint_components((S,) * n)                       # (JO, n)
    O = np.zeros((1, S, obs.shape[0]))
    for s in range(S):
        right = obs == s
        n_wrong = n - right.sum(axis=1)
        factor = np.where(right, 1.0, q[s][obs]).prod(axis=1)   # wrong agents' probabilities
        total = acc[s].sum()
        if total > 1.0 + 1e-12:
            raise ModelError(f"accuracy for state {s} sums to {total:.12g} > 1", source=SOURCE)
        # Probability of each particular set of w wrong agents.
        per_set = np.zeros(n + 1)
        for w in range(min(2, n) + 1):
            per_set[w] = acc[s][w] / comb(n, w)
        left = 1.0 - total
        if left > 1e-15:
            if n < 3:
                raise ModelError(f"accuracy for state {s} leaves {left:.3g} for '3 or more "
                                 f"wrong', impossible with {n} agents", source=SOURCE)
            per_set[3:] = left / sum(comb(n, w) for w in range(3, n + 1))
        O[0, s] = per_set[n_wrong] * factor
    return O


@dataclass(eq=False)
class FactoredModel:
    """Everything of a :class:`DecPOMDP` except that T stays factored (for N = 4, 5)."""

    name: str
    agent_names: tuple[str, ...]
    state_names: tuple[str, ...]
    action_names: tuple[tuple[str, ...], ...]
    observation_names: tuple[tuple[str, ...], ...]
    discount: float
    initial_belief: np.ndarray
    factored: FactoredTransition
    observation: np.ndarray          # (1, S, JO)
    reward: np.ndarray               # (S, 1)
    metadata: dict = field(default_factory=dict)

    def to_model(self, max_bytes: int = DEFAULT_MAX_BYTES) -> DecPOMDP:
        transition = self.factored.dense(max_bytes=max_bytes)
        return DecPOMDP(
            name=self.name, agent_names=self.agent_names, state_names=self.state_names,
            action_names=self.action_names, observation_names=self.observation_names,
            discount=self.discount, initial_belief=self.initial_belief, transition=transition,
            observation=self.observation, reward=self.reward,
            metadata={**self.metadata, "factored": self.factored}).validate()


def hybrid_factored(n_agents: int = 3, wrong_observation="uniform",
                    zero_rows: str = "error") -> FactoredModel:
    n = _check_agents(n_agents)
    S = len(HYBRID_STATES)
    q, rule = _wrong_matrix(wrong_observation, S)
    factored = FactoredTransition(tuple(hybrid_agent_matrices(seed_role(i)) for i in range(n)),
                                  zero_rows=zero_rows)
    n_zero = factored.count_zero_rows()
    if n_zero and zero_rows == "error":
        raise ModelError(f"hybrid({n}): {n_zero} (joint action, state) rows of T have an "
                         f"all-zero Hadamard product (eq 3.5 undefined); pass "
                         f"zero_rows='stay' or 'uniform'", source=SOURCE)
    description = (
        f"Floriano 2019 hybrid Dec-POMDP (sec. 3.4.1/4.2.1, Appendix I.2) for {n} agents; "
        f"agent i plays seed agent (i mod 3)+1; T_d^i = T_d^1; action index "
        f"9*(v+1)+3*(w+1)+(d+1). O: per state P(0/1/2 agents wrong) from the seed, divided "
        f"equally over the sets of wrong agents; a wrong agent's observation: "
        f"{'uniform over the other 7' if rule == 'uniform' else 'given matrix'}. "
        f"All-zero T rows: {n_zero} found, rule '{zero_rows}'.")
    return FactoredModel(
        name=f"hybrid{n}",
        agent_names=tuple(f"uav{i + 1}" for i in range(n)),
        state_names=HYBRID_STATES,
        action_names=(HYBRID_ACTIONS,) * n,
        observation_names=(HYBRID_OBSERVATIONS,) * n,
        discount=HYBRID_DISCOUNT,
        initial_belief=np.full(S, 1.0 / S),
        factored=factored,
        observation=hybrid_observation(n, q),
        reward=np.array(HYBRID_REWARDS)[:, None],
        metadata={"builder": "hybrid", "n_agents": n, "description": description,
                  "wrong_observation": rule, "wrong_observation_matrix": q.tolist(),
                  "zero_rows": zero_rows, "zero_rows_found": n_zero,
                  "action_index": "9*(alpha_v+1) + 3*(alpha_w+1) + (alpha_d+1)",
                  "seed_roles": [seed_role(i) + 1 for i in range(n)]})


def hybrid(n_agents: int = 3, wrong_observation="uniform", zero_rows: str = "error",
           max_bytes: int = DEFAULT_MAX_BYTES) -> DecPOMDP:
    """The hybrid model with dense T (up to ``max_bytes``); ``metadata['factored']`` keeps
    the factors. For N = 5 use :func:`hybrid_factored`."""
    return hybrid_factored(n_agents, wrong_observation, zero_rows).to_model(max_bytes)


BUILDERS: dict[str, Callable[..., DecPOMDP]] = {"detached": detached, "hybrid": hybrid}
