"""Best stationary decentralised policy over the infinite discounted horizon.

A stationary policy maps each agent's last observation to an action (what the flight
controller executes step after step); the first step has no observation and uses a designated
initial joint action, chosen optimally here (any joint action is realisable at t = 0 because
nobody has observed anything yet). With ``initial="prior"`` there is no initial action: the map
is applied to a prior observation drawn from O(.|s_0) (action-independent O only), which is
what a controller that starts with a measurement does.

Search: exact enumeration of every joint map when there are at most ``enumerate_limit`` of
them; otherwise coordinate ascent (change one agent's action for one observation at a time,
keeping the best move, until no single change improves) from ``restarts`` seeded random
starts -- a local optimum, reported as such (``extras["exhaustive"] = False``).

Every candidate is valued exactly: the linear system of ``evaluate_stationary`` solved for the
map, then one step of look-ahead gives the value of every initial joint action at once.
"""

from __future__ import annotations

import math
import time

import numpy as np

from formation.decpomdp.evaluate import StationaryPolicy, joint_component_table, joint_strides
from formation.decpomdp.model import DecPOMDP
from formation.decpomdp.ondemand import transition_times
from formation.decpomdp.solvers.base import (Progress, SolverInterrupted, SolverResult, Stop, finish,
                                            resolve_discount, stopped)
from formation.errors import ConfigError

ENUMERATE_LIMIT = 20_000
VALUER_LIMIT = 20_000_000   # doubles in the per-initial-action look-ahead table


class _Valuer:
    """Value of a joint map for every initial joint action (or for the prior observation)."""

    def __init__(self, model: DecPOMDP, g: float):
        self.m, self.g = model, g
        self.comps = joint_component_table(model.observation_sizes)
        self.astr = joint_strides(model.action_sizes)
        self.R = model.reward if model.reward.shape[1] > 1 else \
            np.broadcast_to(model.reward, (model.n_states, model.n_joint_actions))
        JA = model.n_joint_actions
        self.T = model.transition if model.transition.shape[0] > 1 else \
            np.broadcast_to(model.transition, (JA,) + model.transition.shape[1:])
        self.Tb0 = transition_times(model, model.initial_belief[None, :])[:, 0, :]   # (JA, S')
        self.Rb0 = model.initial_belief @ self.R                           # (JA,)
        self.indep_O = model.observation.shape[0] == 1

    def joint_actions(self, maps) -> np.ndarray:
        ja = np.zeros(self.m.n_joint_observations, dtype=np.int64)
        for i, mp in enumerate(maps):
            ja += mp[self.comps[:, i]] * self.astr[i]
        return ja

    def values(self, maps) -> tuple[np.ndarray, float | None]:
        """(value of each initial joint action, value with a prior observation or None)."""
        m, g, S = self.m, self.g, self.m.n_states
        ja = self.joint_actions(maps)
        if self.indep_O:
            O = m.observation[0]                                  # (S, JO)
            r = (O * self.R[:, ja]).sum(axis=1)
            M = np.einsum("so,osz->sz", O, self.T[ja])
            Y = np.linalg.solve(np.eye(S) - g * M, r)             # value on entering s
            return self.Rb0 + g * (self.Tb0 @ Y), float(m.initial_belief @ Y)
        used, inv = np.unique(ja, return_inverse=True)
        inv = inv.reshape(-1)
        K = len(used)
        Ou = m.observation[used]                                  # (K, S, JO)
        P = np.zeros((K, S, K))
        np.add.at(P.transpose(2, 0, 1), inv, Ou.transpose(2, 0, 1))
        # rows (k, s), columns (k', s'): T(s'|s, u_k) P(next joint action u_k' | u_k, s')
        A = np.einsum("ksz,kzl->kslz", self.T[used], P).reshape(K * S, K * S)
        r = self.R[:, used].T.reshape(-1)
        W = np.linalg.solve(np.eye(K * S) - g * A, r).reshape(K, S)
        cont = np.einsum("azo,zo->az", m.observation, W[inv].T)   # sum_jo O(jo|a,s') W(s', ja(jo))
        return self.Rb0 + g * np.einsum("az,az->a", self.Tb0, cont), None


def stationary(model: DecPOMDP, discount: float | None = None, restarts: int = 10, seed: int = 0,
               initial: str = "optimise", enumerate_limit: int = ENUMERATE_LIMIT,
               stop: Stop | None = None, progress: Progress | None = None) -> SolverResult:
    """``stop`` set (a Ctrl-C's :class:`~formation.signals.StopFlag`): the enumeration ends
    there (``exhaustive`` is then False, ``evaluations`` says how many maps were valued), or no
    further restart starts and the one under way is dropped; :class:`SolverInterrupted` when
    nothing was kept. ``progress`` is told of the enumeration and of each restart."""
    started = time.perf_counter()
    g = resolve_discount(model, discount)
    if g >= 1.0:
        # an override is the user's own: "recycling has 1.0; pass --discount" answered
        # --discount 1 on a file whose discount is 0.9
        origin = (f"({model.name} has {g}); pass --discount" if discount is None
                  else f"(the discount given is {g})")
        raise ConfigError(f"the infinite-horizon stationary policy needs a discount < 1 "
                          f"{origin}", field="discount")
    if initial not in ("optimise", "prior"):
        raise ConfigError(f"initial must be 'optimise' or 'prior', not {initial!r}", field="initial")
    if initial == "prior" and model.observation.shape[0] != 1:
        raise ConfigError("initial='prior' needs an action-independent observation model",
                          field="initial")
    if model.n_joint_actions * model.n_states > VALUER_LIMIT:
        raise ConfigError(f"the stationary solver's look-ahead over {model.n_joint_actions:,} initial "
                          f"joint actions x {model.n_states} states exceeds {VALUER_LIMIT:,} doubles",
                          field="solver")
    val = _Valuer(model, g)
    asz, osz, n = model.action_sizes, model.observation_sizes, model.n_agents

    def score(maps) -> tuple[float, int | None]:
        per_a0, prior = val.values(maps)
        if initial == "prior":
            return prior, None
        a0 = int(per_a0.argmax())
        return float(per_a0[a0]), a0

    count = math.prod(a ** o for a, o in zip(asz, osz))
    enumerated = exhaustive = count <= enumerate_limit
    evaluations = 0
    best_v, best_maps, best_a0 = -math.inf, None, None
    done = 0   # restarts finished
    total = max(1, restarts)

    def tell(what: str) -> None:
        if progress is not None:
            progress(f"stationary: {what}, best "
                     + ("n/a" if best_maps is None else f"{best_v:.6g}"))

    if enumerated:
        digits = [asz[i] for i in range(n) for _ in range(osz[i])]
        offs = np.concatenate([[0], np.cumsum(osz)]).astype(int)
        for c in range(count):
            if stopped(stop):
                exhaustive = False   # not every map was valued: say so, as a local search does
                break
            if c % 500 == 0:
                tell(f"{c:,}/{count:,} joint maps")
            d, rem = [0] * len(digits), c
            for k in range(len(digits) - 1, -1, -1):
                d[k] = rem % digits[k]
                rem //= digits[k]
            maps = [np.array(d[offs[i]:offs[i + 1]], dtype=np.int64) for i in range(n)]
            v, a0 = score(maps)
            evaluations += 1
            if v > best_v:
                best_v, best_maps, best_a0 = v, maps, a0
    else:
        rng = np.random.default_rng(seed)
        for k in range(total):
            if stopped(stop):
                break
            tell(f"restart {k + 1}/{total}")
            maps = [rng.integers(0, asz[i], osz[i]) for i in range(n)]
            v, a0 = score(maps)
            evaluations += 1
            improved, cut = True, False
            while improved and not cut:
                improved = False
                for i in range(n):
                    for o in range(osz[i]):
                        if stopped(stop):
                            cut = True
                            break
                        keep = maps[i][o]
                        for a in range(asz[i]):
                            if a == keep:
                                continue
                            maps[i][o] = a
                            v2, a02 = score(maps)
                            evaluations += 1
                            if v2 > v + 1e-10 * max(1.0, abs(v)):
                                v, a0, keep, improved = v2, a02, a, True
                        maps[i][o] = keep
            if cut:
                break   # not a local optimum: dropped
            done += 1
            if v > best_v:
                best_v, best_maps, best_a0 = v, [mp.copy() for mp in maps], a0
    if best_maps is None:
        raise SolverInterrupted("the stationary solver was stopped before "
                                + ("it had valued a map" if enumerated
                                   else "its first restart finished"))
    init = None
    if best_a0 is not None:
        init = tuple(int(x) for x in (best_a0 // joint_strides(asz)) % np.asarray(asz))
    policy = StationaryPolicy(tuple(best_maps), init)
    return finish(model, policy, "stationary", started, g, exhaustive=exhaustive,
                  evaluations=evaluations,
                  restarts=None if enumerated else done,
                  seed=None if enumerated else seed, initial=initial)
