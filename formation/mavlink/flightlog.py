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

import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from formation.interfaces import (AgentState, Commands, Estimate, FormationTargets,
                                  GeodeticOrigin, ReferenceState)

STATE_SOURCE = ("aircraft telemetry: GLOBAL_POSITION_INT (position, velocity, latitude, "
                "longitude), ATTITUDE (roll, pitch, yaw; the turn rate from its body rates), "
                "VFR_HUD (airspeed, throttle); sideslip unknown (NaN)")


def fly_metadata(clock: str, mavlink: Sequence[str], source_system: int) -> dict[str, str]:
    """A flight log's own ``run`` metadata, the keys a simulated run's log has not; every
    other key is both logs' and spelt by :func:`formation.log.run_metadata` (the outer loop's
    rate, ``--rate``, is its ``outer_loop_hz``). tests/test_log_metadata.py holds the two
    logs to this. ``mavlink``: the ``--mavlink`` endpoints as given (space-separated in the
    log), so a flight log says which radios or autopilots it flew; ``source_system``: the
    companion's MAVLink system id (``--source-system``)."""
    return {"mode": "fly", "state_source": STATE_SOURCE, "clock": clock,
            "mavlink": " ".join(mavlink), "source_system": str(source_system)}


class CompanionLog:
    """``path`` written as ``path.partial`` while the flight flies (see the module doc)."""

    def __init__(self, path: Path, loaded, agent_ids: Sequence[int], origin: GeodeticOrigin,
                 airframes: Mapping[str, Any], policies: Mapping[int, Any], *, rate_hz: float,
                 clock: str, mavlink: Sequence[str], source_system: int,
                 live: tuple[str, int] | None = None) -> None:
        from formation.log import FlightLog, run_metadata
        from formation.provenance import run_provenance

        self.path = Path(path)
        self.partial = self.path.with_name(self.path.name + ".partial")
        self._closed = False
        inputs, attachments = run_provenance(loaded, dict(airframes), dict(policies))
        sc = loaded.scenario
        metadata = {**run_metadata(sc, agent_ids, outer_loop_hz=rate_hz),
                    **fly_metadata(clock, mavlink, source_system), **inputs}
        self.log = FlightLog(self.partial, start_time_ns=sc.start_time_ns,
                             agent_ids=list(agent_ids), origin=origin, metadata=metadata,
                             overwrite=True, attachments=attachments, live=live)

    def step(self, time_s: float, states: Mapping[int, AgentState],
             estimates: Mapping[int, Estimate], commands: Mapping[int, Commands],
             targets: Mapping[int, FormationTargets], values: Mapping[int, Mapping[str, float]],
             heard: Mapping[int, bool], reference: ReferenceState) -> None:
        """One control step: the aircraft commanded in it (``states``' keys). With
        /fleet/state as a run logs it, from the aircraft's own reported positions (the
        shipped layout plots its min_separation_m and global_state: empty for a flight).
        ``heard``: whether each decoded another aircraft's telemetry in time to use it."""
        ids = sorted(states)
        points = [states[a].position_ned_m for a in ids]
        gaps = [math.dist(p, q) for i, p in enumerate(points) for q in points[i + 1:]]
        fleet = {"min_separation_m": min(gaps) if gaps else math.nan,
                 "agents_alive": float(len(ids))}
        self.log.log_tick(time_s, ids, states, estimates, commands, targets, values,
                          reference, fleet, scene=True, heard=heard)

    def event(self, time_s: float, level: str, name: str, message: str) -> None:
        self.log.log_event(time_s, level, name, message)

    def close(self, status: str, summary: Mapping[str, Any]) -> None:
        """Ends the log and gives it its name. Idempotent. Raises LogWriterError if the file
        stopped taking chunks (a full disk): the log up to then stays ``.partial``."""
        if self._closed:
            return
        self._closed = True
        # (the log's own closed was set by a failed write as well: returning on it left the
        # flight's log .partial and fly printing a name no file had)
        self.log.close(status=status, summary=summary)
        os.replace(self.partial, self.path)
