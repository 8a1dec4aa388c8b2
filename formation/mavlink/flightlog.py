"""The MCAP log of ``formation fly --log``: the outer loop's flight as a simulated run's log.

The same writer, topics and fields as ``formation run`` (:class:`formation.log.FlightLog`),
so the shipped Foxglove layout, ``formation plot`` and ``formation repair`` work on a real
flight as on a simulated one, and the two compare side by side. What differs is where the
state comes from: a simulated run logs JSBSim's true state, a flight logs each aircraft's own
navigation solution as its telemetry reports it (:data:`STATE_SOURCE`, also in the log's
``run`` metadata): the ``true_*`` fields are the autopilot's, the ``est_*`` fields what the
controller was given (the same sample, carried forward by its age on ``--clock local``), the
``cmd_*`` fields the commands sent (clipped to the airframe's limits). Only the aircraft this
companion flies are logged, at its control steps; their times are the steps' (the vehicles'
clock, or this computer's from the flight's start), counted from the scenario's
``start_time_utc``. The file is written as ``LOG.partial`` and renamed when the flight ends;
chunks are closed every wall second, so a killed companion leaves a log ``formation repair``
recovers up to then.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from formation.interfaces import (AgentState, Commands, Estimate, FormationTargets,
                                  GeodeticOrigin, ReferenceState)

STATE_SOURCE = ("aircraft telemetry: GLOBAL_POSITION_INT (position, velocity, latitude, "
                "longitude), ATTITUDE (roll, pitch, yaw; the turn rate from its body rates), "
                "VFR_HUD (airspeed, throttle); sideslip unknown (NaN)")


class CompanionLog:
    """``path`` written as ``path.partial`` while the flight flies (see the module doc)."""

    def __init__(self, path: Path, loaded, agent_ids: Sequence[int], origin: GeodeticOrigin,
                 airframes: Mapping[str, Any], policies: Mapping[int, Any], *, rate_hz: float,
                 clock: str, live: tuple[str, int] | None = None) -> None:
        from formation.log import FlightLog
        from formation.provenance import run_provenance

        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        inputs, attachments = run_provenance(loaded, dict(airframes), dict(policies))
        sc = loaded.scenario
        m = sc.formation.margins
        metadata = {"scenario": sc.name, "seed": str(sc.seed), "duration_s": repr(sc.duration_s),
                    "mode": "fly", "state_source": STATE_SOURCE,
                    "eps_d_m": repr(m.eps_d_m), "eps_p_m": repr(m.eps_p_m),
                    "eps_r_m": repr(m.eps_r_m), "eps_c_m": repr(m.eps_c_m),
                    "agents": ",".join(str(a) for a in agent_ids),
                    "airframes": ",".join(a.airframe for a in sc.agents if a.id in agent_ids),
                    "controllers": ",".join(a.controller.type for a in sc.agents
                                            if a.id in agent_ids),
                    "control_rate_hz": repr(rate_hz), "clock": clock, **inputs}
        self.log = FlightLog(self.partial, start_time_ns=sc.start_time_ns,
                             agent_ids=list(agent_ids), origin=origin, metadata=metadata,
                             overwrite=True, attachments=attachments, live=live)

    def step(self, time_s: float, states: Mapping[int, AgentState],
             estimates: Mapping[int, Estimate], commands: Mapping[int, Commands],
             targets: Mapping[int, FormationTargets], values: Mapping[int, Mapping[str, float]],
             reference: ReferenceState) -> None:
        """One control step: the aircraft commanded in it (``states``' keys)."""
        self.log.log_tick(time_s, sorted(states), states, estimates, commands, targets, values,
                          reference, scene=True)

    def event(self, time_s: float, level: str, name: str, message: str) -> None:
        self.log.log_event(time_s, level, name, message)

    def close(self, status: str, summary: Mapping[str, Any]) -> None:
        """Ends the log and gives it its name. Idempotent."""
        if self.log.closed:
            return
        self.log.close(status=status, summary=summary)
        os.replace(self.partial, self.path)
