"""The type-group branch and bound for Bayesian games (solvers/group_bnb.py) is exact: it agrees
with enumeration on random 2- and 3-agent games (unequal type counts, missing joint types,
duplicate actions) and on action-restricted stage-1 games of the seed's hybrid model."""

from __future__ import annotations

import numpy as np
import pytest

from formation.decpomdp.solvers import SolverLimitError
from formation.decpomdp.solvers.exact import _CBG
from formation.decpomdp.solvers.group_bnb import distinct_actions, group_bnb_best


def _joint_types(n_types):
    return np.stack(np.meshgrid(*[np.arange(t) for t in n_types], indexing="ij"), -1).reshape(-1, len(n_types))


def _value(U, types, asz, rules):
    ja = np.zeros(len(types), dtype=np.int64)
    for j in range(len(asz)):
        ja = ja * asz[j] + rules[j][types[:, j]]
    return float(U[np.arange(len(U)), ja].sum())


def _check(U, types, n_types, asz):
    v_enum, _ = _CBG(U, types, n_types, asz).best()
    v, rules, nodes = group_bnb_best(U, types, n_types, asz, -np.inf, 100_000)
    assert v == pytest.approx(v_enum, abs=1e-9)
    assert _value(U, types, asz, rules) == pytest.approx(v, abs=1e-9)
    # threshold semantics: nothing strictly better than the optimum, the optimum above just below
    assert group_bnb_best(U, types, n_types, asz, v_enum + 1e-6, 100_000)[0] is None
    below = group_bnb_best(U, types, n_types, asz, v_enum - 1e-6, 100_000)[0]
    assert below == pytest.approx(v_enum, abs=1e-9)
    return v_enum


CASES = [((3, 3), (4, 4)), ((2, 4), (3, 3)), ((2, 2, 2), (3, 3, 3)), ((3, 3, 3), (2, 2, 2)),
         ((2, 3, 2), (3, 2, 4)), ((4, 2), (2, 5))]


@pytest.mark.parametrize("asz,n_types", CASES)
def test_group_bnb_equals_enumeration_on_random_games(asz, n_types):
    rng = np.random.default_rng(sum(asz) * 31 + sum(n_types))
    for trial in range(4):
        types = _joint_types(n_types)
        if trial % 2:   # some joint types impossible, as after clustering
            types = types[rng.random(len(types)) < 0.7]
        U = rng.normal(size=(len(types), int(np.prod(asz)))) * rng.random((len(types), 1))
        if trial >= 2:  # an action duplicated for agent 0 (merged, then mapped back)
            U4 = U.reshape((len(types),) + asz)
            U4[:, -1] = U4[:, 0]
            U = U4.reshape(len(types), -1)
        _check(U, types, list(n_types), list(asz))


def test_duplicate_actions_are_merged_only_when_equal():
    rng = np.random.default_rng(3)
    U4 = rng.normal(size=(5, 4, 3))
    U4[:, 2] = U4[:, 0]
    U4[:, 3] = U4[:, 1] + 1e-9      # close, not equal: kept apart
    keeps, classes = distinct_actions(U4)
    assert keeps[0].tolist() == [0, 1, 3] and classes[0].tolist() == [0, 1, 0, 2]
    assert keeps[1].tolist() == [0, 1, 2]


def _hybrid_stage1_game(n_agents, a0, actions, discount=0.9):
    """The stage-1 game of hybrid(n) at h = 3 after joint action a0, restricted to ``actions``
    per agent: rows = joint observations o_1, payoff sum_s1 P(s1, o_1 | a0) gamma^2 (T_a R)(s1)."""
    from formation.decpomdp.builders import hybrid
    m = hybrid(n_agents)
    p1 = m.initial_belief @ m.T(a0)
    alpha = (p1[:, None] * m.O(0)).T                               # (JO, S)
    sub = np.array(np.meshgrid(*[actions] * n_agents, indexing="ij")).reshape(n_agents, -1)
    ja = np.zeros(sub.shape[1], dtype=np.int64)
    for j in range(n_agents):
        ja = ja * 27 + sub[j]
    Q = np.einsum("asz,z->sa", m.transition[ja], m.reward[:, 0])   # (S, sub JA)
    types = _joint_types([8] * n_agents)
    return alpha @ Q * discount ** 2, types


@pytest.mark.parametrize("n_agents,actions", [(2, [0, 2, 13, 26]), (3, [0, 13])])
def test_group_bnb_equals_enumeration_on_hybrid_subgames(n_agents, actions):
    # actions 0 and 2 differ only in alpha_d = -1 / +1, which share T_d: a real duplicate
    U, types = _hybrid_stage1_game(n_agents, a0=13 * (27 ** n_agents - 1) // 26, actions=actions)
    _check(U, types, [8] * n_agents, [len(actions)] * n_agents)


def test_group_bnb_gives_up_at_its_node_limit():
    rng = np.random.default_rng(0)
    types = _joint_types((4, 4, 4))
    U = rng.normal(size=(len(types), 27))
    with pytest.raises(SolverLimitError, match="exceeded 2 nodes"):
        group_bnb_best(U, types, [4, 4, 4], [3, 3, 3], -np.inf, 2)


def test_cbg_best_above_uses_the_group_search_with_a_best_response_start():
    # max_combos=1 forces the branch-and-bound path of the exact solver's CBG
    rng = np.random.default_rng(5)
    for asz, n_types in (((3, 3, 2), (3, 3, 3)), ((3, 4), (4, 3))):
        types = _joint_types(n_types)
        U = rng.normal(size=(len(types), int(np.prod(asz))))
        v_enum, _ = _CBG(U, types, list(n_types), list(asz)).best()
        cbg = _CBG(U, types, list(n_types), list(asz), max_combos=1)
        v, rules = cbg.best_above(-np.inf, 100_000)
        assert v == pytest.approx(v_enum, abs=1e-9)
        assert _value(U, types, asz, rules) == pytest.approx(v_enum, abs=1e-9)
        assert cbg.best_above(v_enum + 1e-6, 100_000) is None


@pytest.mark.parametrize("a0,actions", [(15688, [0, 13, 22]), (9931, [6, 17, 26])])
def test_group_bnb_agrees_with_the_per_entry_branch_and_bound_on_3_agent_hybrid_subgames(a0, actions):
    # 3 agents x 8 types x 3 actions: 3^16 rules for agents 0 and 1, beyond enumeration in a
    # test; the exact solver's older per-entry branch and bound is an independent exact method
    from formation.decpomdp.solvers.exact import _bnb_best
    U, types = _hybrid_stage1_game(3, a0, actions)
    v_old, _ = _bnb_best(U, types, [8] * 3, [3] * 3, -np.inf, 2_000_000)
    v, rules, _ = group_bnb_best(U, types, [8] * 3, [3] * 3, -np.inf, 100_000)
    assert v == pytest.approx(v_old, abs=1e-9)
    assert _value(U, types, [3] * 3, rules) == pytest.approx(v, abs=1e-9)


@pytest.mark.parametrize("search", ["group", "per-entry"])
def test_a_stopped_search_ends_at_the_next_node_with_its_best_rule_so_far(search):
    """``should_stop`` is polled at every node; true, the search raises GameStopped at once,
    carrying the best rule found by then (worth more than the threshold, at its exact value)."""
    from formation.decpomdp.solvers.exact import _bnb_best
    from formation.decpomdp.solvers.group_bnb import GameStopped
    U, types = _hybrid_stage1_game(3, 15688, [0, 13, 22])
    args = (U, types, [8] * 3, [3] * 3, -np.inf, 2_000_000)

    def run(should_stop=None):
        if search == "group":
            return group_bnb_best(*args, should_stop=should_stop)[:2]
        return _bnb_best(*args, should_stop=should_stop)

    v_full, _ = run()
    polls = []
    seen_best = False
    for k in (1, 5, 40):
        polls.clear()
        with pytest.raises(GameStopped) as stopped:
            run(lambda: polls.append(1) or len(polls) >= k)
        assert len(polls) == k and stopped.value.nodes == k - 1
        if stopped.value.best is not None:
            v, rules = stopped.value.best
            assert v <= v_full + 1e-9
            assert _value(U, types, [3] * 3, rules) == pytest.approx(v, abs=1e-9)
            seen_best = True
    assert seen_best
