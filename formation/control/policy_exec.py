"""Loading one agent's Dec-POMDP policy for a controller.

The file format and the executor are :mod:`formation.decpomdp.policy`'s (``load_policy``,
``AgentPolicy``). This module adds what a *controller* needs on top:

- the checks against the controller's model: the fleet size, and this agent's numbers of
  actions and observations (27/8 hybrid, 2/4 detached);
- a completeness check of tree policies: every observation history the controller can produce
  must have a node. A planner may omit histories it found unreachable in the model, but in
  flight any observation can occur, and a missing node would stop the controller mid-flight;
  it is refused before take-off instead;
- one error type and field for all of it: :class:`~formation.errors.ConfigError` on the
  scenario field that named the file (``policy``), the policy file as ``source``, and the
  offending field inside the policy file in the message.

The controllers rely only on ``reset()`` and ``act(observation_index) -> action_index``.
"""

from __future__ import annotations

import itertools
from pathlib import Path
from typing import Protocol

from formation.decpomdp.policy import AgentPolicy, load_policy
from formation.errors import ConfigError, ModelError


class AgentPolicyLike(Protocol):
    def reset(self) -> None: ...

    def act(self, observation_index: int) -> int: ...


def load_agent_policy(path: Path, agent_index: int, *, n_agents: int, n_actions: int,
                      n_observations: int, field: str, builder: str | None = None) -> AgentPolicy:
    """Load ``path`` and return the executor of agent ``agent_index`` (0-based fleet position).

    A policy for a different number of agents, actions or observations raises ConfigError
    naming ``field``; with ``builder`` (the model's builder name), one for another fleet size
    says how to plan one for this fleet.
    """
    src = str(path)
    try:
        pf = load_policy(path, expect_agents=n_agents)
    except ModelError as exc:
        inner = f"{exc.field}: " if exc.field else ""
        # The shipped policies are all for three agents: say how to get one for this fleet.
        hint = (f"; plan one for this fleet: formation solve {builder} --agents {n_agents} "
                "--horizon 2 --solver dp-jesp --out POLICY.json"
                if builder and exc.field == "n_agents" and n_agents >= 2 else "")
        raise ConfigError(f"{inner}{exc.message}{hint}", source=exc.source or src,
                          line=exc.line, field=field) from None
    got_a = len(pf.actions[agent_index])
    if got_a != n_actions:
        raise ConfigError(f"policy has {got_a} actions for agent index {agent_index}, the "
                          f"controller needs {n_actions} (model {pf.model!r})", source=src,
                          field=field)
    got_o = len(pf.observations[agent_index])
    if got_o != n_observations:
        raise ConfigError(f"policy has {got_o} observations for agent index {agent_index}, the "
                          f"controller needs {n_observations} (model {pf.model!r})", source=src,
                          field=field)
    if pf.kind == "tree":
        tree = pf.agents[agent_index]["tree"]
        for length in range(1, pf.horizon):
            for hist in itertools.product(range(n_observations), repeat=length):
                key = ",".join(str(o) for o in hist)
                if key not in tree:
                    raise ConfigError(f"agents[{agent_index}].tree has no node for observation "
                                      f"history {key!r}; a controller can meet every history",
                                      source=src, field=field)
    return pf.agent(agent_index)
