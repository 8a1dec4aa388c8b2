"""``--realtime [FACTOR]``: pace simulated time to wall time (x FACTOR), as a TickObserver.

After tick k the simulation stands at (k + 1) * dt; the pacer sleeps until the wall clock
reaches start + (k + 1) * dt / FACTOR. A run that cannot keep up is not made to catch up in
a burst: once it is more than ``MAX_LAG_S`` of wall time behind, the schedule is re-anchored
at the present (a ground station would otherwise see seconds of telemetry arrive at once).
The wall time so dropped is kept (``behind_s``, the summary's ``realtime_behind_s``): from
then on the vehicles' clock is that far behind the wall clock, which a companion flying on
its own clock (``fly --clock local``) sees as its aircraft falling behind its reference.
"""

from __future__ import annotations

import time

MAX_LAG_S = 0.5
_SLEEP_SLICE_S = 0.1  # longest a Ctrl-C waits on the pacer


class RealtimePacer:
    def __init__(self, factor: float, outer_dt_s: float) -> None:
        if not factor > 0.0:
            raise ValueError(f"realtime factor must be > 0, got {factor}")
        self.factor = factor
        self.outer_dt_s = outer_dt_s
        self._anchor_wall_s: float | None = None
        self._anchor_sim_s = 0.0
        self.reanchors = 0
        self.behind_s = 0.0  # wall time dropped by re-anchoring, s
        self.slept_s = 0.0

    def on_tick(self, snap) -> None:
        now = time.monotonic()
        sim_s = snap.time_s + self.outer_dt_s
        if self._anchor_wall_s is None:
            # the first tick's wall time is the start (the split-mode start gate ends here)
            self._anchor_wall_s, self._anchor_sim_s = now, sim_s
            return
        due = self._anchor_wall_s + (sim_s - self._anchor_sim_s) / self.factor
        wait = due - now
        if wait > 0.0:
            # in slices: a signal handler that only sets a flag does not cut a sleep short
            # (PEP 475), and at slow factors one tick's wait would hold up a Ctrl-C
            t0 = now
            while wait > 0.0 and not snap.stop_requested():
                time.sleep(min(wait, _SLEEP_SLICE_S))
                wait = due - time.monotonic()
            self.slept_s += time.monotonic() - t0
        elif -wait > MAX_LAG_S:
            self._anchor_wall_s, self._anchor_sim_s = now, sim_s
            self.reanchors += 1
            self.behind_s += -wait

    def on_event(self, event) -> None:
        pass

    def close(self) -> None:
        pass
