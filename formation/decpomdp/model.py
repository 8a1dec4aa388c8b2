"""A finite Dec-POMDP that keeps its factored structure.

Joint indices use MADP's mixed radix with agent 0 most significant: for action counts
(A_0, ..., A_{n-1}) the joint action (a_0, ..., a_{n-1}) has index
((a_0 * A_1 + a_1) * A_2 + a_2) ... . The same holds for joint observations.

Tensors:
- ``transition[ja, s, s2]`` = T(s2 | s, ja), shape (JA, S, S), or (1, S, S) when the
  transition does not depend on the action (broadcast over ja).
- ``observation[ja, s2, jo]`` = O(jo | ja, s2), shape (JA, S, JO), or (1, S, JO) when the
  observation does not depend on the action (the seed's models: otherwise the hybrid model's
  O alone would be 19,683 x 8 x 512 doubles).
- ``reward[s, ja]`` = R(s, ja), shape (S, JA), or (S, 1) when rewards depend on the state only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import Sequence

import numpy as np

from formation.errors import ModelError

PROB_TOL = 1e-9


def joint_index(components: Sequence[int], sizes: Sequence[int]) -> int:
    idx = 0
    for c, n in zip(components, sizes):
        idx = idx * n + c
    return idx


def joint_components(index: int, sizes: Sequence[int]) -> tuple[int, ...]:
    out = []
    for n in reversed(sizes):
        out.append(index % n)
        index //= n
    return tuple(reversed(out))


@dataclass(eq=False)
class DecPOMDP:
    name: str
    agent_names: tuple[str, ...]
    state_names: tuple[str, ...]
    action_names: tuple[tuple[str, ...], ...]       # per agent
    observation_names: tuple[tuple[str, ...], ...]  # per agent
    discount: float
    initial_belief: np.ndarray   # (S,)
    transition: np.ndarray       # (JA|1, S, S)
    observation: np.ndarray      # (JA|1, S, JO)
    reward: np.ndarray           # (S, JA|1)
    metadata: dict = field(default_factory=dict)

    @property
    def n_agents(self) -> int:
        return len(self.agent_names)

    @property
    def n_states(self) -> int:
        return len(self.state_names)

    @cached_property
    def action_sizes(self) -> tuple[int, ...]:
        return tuple(len(a) for a in self.action_names)

    @cached_property
    def observation_sizes(self) -> tuple[int, ...]:
        return tuple(len(o) for o in self.observation_names)

    @cached_property
    def n_joint_actions(self) -> int:
        return int(np.prod(self.action_sizes))

    @cached_property
    def n_joint_observations(self) -> int:
        return int(np.prod(self.observation_sizes))

    def T(self, ja: int) -> np.ndarray:
        """(S, S) transition matrix of joint action ``ja``."""
        return self.transition[ja if self.transition.shape[0] > 1 else 0]

    def O(self, ja: int) -> np.ndarray:
        """(S, JO) observation matrix of joint action ``ja`` (rows: next state)."""
        return self.observation[ja if self.observation.shape[0] > 1 else 0]

    def R(self, ja: int) -> np.ndarray:
        """(S,) reward vector of joint action ``ja``."""
        return self.reward[:, ja if self.reward.shape[1] > 1 else 0]

    def validate(self) -> "DecPOMDP":
        """Check sizes and that every row is a distribution; name the offending element."""
        S, JA, JO = self.n_states, self.n_joint_actions, self.n_joint_observations
        if self.initial_belief.shape != (S,):
            raise ModelError(f"initial belief has shape {self.initial_belief.shape}, expected ({S},)",
                             source=self.name)
        # NaN fails every comparison below, so a NaN row or belief passed them all
        if not np.isfinite(self.initial_belief).all():
            raise ModelError("initial belief has a non-finite entry", source=self.name)
        if (self.initial_belief < -PROB_TOL).any():
            # checked apart from the sum: [1.5, -0.5] sums to 1 and was told "sums to 1, not 1"
            raise ModelError("initial belief has a negative entry", source=self.name)
        if abs(self.initial_belief.sum() - 1.0) > PROB_TOL:
            raise ModelError(f"initial belief sums to {self.initial_belief.sum():.12g}, not 1",
                             source=self.name)
        if self.transition.shape not in ((JA, S, S), (1, S, S)):
            raise ModelError(f"transition has shape {self.transition.shape}, expected ({JA}, {S}, {S})",
                             source=self.name)
        if self.observation.shape not in ((JA, S, JO), (1, S, JO)):
            raise ModelError(f"observation has shape {self.observation.shape}, "
                             f"expected ({JA}, {S}, {JO})", source=self.name)
        if self.reward.shape not in ((S, JA), (S, 1)):
            raise ModelError(f"reward has shape {self.reward.shape}, expected ({S}, {JA})",
                             source=self.name)
        if not 0.0 <= self.discount <= 1.0:
            raise ModelError(f"discount {self.discount} outside [0, 1]", source=self.name)
        if not np.isfinite(self.reward).all():
            s, ja = (int(x) for x in np.argwhere(~np.isfinite(self.reward))[0])
            ja_txt = "any joint action" if self.reward.shape[1] == 1 else \
                f"joint action {ja} {self.joint_action_label(ja)}"
            raise ModelError(f"reward for {ja_txt}, state {self.state_names[s]!r} is not finite "
                             f"({self.reward[s, ja]})", source=self.name)
        self._check_rows(self.transition, "T", "state")
        self._check_rows(self.observation, "O", "next state")
        return self

    def _check_rows(self, tensor: np.ndarray, label: str, row_state: str) -> None:
        """``row_state``: what the row's state is (O's rows are the state reached)."""
        sums = tensor.sum(axis=2)
        negative = (tensor < -PROB_TOL).any(axis=2)
        bad = np.argwhere(~(np.abs(sums - 1.0) <= PROB_TOL) | negative)
        if bad.size:
            ja, s = (int(x) for x in bad[0])
            ja_txt = "any joint action" if tensor.shape[0] == 1 else \
                f"joint action {ja} {self.joint_action_label(ja)}"
            # as the .dpomdp reader says it: a negative entry may leave the sum at 1
            problem = "has a negative entry" if negative[ja, s] else \
                "has a non-finite entry" if not np.isfinite(sums[ja, s]) else \
                f"sums to {sums[ja, s]:.12g}, not 1"
            raise ModelError(f"{label} row for {ja_txt}, {row_state} {self.state_names[s]!r} "
                             f"{problem}", source=self.name)

    def joint_action_label(self, ja: int) -> str:
        comps = joint_components(ja, self.action_sizes)
        return "(" + ", ".join(self.action_names[i][c] for i, c in enumerate(comps)) + ")"
