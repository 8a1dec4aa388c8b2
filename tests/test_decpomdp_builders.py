"""The seed's detached and hybrid Dec-POMDP builders."""

from __future__ import annotations

import time
from math import comb

import numpy as np
import pytest

from formation.decpomdp import builders as B
from formation.decpomdp.model import joint_components, joint_index
from formation.errors import ModelError

SEED_DETACHED_INDEX_CLASS = {0: 0, 1: 1, 2: 1, 4: 1, 3: 2, 5: 2, 6: 2, 7: 3}


def _rows_are_distributions(tensor):
    assert (tensor >= 0).all()
    assert np.abs(tensor.sum(axis=-1) - 1).max() < 1e-12


def _h2_first_action_value(model, gamma):
    """With R = R(s), h = 2: V = b0.R + gamma * max_a b0 T_a R (the second action is moot)."""
    r = model.reward[:, 0]
    b0 = model.initial_belief
    return b0 @ r + gamma * ((b0 @ model.transition) @ r).max()


# ------------------------------------------------------------------ detached
@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_detached_sizes_and_rows(n):
    m = B.detached(n)
    assert m.action_sizes == (2,) * n and m.observation_sizes == (4,) * n
    assert m.transition.shape == (2 ** n, 4, 4)
    assert m.observation.shape == (1, 4, 4 ** n) and m.reward.shape == (4, 1)
    _rows_are_distributions(m.transition)
    _rows_are_distributions(m.observation)
    assert m.discount == 0.9 and np.allclose(m.initial_belief, 0.25)
    assert m.reward[:, 0].tolist() == [-20, 50, 5, -10]


def test_detached_matches_seed_appendix_for_three_agents():
    m = B.detached(3)
    for seed_index, cls in SEED_DETACHED_INDEX_CLASS.items():
        a1, a2, a3 = seed_index & 1, (seed_index >> 1) & 1, (seed_index >> 2) & 1
        ja = joint_index([a1, a2, a3], m.action_sizes)       # seed agent 1 = our agent 0
        assert np.array_equal(m.T(ja), B.DETACHED_T[cls]), seed_index
    assert m.T(0)[0].tolist() == [0.6, 0.4, 0, 0] and m.T(7)[0].tolist() == [0.2, 0, 0.8, 0]


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_detached_transition_depends_on_count_only(n):
    m = B.detached(n)
    for ja in range(m.n_joint_actions):
        k = sum(joint_components(ja, m.action_sizes))
        assert np.array_equal(m.T(ja), B.DETACHED_T[B.detached_class(k, n)])
    assert [B.detached_class(k, 4) for k in range(5)] == [0, 1, 1, 2, 3]
    assert [B.detached_class(k, 2) for k in range(3)] == [0, 1, 3]


def test_detached_observation_counts():
    O = B.detached(3).O(0)
    assert (O[0] > 0).sum() == 10 and np.allclose(O[0][O[0] > 0], 0.1)
    assert (O[3] > 0).sum() == 37 and np.allclose(O[3][O[3] > 0], 1 / 37)
    sizes = (4, 4, 4)
    assert O[1, joint_index([1, 1, 1], sizes)] == 1 and O[2, joint_index([2, 2, 2], sizes)] == 1
    assert O[0, joint_index([0, 0, 3], sizes)] > 0 and O[0, joint_index([0, 1, 3], sizes)] == 0
    for n in (2, 4, 5):
        O = B.detached(n).O(0)
        assert (O[3] > 0).sum() == 4 ** n - 3 ** n
        assert (O[0] > 0).sum() == 4 ** n - 3 ** n - n * 3 ** (n - 1)


def test_detached_seed_figure():
    # MADP's brute force (undiscounted) on the detached model, h = 2: 31.5
    assert _h2_first_action_value(B.detached(3), 1.0) == pytest.approx(31.5)


def test_detached_bad_agent_count():
    for bad in (1, 0, 2.5, "3", True):
        with pytest.raises(ModelError, match="n_agents"):
            B.detached(bad)


# ------------------------------------------------------------------ hybrid: actions, T
def test_action_index_order():
    assert B.hybrid_action_index(-1, -1, -1) == 0 and B.hybrid_action_index(0, 0, 0) == 13
    assert B.hybrid_action_index(1, 1, 1) == 26 and B.hybrid_action_index(1, -1, 0) == 19
    for i in range(27):
        assert B.hybrid_action_index(*B.hybrid_action_components(i)) == i
    assert B.HYBRID_ACTIONS[13] == "v0w0d0" and B.HYBRID_ACTIONS[19] == "vpwmd0"
    with pytest.raises(ModelError):
        B.hybrid_action_index(2, 0, 0)


def test_appendix_matrices_are_stochastic_and_symmetric():
    for role in B.ROLE_MATRICES:
        for comp in role.values():
            for mat in comp.values():
                _rows_are_distributions(mat)
    r1, r2, r3 = B.ROLE_MATRICES
    assert r2["v"][-1] is r1["v"][1] and r2["v"][1] is r1["v"][-1]
    assert r3["v"] == r1["v"]
    assert r2["w"][1] is r2["w"][-1]
    assert r3["w"][-1] is r1["w"][1] and r3["w"][1] is r1["w"][-1]
    assert np.allclose(r1["v"][0], 0.8 * np.eye(8) + 0.2 / 7 * (1 - np.eye(8)))


def test_per_agent_matrix_is_normalised_hadamard_product():
    mats = B.hybrid_agent_matrices(0)
    v, w, d = 1, -1, 0
    raw = B.T_V1_PLUS * B.T_W1_MINUS * B.T_ZERO
    assert np.allclose(mats[B.hybrid_action_index(v, w, d)], raw / raw.sum(1, keepdims=True))


@pytest.mark.parametrize("n", [2, 3])
def test_hybrid_sizes_rows_and_joint_product(n):
    m = B.hybrid(n)
    assert m.action_sizes == (27,) * n and m.observation_sizes == (8,) * n
    assert m.transition.shape == (27 ** n, 8, 8) and m.observation.shape == (1, 8, 8 ** n)
    _rows_are_distributions(m.transition)
    _rows_are_distributions(m.observation)
    rng = np.random.default_rng(7)
    for ja in rng.integers(0, m.n_joint_actions, 20):
        comps = joint_components(int(ja), m.action_sizes)
        prod = np.ones((8, 8))
        for i, a in enumerate(comps):
            prod = prod * B.hybrid_agent_matrices(B.seed_role(i))[a]
        assert np.allclose(m.T(int(ja)), prod / prod.sum(1, keepdims=True))
    assert m.metadata["zero_rows_found"] == 0
    assert m.reward[:, 0].tolist() == [-100, 50, 20, 100, 40, 80, 20, -80]
    assert m.discount == 0.9 and np.allclose(m.initial_belief, 1 / 8)


def test_hybrid_mirror_symmetry_of_wing_agents():
    """Seed agents 1 and 3 are mirror images in alpha_w: T(a1, a2, a3) = T(m(a3), a2, m(a1))."""
    m = B.hybrid(3)

    def mirror(a):
        v, w, d = B.hybrid_action_components(a)
        return B.hybrid_action_index(v, -w, d)

    rng = np.random.default_rng(3)
    for a1, a2, a3 in rng.integers(0, 27, (50, 3)).tolist():
        left = m.T(joint_index([a1, a2, a3], m.action_sizes))
        right = m.T(joint_index([mirror(a3), a2, mirror(a1)], m.action_sizes))
        assert np.allclose(left, right)


def test_hybrid_three_agents_is_fast():
    start = time.perf_counter()
    m = B.hybrid(3)
    assert time.perf_counter() - start < 1.0     # ~35 ms measured
    assert m.transition.nbytes == 19683 * 64 * 8


def test_hybrid_seed_figure():
    # MADP's DP-JESP (undiscounted sum) on the hybrid model, h = 2: 35.5953
    assert _h2_first_action_value(B.hybrid(3), 1.0) == pytest.approx(35.5953, abs=5e-5)


def test_hybrid_large_n_factored():
    f4 = B.hybrid_factored(4)
    assert f4.factored.n_joint_actions == 27 ** 4 and f4.observation.shape == (1, 8, 8 ** 4)
    assert f4.metadata["zero_rows_found"] == 0
    f5 = B.hybrid_factored(5)
    assert f5.factored.n_joint_actions == 27 ** 5 and f5.metadata["seed_roles"] == [1, 2, 3, 1, 2]
    _rows_are_distributions(f5.observation)
    batch = f5.factored.batch([0, 27 ** 5 - 1, 1234567])
    assert batch.shape == (3, 8, 8)
    _rows_are_distributions(batch)
    with pytest.raises(ModelError, match=r"6\.84 GiB"):
        B.hybrid(5)
    with pytest.raises(ModelError, match="GiB"):
        B.hybrid(4, max_bytes=100 * 2**20)


def test_factored_batch_matches_dense():
    m = B.hybrid(2)
    f = m.metadata["factored"]
    ja = np.arange(0, 729, 17)
    assert np.allclose(f.batch(ja), m.transition[ja])
    assert np.allclose(f.matrix(5), m.T(5))
    with pytest.raises(ModelError, match="outside"):
        f.batch([729])


# ------------------------------------------------------------------ zero rows
def _disjoint_factors(rule):
    a = np.zeros((2, 3, 3))
    a[0] = np.eye(3)
    a[1] = [[0, 1, 0], [0, 1, 0], [0, 0, 1]]
    b = np.zeros((1, 3, 3))
    b[0] = [[0, 0, 1], [0, 1, 0], [0, 0, 1]]
    return B.FactoredTransition((a, b), zero_rows=rule)


def test_zero_rows_counted_and_rules_applied():
    f = _disjoint_factors("error")
    # ja 0: rows 0 (e0 * e2 = 0) zero; ja 1: row 0 (e1 * e2 = 0) zero -> 2 zero rows
    assert f.count_zero_rows() == 2
    with pytest.raises(ModelError, match="all zeros"):
        f.dense()
    stay = _disjoint_factors("stay").dense()
    assert stay[0, 0].tolist() == [1, 0, 0] and stay[1, 0].tolist() == [1, 0, 0]
    uniform = _disjoint_factors("uniform").dense()
    assert np.allclose(uniform[0, 0], 1 / 3)
    assert stay[0, 2].tolist() == [0, 0, 1]
    with pytest.raises(ModelError, match="zero_rows"):
        B.FactoredTransition(f.agent_matrices, zero_rows="drop")


@pytest.mark.parametrize("n", [2, 3])
def test_zero_row_count_agrees_with_dense(n):
    f = B.hybrid_factored(n).factored
    raw = f.agent_matrices[0]
    for m in f.agent_matrices[1:]:
        raw = (raw[:, None] * m[None]).reshape(-1, 8, 8)
    assert f.count_zero_rows() == int((raw.sum(-1) == 0).sum()) == 0


# ------------------------------------------------------------------ hybrid: observations
ACCURACY = {0: (0.9, 0.09, 0.01), 1: (0.8, 0.15, 0.05), 4: (0.8, 0.15, 0.05),
            5: (0.7, 0.2, 0.1), 6: (0.7, 0.2, 0.1), 7: (0.85, 0.1, 0.05)}


def test_seed_accuracy_sums_to_one():
    # so "nobody right" gets probability 0
    assert np.allclose(B.HYBRID_ACCURACY.sum(axis=1), 1)


@pytest.mark.parametrize("s", sorted(ACCURACY))
def test_hybrid_observation_classes_three_agents(s):
    O = B.hybrid(3).O(0)[s]
    sizes = (8, 8, 8)
    comps = np.array([joint_components(jo, sizes) for jo in range(512)])
    n_right = (comps == s).sum(axis=1)
    p_all, p_two, p_one = ACCURACY[s]
    assert O[n_right == 3].sum() == pytest.approx(p_all)
    assert O[n_right == 2].sum() == pytest.approx(p_two)
    assert O[n_right == 1].sum() == pytest.approx(p_one)
    assert O[n_right == 0].sum() == 0
    # uniform wrong rule: every joint observation in a class is equally likely
    assert np.allclose(O[n_right == 2], p_two / (3 * 7))
    assert np.allclose(O[n_right == 1], p_one / (3 * 49))


@pytest.mark.parametrize("n", [2, 4])
def test_hybrid_observation_generalisation(n):
    O = B.hybrid_factored(n).observation[0]
    comps = np.indices((8,) * n).reshape(n, -1).T
    for s in range(8):
        wrong = (comps != s).sum(axis=1)
        for w, p in enumerate(B.HYBRID_ACCURACY[s]):
            assert O[s][wrong == w].sum() == pytest.approx(p)
            assert np.allclose(O[s][wrong == w], p / (comb(n, w) * 7 ** w))
        assert O[s][wrong >= 3].sum() == pytest.approx(0)


def test_wrong_observation_is_a_parameter():
    q = np.zeros((8, 8))
    for s in range(8):
        q[s, (s + 1) % 8] = 1.0       # a wrong agent always sees the "next" state
    m = B.hybrid(2, wrong_observation=q)
    assert m.metadata["wrong_observation"] == "matrix"
    O = m.O(0)
    sizes = (8, 8)
    assert O[0, joint_index([0, 0], sizes)] == pytest.approx(0.9)
    assert O[0, joint_index([0, 1], sizes)] == pytest.approx(0.09 / 2)
    assert O[0, joint_index([0, 2], sizes)] == 0
    assert O[0, joint_index([1, 1], sizes)] == pytest.approx(0.01)
    assert B.hybrid(2).metadata["wrong_observation"] == "uniform"
    assert "uniform over the other 7" in B.hybrid(2).metadata["description"]
    with pytest.raises(ModelError, match="zero diagonal"):
        B.hybrid(2, wrong_observation=np.full((8, 8), 1 / 8))
    with pytest.raises(ModelError, match="wrong_observation"):
        B.hybrid(2, wrong_observation="nearest")


def test_accuracy_left_over_goes_to_three_or_more_wrong():
    acc = B.HYBRID_ACCURACY.copy()
    acc[0] = [0.5, 0.2, 0.1]          # 0.2 left
    O = B.hybrid_observation(4, accuracy=acc)[0, 0]
    comps = np.indices((8,) * 4).reshape(4, -1).T
    wrong = (comps != 0).sum(axis=1)
    assert O[wrong >= 3].sum() == pytest.approx(0.2)
    assert O.sum() == pytest.approx(1)
    with pytest.raises(ModelError, match="impossible with 2 agents"):
        B.hybrid_observation(2, accuracy=acc)


@pytest.mark.parametrize("make,n", [
    (B.detached, 12), (B.detached, 30), (B.detached, 10**6),
    (B.hybrid_factored, 9), (B.hybrid_observation, 100),
])
def test_builders_refuse_too_many_agents_before_allocating(make, n):
    """detached(12) was a MemoryError traceback (4^12 x 12 components), 30+ agents a numpy
    '64 dimensions' ValueError, 10^6 agents a 4,300-digit formatting ValueError."""
    with pytest.raises(ModelError, match=f"^.*{n} agents: the .* joint .* would need") as info:
        make(n)
    assert info.value.field == "n_agents"


def test_cli_too_many_agents_is_one_line_exit_2(tmp_path):
    from conftest import run_cli
    out = tmp_path / "p.json"
    proc = run_cli(["solve", "detached", "--agents", "12", "--horizon", "2", "--solver",
                    "dp-jesp", "--out", str(out)], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    assert len(proc.stderr.strip().splitlines()) == 1
    assert "n_agents: 12 agents: the 16,777,216 joint observations" in proc.stderr
    assert not out.exists()
