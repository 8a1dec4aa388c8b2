"""Omniscient observer: the true global state (formation/control/observer.py)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from formation.control.observer import detached_state, global_state, hybrid_state

EPS = dict(eps_d_m=5.0, eps_p_m=10.0, eps_r_m=30.0, eps_c_m=100.0)
MAIN = [(-20.0, -20.0, -100.0), (20.0, 0.0, -100.0), (-20.0, 20.0, -100.0)]
ALT = [(-20.0, 20.0, -100.0), (20.0, 0.0, -100.0), (-20.0, -20.0, -100.0)]
REF = (0.0, 0.0, -100.0)


def state(pos, main=MAIN, alt=ALT, hears=None, **eps):
    e = dict(EPS, **eps)
    return hybrid_state(pos, main, alt, REF, hears=hears, **e).state


def shift(points, dn=0.0, de=0.0):
    return [(p[0] + dn, p[1] + de, p[2]) for p in points]


def test_formation_states():
    assert state(shift(MAIN, 1.0)) == 3
    # Agent 2's alternative point equals its main one: 3 wins over 4 when both hold.
    assert state(MAIN) == 3
    alt_only = [ALT[0], (21.0, 0.0, -100.0), ALT[2]]
    assert state(alt_only, main=[MAIN[0], (40.0, 0.0, -100.0), MAIN[2]]) == 4


def test_inside_and_outside_eps_r_nearer_main_or_alt():
    near_main = shift(MAIN, 6.0)          # all within eps_r, off the points by 6 m
    assert state(near_main) == 1
    near_alt = shift(ALT, 6.0)
    assert state(near_alt, main=[MAIN[0], (40.0, 0.0, -100.0), MAIN[2]]) == 2
    out_main = [MAIN[0], (60.0, 0.0, -100.0), MAIN[2]]   # agent 2 beyond eps_r
    assert state(out_main) == 5
    out_alt = [ALT[0], (60.0, 0.0, -100.0), ALT[2]]
    assert state(out_alt) == 6


def test_collision_danger_beats_formation_states():
    pos = [MAIN[0], (20.0, 0.0, -100.0), (14.0, 0.0, -100.0)]
    assert state(pos) == 0


def test_lost_contact_has_top_priority():
    pos = [MAIN[0], MAIN[1], (-20.0, 500.0, -100.0)]   # agent 3 out of everyone's range
    assert state(pos) == 7
    # Who-hears-whom given explicitly overrides range.
    assert state(MAIN, hears=[{1}, {0}, set()]) == 7
    assert state(MAIN, hears=[{1, 2}, {0}, {0}]) == 3
    # Collision and isolation at once: 7 (Algorithm 2's order).
    pos = [MAIN[0], (20.0, 0.0, -100.0), (14.0, 0.0, -100.0)]
    assert state(pos, hears=[set(), {2}, {1}]) == 7


def test_global_state_entry_point_uses_agent_ids():
    ids = (4, 7, 9)
    margins = SimpleNamespace(**EPS)
    s = global_state(true_positions=dict(zip(ids, MAIN)), main_points=dict(zip(ids, MAIN)),
                     alt_points=dict(zip(ids, ALT)), reference_ned_m=REF, margins=margins,
                     hears={4: {7, 9}, 7: {4}, 9: {4}})
    assert s == 3
    s = global_state(true_positions=dict(zip(ids, MAIN)), main_points=dict(zip(ids, MAIN)),
                     alt_points=dict(zip(ids, ALT)), reference_ned_m=REF, margins=margins,
                     hears={4: {7}, 7: {4}, 9: set()})
    assert s == 7


def test_detached_states():
    e = dict(eps_d_m=10.0, eps_p_m=10.0, eps_c_m=100.0)
    assert detached_state(MAIN, MAIN, **e).state == 1
    assert detached_state(shift(MAIN, 15.0), MAIN, **e).state == 2
    pos = [MAIN[0], (20.0, 0.0, -100.0), (14.0, 0.0, -100.0)]
    assert detached_state(pos, MAIN, **e).state == 0
    assert detached_state([MAIN[0], MAIN[1], (0.0, 900.0, -100.0)], MAIN, **e).state == 3
    # Formation by the nearest point of F: agents 1 and 3 swapped still count as formed.
    swapped = [MAIN[2], MAIN[1], MAIN[0]]
    r = detached_state(swapped, MAIN, **e)
    assert r.state == 1 and r.max_nearest_point_m == pytest.approx(0.0)
    assert r.max_main_error_m == pytest.approx(40.0)


def _hybrid_state_by_definition(pos, main, alt, ref, *, eps_d_m, eps_p_m, eps_r_m, eps_c_m,
                                hears):
    """The state and figures spelled out with the builtins, term by term (the oracle for the
    single-loop implementation)."""
    import math

    n = len(pos)
    heard = [any(j != i for j in hears[i]) for i in range(n)]
    sep = min((math.dist(pos[i], pos[j]) for i in range(n) for j in range(i + 1, n)),
              default=math.inf)
    main_err = [math.dist(p, q) for p, q in zip(pos, main)]
    alt_err = [math.dist(p, q) for p, q in zip(pos, alt)]
    isolated = sum(1 for h in heard if not h)
    if n >= 2 and isolated:
        s = 7
    elif sep <= eps_p_m:
        s = 0
    elif max(main_err, default=0.0) <= eps_d_m:
        s = 3
    elif max(alt_err, default=0.0) <= eps_d_m:
        s = 4
    else:
        nearer_main = sum(main_err) <= sum(alt_err)
        if any(math.dist(p, ref) > eps_r_m for p in pos):
            s = 5 if nearer_main else 6
        else:
            s = 1 if nearer_main else 2
    return (s, sep, max(main_err, default=0.0), max(alt_err, default=0.0),
            max((min(a, b) for a, b in zip(main_err, alt_err)), default=0.0), isolated)


def test_hybrid_state_equals_its_definition_on_random_fleets():
    import random

    rng = random.Random(5)
    states = set()
    for _ in range(3000):
        n = rng.randint(1, 5)
        spread = rng.choice([3.0, 12.0, 40.0])

        def pt():
            return (rng.uniform(-spread, spread), rng.uniform(-spread, spread),
                    -100.0 + rng.uniform(-3.0, 3.0))

        pos = [pt() for _ in range(n)]
        main = [pt() for _ in range(n)]
        alt = [main[i] if rng.random() < 0.2 else pt() for i in range(n)]
        hears = [[j for j in range(n) if j != i and rng.random() < 0.9] for i in range(n)]
        got = hybrid_state(pos, main, alt, REF, hears=hears, **EPS)
        want = _hybrid_state_by_definition(pos, main, alt, REF, hears=hears, **EPS)
        assert (got.state, got.min_separation_m, got.max_main_error_m, got.max_alt_error_m,
                got.max_nearest_point_m, got.isolated_agents) == want
        states.add(got.state)
    assert states == set(range(8))  # every state was reached


def test_heard_flags_stand_for_hears():
    """``heard`` (does each agent hear anyone) gives the state that ``hears`` gives, also for
    ids of agents no longer flying, which do not count as heard."""
    import random

    rng = random.Random(8)
    m = SimpleNamespace(**EPS)
    for _ in range(500):
        ids = rng.sample(range(1, 9), 3)
        pos = {a: (rng.uniform(-40, 40), rng.uniform(-40, 40), -100.0) for a in ids}
        main = dict(zip(ids, MAIN))
        alt = dict(zip(ids, ALT))
        hears = {a: [b for b in ids + [99] if b != a and rng.random() < 0.6] for a in ids}
        heard = {a: any(b in pos for b in hears[a]) for a in ids}
        kw = dict(true_positions=pos, main_points=main, alt_points=alt, reference_ned_m=REF,
                  margins=m)
        assert global_state(**kw, heard=heard) == global_state(**kw, hears=hears)
    with pytest.raises(ValueError):
        hybrid_state(MAIN, MAIN, ALT, REF, heard=[True], **EPS)
