"""Brute force: evaluate every deterministic joint policy tree. The reference for tiny problems.

Deliberately naive -- each joint policy goes through ``evaluate_tree`` -- so that it shares no
search logic with the solvers it is used to check.
"""

from __future__ import annotations

import itertools
import math
import time

import numpy as np

from formation.decpomdp.evaluate import TreePolicy, evaluate_tree, n_histories
from formation.decpomdp.model import DecPOMDP
from formation.decpomdp.solvers.base import (SolverLimitError, SolverResult, check_horizon, count_text,
                                            finish, resolve_discount)

DEFAULT_LIMIT = 200_000


def brute_force(model: DecPOMDP, horizon: int, discount: float | None = None,
                limit: int = DEFAULT_LIMIT) -> SolverResult:
    started = time.perf_counter()
    g = resolve_discount(model, discount)
    horizon = check_horizon(model, horizon, "brute force")
    nh = [n_histories(o, horizon) for o in model.observation_sizes]
    log10 = sum(k * math.log10(a) for a, k in zip(model.action_sizes, nh))
    # the exact count only when it is small: a ** k has k * log2(a) bits
    count = math.prod(a ** k for a, k in zip(model.action_sizes, nh)) if log10 < 18 else None
    if count is None or count > limit:
        raise SolverLimitError(f"brute force would evaluate {count_text(log10, count)} joint policies "
                               f"(limit {limit:,}) on {model.name} at horizon {horizon}",
                               field="horizon")
    trees = [list(itertools.product(range(a), repeat=k)) for a, k in zip(model.action_sizes, nh)]
    best, best_v = None, -math.inf
    for combo in itertools.product(*trees):
        pol = TreePolicy(horizon, tuple(np.array(t, dtype=np.int64) for t in combo))
        v = evaluate_tree(model, pol, g).value
        if v > best_v:
            best, best_v = pol, v
    return finish(model, best, "brute-force", started, g, joint_policies=count)
