"""Dec-POMDP evaluation and solvers against hand-computed values, brute force and the published
optima of /work/shared/dpomdp/README.md."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from formation.decpomdp.evaluate import (StationaryPolicy, TreePolicy, evaluate_stationary,
                                         evaluate_tree, history_index, history_of_index, n_histories)
from formation.decpomdp.model import DecPOMDP
from formation.decpomdp.solvers import (SolverLimitError, best_response, brute_force, dp_jesp, exact,
                                        jesp_exhaustive, stationary)
from formation.decpomdp.solvers.jesp import _exhaustive_response, random_tree_policy
from formation.errors import ConfigError, ModelError

DPOMDP = Path("/work/shared/dpomdp")


def load(name: str) -> DecPOMDP:
    from formation.decpomdp import dpomdp_io
    loader = getattr(dpomdp_io, "load_model", None) or dpomdp_io.read_dpomdp
    return loader(str(DPOMDP / f"{name}.dpomdp"))


def dectiger(discount: float = 1.0) -> DecPOMDP:
    """DecTiger built by hand from its definition, independent of the .dpomdp parser.

    Actions listen / open-left / open-right, observations hear-left / hear-right (each agent
    hears correctly with 0.85 when both listen), states tiger-left / tiger-right."""
    T = np.full((9, 2, 2), 0.5)
    T[0] = np.eye(2)                     # both listen: the tiger stays; any door opened: reset
    O = np.full((9, 2, 4), 0.25)
    for s in range(2):
        for o1 in range(2):
            for o2 in range(2):
                O[0, s, o1 * 2 + o2] = (0.85 if o1 == s else 0.15) * (0.85 if o2 == s else 0.15)
    R = np.zeros((2, 9))
    L, OL, OR = 0, 1, 2

    def r(a1, a2, s, v):
        R[s, a1 * 3 + a2] = v

    for s in range(2):
        r(L, L, s, -2)
        r(OL, OR, s, -100)
        r(OR, OL, s, -100)
    r(OL, OL, 0, -50), r(OR, OR, 1, -50), r(OL, OL, 1, 20), r(OR, OR, 0, 20)
    r(OL, L, 0, -101), r(L, OR, 1, -101), r(L, OL, 0, -101), r(OR, L, 1, -101)
    r(L, OR, 0, 9), r(L, OL, 1, 9), r(OR, L, 0, 9), r(OL, L, 1, 9)
    acts = ("listen", "open-left", "open-right")
    obs = ("hear-left", "hear-right")
    return DecPOMDP("dectiger", ("1", "2"), ("tiger-left", "tiger-right"), (acts, acts), (obs, obs),
                    discount, np.array([0.5, 0.5]), T, O, R).validate()


# --------------------------------------------------------------------------- evaluation
def test_history_indexing_round_trips():
    for n_obs in (1, 2, 3, 8):
        for k in range(n_histories(n_obs, 4)):
            assert history_index(history_of_index(k, n_obs), n_obs) == k
    assert history_index((), 2) == 0 and history_index((1, 0), 2) == 5


def test_tree_values_by_hand():
    m = dectiger()
    listen = TreePolicy(2, (np.zeros(3, int), np.zeros(3, int)))
    ev = evaluate_tree(m, listen)
    assert ev.value == pytest.approx(-4.0) and ev.stage_rewards == pytest.approx((-2.0, -2.0))
    # discounted: the first reward is not discounted
    assert evaluate_tree(m, listen, 0.9).value == pytest.approx(-2.0 - 0.9 * 2.0)
    assert evaluate_tree(m, listen, 0.9).value_undiscounted == pytest.approx(-4.0)
    # listen, then open-right after hear-left and open-left after hear-right, both agents:
    # P(both hear the tiger's side) = 0.7225 -> +20; both wrong 0.0225 -> -50; split 0.255 -> -100
    tree = np.array([0, 2, 1])
    ev = evaluate_tree(m, TreePolicy(2, (tree, tree)))
    assert ev.value == pytest.approx(-2 + 0.7225 * 20 + 0.0225 * -50 + 0.255 * -100)


def test_stationary_infinite_equals_long_finite_horizon_and_both_linear_systems():
    m = dectiger()
    rng = np.random.default_rng(3)
    # the same model with O stored per joint action takes the general (state, action) system
    general = DecPOMDP("g", m.agent_names, m.state_names, m.action_names, m.observation_names, 1.0,
                       m.initial_belief, m.transition, m.observation, m.reward)
    indep = load("GridSmall")
    for _ in range(5):
        pol = StationaryPolicy(tuple(rng.integers(0, 3, 2) for _ in range(2)),
                               tuple(int(x) for x in rng.integers(0, 3, 2)))
        inf = evaluate_stationary(m, pol, 0.9).value
        assert inf == pytest.approx(evaluate_stationary(m, pol, 0.9, horizon=400).value, abs=1e-9)
        assert inf == pytest.approx(evaluate_stationary(general, pol, 0.9).value, abs=1e-9)
        gp = StationaryPolicy(tuple(rng.integers(0, 5, 2) for _ in range(2)), None)  # prior observation
        assert evaluate_stationary(indep, gp, 0.9).value == pytest.approx(
            evaluate_stationary(indep, gp, 0.9, horizon=400).value, abs=1e-9)
    with pytest.raises(ModelError, match="discount"):
        evaluate_stationary(m, pol, 1.0)
    with pytest.raises(ModelError, match="initial"):
        evaluate_stationary(m, StationaryPolicy(pol.maps, None), 0.9)   # O depends on the action


def test_hand_built_dectiger_matches_the_parsed_file():
    a, b = dectiger(), load("dectiger")
    for attr in ("transition", "observation", "reward", "initial_belief"):
        x, y = getattr(a, attr), getattr(b, attr)
        assert np.allclose(np.broadcast_to(x, np.broadcast_shapes(x.shape, y.shape)),
                           np.broadcast_to(y, np.broadcast_shapes(x.shape, y.shape)))


# --------------------------------------------------------------------------- solvers vs reference
@pytest.mark.parametrize("discount", [1.0, 0.9])
def test_brute_force_and_exact_agree_on_dectiger_h2(discount):
    m = dectiger(discount)
    bf = brute_force(m, 2)
    ex = exact(m, 2)
    assert bf.value == pytest.approx(ex.value, abs=1e-9)
    assert bf.value == pytest.approx(-4.0 if discount == 1.0 else -3.8, abs=1e-9)


@pytest.mark.parametrize("name,h", [("broadcastChannel", 3), ("recycling", 2)])
def test_brute_force_and_exact_agree_on_files(name, h):
    m = load(name)
    assert brute_force(m, h).value == pytest.approx(exact(m, h).value, abs=1e-9)


def test_brute_force_refuses_large_problems():
    with pytest.raises(SolverLimitError):
        brute_force(dectiger(), 4)


PUBLISHED = [  # (problem, discount override, horizon, optimum) from /work/shared/dpomdp/README.md
    ("dectiger", None, 2, -4.0), ("dectiger", None, 3, 5.19081), ("dectiger", None, 4, 4.80276),
    ("dectiger", None, 5, 7.02645), ("dectiger", 0.9, 2, -3.8), ("dectiger", 0.9, 3, 3.64456),
    ("broadcastChannel", None, 2, 2.0), ("broadcastChannel", None, 3, 2.99),
    ("broadcastChannel", None, 4, 3.89),
    ("recycling", 1.0, 2, 7.0), ("recycling", 1.0, 3, 10.6601), ("recycling", 1.0, 4, 13.38),
    ("recycling", None, 2, 6.8), ("recycling", None, 3, 9.7647),
    ("GridSmall", 1.0, 2, 0.91), ("GridSmall", 1.0, 3, 1.55044),
    ("fireFighting_2_3_3", None, 2, -4.3835), ("fireFighting_2_3_3", None, 3, -5.73697),
    ("boxPushingUAI07", None, 2, 17.6), ("boxPushingUAI07", None, 3, 66.081),
]

_models: dict[str, DecPOMDP] = {}


def _model(name):
    if name not in _models:
        _models[name] = load(name)
    return _models[name]


@pytest.mark.parametrize("name,discount,h,optimum", PUBLISHED,
                         ids=[f"{p}-g{d}-h{h}" for p, d, h, _ in PUBLISHED])
def test_exact_reproduces_published_optima_and_jesp_stays_below(name, discount, h, optimum):
    m = _model(name)
    ex = exact(m, h, discount, restarts=3)
    assert ex.extras["optimal"]
    assert ex.value == pytest.approx(optimum, abs=1e-3)
    # the returned tree, re-evaluated from scratch, carries the value
    assert evaluate_tree(m, ex.policy, discount).value == pytest.approx(ex.value, abs=1e-9)
    dj = dp_jesp(m, h, discount, restarts=3, seed=1)
    assert dj.value <= ex.value + 1e-9
    assert dj.value == pytest.approx(evaluate_tree(m, dj.policy, discount).value, abs=1e-9)


def test_exhaustive_jesp_never_exceeds_the_optimum():
    m = dectiger()
    for h, opt in ((2, -4.0), (3, 5.19081)):
        r = jesp_exhaustive(m, h, restarts=2, seed=4)
        assert r.value <= opt + 1e-6


def test_dp_best_response_equals_exhaustive_best_response():
    """DP-JESP's best response must find the same value as trying every tree of the agent."""
    m = dectiger()
    rng = np.random.default_rng(7)
    for _ in range(3):
        pol = random_tree_policy(m, 3, rng)
        for agent in (0, 1):
            tree, v = best_response(m, pol, agent, 1.0)
            _, v_ex = _exhaustive_response(m, pol, agent, 1.0, limit=10_000)
            assert v == pytest.approx(v_ex, abs=1e-9)
            acts = list(pol.actions)
            acts[agent] = tree
            assert evaluate_tree(m, TreePolicy(3, tuple(acts))).value == pytest.approx(v, abs=1e-9)


def test_best_response_with_state_only_rewards_matches_exhaustive():
    """The state-only-reward shortcut (last stage not expanded) against plain enumeration."""
    m = load("broadcastChannel")
    rng = np.random.default_rng(0)
    # broadcastChannel's R is state-and-action; build a state-only variant to exercise the shortcut
    so = DecPOMDP("so", m.agent_names, m.state_names, m.action_names, m.observation_names, 0.9,
                  m.initial_belief, m.transition, m.observation,
                  np.array([[1.0], [-2.0], [0.5], [3.0]])).validate()
    for _ in range(3):
        pol = random_tree_policy(so, 3, rng)
        for agent in (0, 1):
            _, v = best_response(so, pol, agent, 0.9)
            _, v_ex = _exhaustive_response(so, pol, agent, 0.9, limit=1_000)
            assert v == pytest.approx(v_ex, abs=1e-9)
    assert exact(so, 3).value == pytest.approx(brute_force(so, 3).value, abs=1e-9)


def test_dp_jesp_is_reproducible_with_a_seed():
    m = dectiger()
    a, b = dp_jesp(m, 4, restarts=4, seed=11), dp_jesp(m, 4, restarts=4, seed=11)
    assert a.value == b.value and all(np.array_equal(x, y) for x, y in zip(a.policy.actions, b.policy.actions))


# --------------------------------------------------------------------------- stationary solver
def test_stationary_enumeration_is_the_best_and_local_search_stays_below():
    m = load("recycling")
    full = stationary(m, restarts=1)
    assert full.extras["exhaustive"]
    local = stationary(m, restarts=3, seed=2, enumerate_limit=0)
    assert not local.extras["exhaustive"]
    assert local.value <= full.value + 1e-9
    rng = np.random.default_rng(5)
    for _ in range(20):   # the enumerated optimum beats random stationary policies
        pol = StationaryPolicy(tuple(rng.integers(0, 3, 2) for _ in range(2)),
                               tuple(int(x) for x in rng.integers(0, 3, 2)))
        assert evaluate_stationary(m, pol, m.discount).value <= full.value + 1e-9
    assert full.value == pytest.approx(evaluate_stationary(m, full.policy, m.discount).value)


def test_stationary_needs_a_discount_below_one():
    with pytest.raises(ConfigError, match="discount"):
        stationary(dectiger())


# --------------------------------------------------------------------------- random models
def random_model(rng, n=2, S=3, A=2, n_obs=2, state_only=False, indep_O=False, discount=1.0):
    """A random Dec-POMDP with sparse-ish (Dirichlet 0.5) rows: exercises clustering, zero
    probabilities, 3-agent joint indexing and action-dependent O."""
    JA, JO = A ** n, n_obs ** n
    return DecPOMDP(
        "random", tuple(str(i) for i in range(n)), tuple(f"s{i}" for i in range(S)),
        (tuple(f"a{i}" for i in range(A)),) * n, (tuple(f"o{i}" for i in range(n_obs)),) * n,
        discount, rng.dirichlet(np.ones(S)), rng.dirichlet(np.full(S, 0.5), (JA, S)),
        rng.dirichlet(np.full(JO, 0.5), (1 if indep_O else JA, S)),
        rng.normal(size=(S, 1 if state_only else JA)) * 5).validate()


@pytest.mark.parametrize("case", range(4))
def test_exact_equals_brute_force_on_random_three_agent_models(case):
    rng = np.random.default_rng(100 + case)
    m = random_model(rng, n=3, state_only=case == 1, indep_O=case % 2 == 0,
                     discount=0.9 if case % 2 else 1.0)
    assert exact(m, 2, restarts=2).value == pytest.approx(brute_force(m, 2).value, abs=1e-9)
    pol = random_tree_policy(m, 2, rng)
    for agent in range(3):
        _, v = best_response(m, pol, agent, m.discount)
        _, v_ex = _exhaustive_response(m, pol, agent, m.discount, limit=1_000)
        assert v == pytest.approx(v_ex, abs=1e-9)


def test_exact_equals_brute_force_on_a_random_two_agent_model_h3():
    m = random_model(np.random.default_rng(7), n=2, discount=0.9)
    assert exact(m, 3, restarts=2).value == pytest.approx(brute_force(m, 3).value, abs=1e-9)


# --------------------------------------------------------------------------- the seed's models
def _a0_values(m, discount):
    """V(a_0) = b0.R + gamma b0 T_{a_0} R for every joint a_0, computed directly: with
    state-only rewards and h = 2 this is the value of any policy starting with a_0."""
    R, b0 = m.reward[:, 0], m.initial_belief
    return np.array([b0 @ R + discount * (b0 @ m.T(a) @ R) for a in range(m.n_joint_actions)])


@pytest.fixture(scope="module")
def seed_models():
    from formation.decpomdp.builders import detached, hybrid
    return {"detached": detached(3), "hybrid": hybrid(3)}


@pytest.mark.parametrize("name,disc_opt,plain_opt", [("detached", 28.975, 31.5),
                                                     ("hybrid", 33.660760, 35.595289)])
def test_seed_models_h2_exact_and_jesp(seed_models, name, disc_opt, plain_opt):
    m = seed_models[name]
    ex = exact(m, 2, 0.9, restarts=3)
    assert ex.value == pytest.approx(disc_opt, abs=1e-5)
    assert ex.value == pytest.approx(_a0_values(m, 0.9).max(), abs=1e-9)
    ex1 = exact(m, 2, 1.0, restarts=3)          # MADP-style plain sum
    assert ex1.value == pytest.approx(plain_opt, abs=1e-5)
    assert ex1.value == pytest.approx(_a0_values(m, 1.0).max(), abs=1e-9)
    dj = dp_jesp(m, 2, 0.9, restarts=5, seed=0)
    assert dj.value <= ex.value + 1e-9
    # the seed reported 28.5 (detached) and 0 (hybrid): no h = 2 policy has either value
    vals = np.concatenate([_a0_values(m, 0.9), _a0_values(m, 1.0)])
    assert np.abs(vals - (28.5 if name == "detached" else 0.0)).min() > 0.3


def test_madp_jesp_value_on_detached_is_a_nash_equilibrium(seed_models):
    """MADP's JESP reported 3.25 on detached h=2: the joint a_0 where two agents steer away.
    Check it is a local optimum of JESP (no agent's best response improves it)."""
    m = seed_models["detached"]
    trees = [np.zeros(5, dtype=np.int64) for _ in range(3)]
    trees[1][0] = trees[2][0] = 1
    pol = TreePolicy(2, tuple(trees))
    ev = evaluate_tree(m, pol, 1.0)
    assert ev.value_undiscounted == pytest.approx(3.25)
    for agent in range(3):
        _, v = best_response(m, pol, agent, 1.0)
        assert v == pytest.approx(3.25)


def test_detached_h3_exact_agrees_across_heuristics(seed_models):
    m = seed_models["detached"]
    vals = {}
    for heur in ("qbg", "qpomdp", "qmdp"):
        r = exact(m, 3, 0.9, restarts=1, seed=5, heuristic=heur)
        assert r.extras["optimal"]
        vals[heur] = r.value
    assert max(vals.values()) - min(vals.values()) < 1e-9
    assert vals["qbg"] == pytest.approx(60.6055, abs=1e-4)
    assert exact(m, 3, 1.0, restarts=1).value_undiscounted == pytest.approx(70.55, abs=1e-4)
    assert dp_jesp(m, 3, 0.9, restarts=3).value <= vals["qbg"] + 1e-9


def test_hybrid_h3_exact_is_proven_optimal(seed_models):
    # ~10 s: the 48 promising a_0 reach one stage-1 game (equal siblings skipped), closed
    # by the type-group branch and bound. From a single DP-JESP restart (62.4671, a worse
    # incumbent than the 10-restart 64.9134) the search itself finds and proves the optimum.
    m = seed_models["hybrid"]
    r = exact(m, 3, 0.9, restarts=1, seed=0)
    assert r.extras["optimal"] and r.extras["duplicate_children"] > 0
    assert r.value == pytest.approx(64.913364, abs=1e-5)
    assert r.value_undiscounted == pytest.approx(74.260344, abs=1e-5)
    assert r.extras["jesp_lower_bound"] < r.value - 1.0


def test_hybrid_h3_exact_says_what_it_knows_when_stopped(seed_models):
    m = seed_models["hybrid"]
    dj = dp_jesp(m, 3, 0.9, restarts=1, seed=0)
    with pytest.raises(SolverLimitError, match="upper bound") as err:
        exact(m, 3, 0.9, restarts=1, seed=0, bnb_nodes=5)
    bound = float(str(err.value).split("upper bound ")[1].split()[0])
    assert dj.value <= bound + 1e-9


def test_on_demand_transition_gives_the_dense_answers():
    from formation.decpomdp.builders import hybrid, hybrid_factored
    from formation.decpomdp.ondemand import from_factored
    dense, lazy = hybrid(2), from_factored(hybrid_factored(2))
    rng = np.random.default_rng(1)
    ja = rng.integers(0, dense.n_joint_actions, (4, 5))
    assert np.allclose(lazy.transition[ja], dense.transition[ja])
    V = np.arange(8.0) - 3.0
    blocks = np.concatenate([TV for _, TV in lazy.transition.contract_blocks(V)])
    assert np.allclose(blocks, dense.transition @ V, atol=1e-12)
    assert exact(lazy, 2, restarts=2).value == pytest.approx(exact(dense, 2, restarts=2).value, abs=1e-9)
    assert dp_jesp(lazy, 3, restarts=1).value == pytest.approx(dp_jesp(dense, 3, restarts=1).value, abs=1e-9)
    pol = random_tree_policy(dense, 3, rng)
    assert evaluate_tree(lazy, pol).value == pytest.approx(evaluate_tree(dense, pol).value, abs=1e-9)


def _extend(policy, model):
    """The same tree with one more (arbitrary, action 0) stage: with state-only rewards its
    value is the h-step value plus gamma^h E[R(s_h)], the reward one step past the horizon."""
    acts = []
    for i, a in enumerate(policy.actions):
        ext = np.zeros(n_histories(model.observation_sizes[i], policy.horizon + 1), dtype=np.int64)
        ext[:len(a)] = a
        acts.append(ext)
    return TreePolicy(policy.horizon + 1, tuple(acts))


def test_free_last_stage_is_settled_by_look_ahead_without_changing_the_value(seed_models):
    m = seed_models["hybrid"]
    res = exact(m, 2, 0.9, restarts=2)
    assert res.extras.get("last_stage", "").startswith("free")
    zeros = TreePolicy(2, tuple(np.concatenate([a[:1], np.zeros(len(a) - 1, dtype=np.int64)])
                                for a in res.policy.actions))
    assert evaluate_tree(m, zeros, 0.9).value == pytest.approx(res.value, abs=1e-9)
    assert evaluate_tree(m, _extend(res.policy, m), 0.9).value > \
        evaluate_tree(m, _extend(zeros, m), 0.9).value + 1e-6
    # the second-step actions now depend on the observation
    assert len(set(res.policy.actions[0][1:].tolist())) > 1


def test_branch_and_bound_cbg_equals_enumeration():
    from formation.decpomdp.solvers.exact import _CBG, _bnb_best
    rng = np.random.default_rng(9)
    for n, A, T in ((2, 3, 4), (3, 2, 3), (3, 3, 2)):
        types = np.stack(np.meshgrid(*[np.arange(T)] * n, indexing="ij"), -1).reshape(-1, n)
        U = rng.normal(size=(len(types), A ** n)) * rng.random((len(types), 1))
        v_enum, _ = _CBG(U, types, [T] * n, [A] * n).best()
        v_bnb, rules = _bnb_best(U, types, [T] * n, [A] * n, -np.inf)
        assert v_bnb == pytest.approx(v_enum, abs=1e-9)
        ja = sum(rules[j][types[:, j]] * A ** (n - 1 - j) for j in range(n))
        assert U[np.arange(len(U)), ja].sum() == pytest.approx(v_bnb, abs=1e-9)
        assert _bnb_best(U, types, [T] * n, [A] * n, v_enum + 1e-6) is None


def test_cbg_children_above_the_threshold_are_capped():
    """_CBG.above listed every decision rule above the threshold with no bound (Grid3x3corners
    at h = 4, no incumbent: more than 9 GB after 300 s). Now a SolverLimitError past
    ``limit``; below it the list is complete and sorted."""
    from formation.decpomdp.solvers.exact import _CBG
    rng = np.random.default_rng(3)
    n, A, T = 2, 3, 3
    types = np.stack(np.meshgrid(*[np.arange(T)] * n, indexing="ij"), -1).reshape(-1, n)
    U = rng.normal(size=(len(types), A ** n))
    cbg = _CBG(U, types, [T] * n, [A] * n)
    everything = cbg.above(-np.inf, limit=A ** (n * T))
    assert len(everything) == A ** (n * T)                       # 729 joint rules, all kept
    assert [v for v, _ in everything] == sorted((v for v, _ in everything), reverse=True)
    best_v, _ = cbg.best()
    assert everything[0][0] == pytest.approx(best_v)
    with pytest.raises(SolverLimitError, match="100 children"):
        cbg.above(-np.inf, limit=100)
    assert len(cbg.above(everything[50][0], limit=100)) == 50     # under the cap: unaffected


def test_exact_on_grid3x3corners_h4_stops_at_the_children_limit():
    m = load("Grid3x3corners")
    with pytest.raises(SolverLimitError, match="children a search node may keep") as err:
        exact(m, 4)
    # DP-JESP is beyond its limits there too: said in words, not "DP-JESP incumbent None"
    assert "DP-JESP gave no incumbent" in str(err.value) and "None" not in str(err.value)


def test_exact_box_pushing_h4_keeps_its_million_children():
    """boxPushingUAI07 h = 4 expands a node with 4^10 = 1,048,576 children: the children cap
    must not cut it off (literature optimum 98.59). Held as arrays: ~0.2 GB instead of ~0.8 GB."""
    res = exact(load("boxPushingUAI07"), 4, restarts=2)
    assert res.value == pytest.approx(98.5936132, abs=1e-6)
    assert res.extras["optimal"] is True


def test_exact_time_limit_before_any_policy_is_a_limit_error():
    """boxPushingUAI07 h = 4: DP-JESP is beyond its limits (no incumbent), and a time limit
    that runs out before the first leaf left best_policy None: a TypeError traceback."""
    with pytest.raises(SolverLimitError, match="before the exact search found any policy") as info:
        exact(load("boxPushingUAI07"), 4, restarts=1, time_limit_s=0.01)
    assert info.value.field == "time-limit"


def test_exact_time_limit_also_stops_inside_a_bayesian_game():
    """dectiger h = 6: the deadline was checked only between a node's children, and one
    last-stage game enumerates 2.1 million decision rules (~15 s), so --time-limit 2 ran 20 s.
    It now also stops between the game's batches, keeping the incumbent and the root bound."""
    started = time.perf_counter()
    res = exact(load("dectiger"), 6, restarts=1, time_limit_s=2.0)
    elapsed_s = time.perf_counter() - started
    assert elapsed_s < 6.0, elapsed_s
    assert res.extras["optimal"] is False
    assert res.extras["upper_bound"] == pytest.approx(19.124571, abs=1e-5)
    assert res.value <= 10.381625 + 1e-9


def test_exact_time_limit_also_bounds_its_dp_jesp_incumbent():
    """The incumbent's restarts ignored the time limit (hybrid N = 4, h = 3, --time-limit 20:
    70 s of DP-JESP, 76 s in all). Past the deadline no further restart starts, so a limit
    that is already over leaves exactly the first restart's incumbent (Grid3x3corners h = 3:
    0.0 from one restart, 0.1332 from ten)."""
    m = load("Grid3x3corners")
    one = dp_jesp(m, 3, restarts=1, seed=0).value
    assert one < dp_jesp(m, 3, restarts=10, seed=0).value
    res = exact(m, 3, restarts=10, seed=0, time_limit_s=1e-9)
    assert res.extras["jesp_lower_bound"] == one
    assert res.extras["optimal"] is False and res.value == pytest.approx(one)


def test_horizon_check_counts_tree_nodes_also_for_one_observation():
    """An agent with one observation has h tree nodes, not o^(h-1): h = 20 must pass (the
    first version of the check compared h with log(limit) and refused it)."""
    from formation.decpomdp.solvers.base import check_horizon
    m = dectiger()
    one = DecPOMDP("one-obs", m.agent_names, m.state_names, m.action_names,
                   (("o",), ("o",)), 0.9, m.initial_belief, m.transition,
                   np.ones((1, 2, 1)), m.reward).validate()
    assert check_horizon(one, 20, "x") == 20
    assert check_horizon(one, 10_000_000, "x") == 10_000_000
    with pytest.raises(SolverLimitError, match="more than 10,000,000 nodes"):
        check_horizon(one, 10_000_001, "x")
    assert check_horizon(m, 23, "x") == 23                   # 2^23 - 1 nodes
    for h in (24, 10**20):
        with pytest.raises(SolverLimitError, match=f"horizon {h} is too long"):
            check_horizon(m, h, "x")
    for bad in (0, -3, 2.5, True):
        with pytest.raises(SolverLimitError):
            check_horizon(m, bad, "x")
    # without information listening (-2) is best: opening a door alone costs -46, together -15
    assert exact(one, 20, restarts=1).value == pytest.approx(sum(-2 * 0.9 ** t for t in range(20)))
