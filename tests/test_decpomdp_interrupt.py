"""A Ctrl-C (SIGINT) or SIGTERM during ``formation solve`` keeps the best policy found so far.

The first signal acts as ``--time-limit`` running out at that moment: the solver stops at its
next check, the result is reported (``--json`` and ``--out``) as a time-limited solve's is, one
stderr line says which signal, and the exit code is 130, an interrupted ``formation run``'s.
Interrupted before any policy exists, the command says so in one line and writes nothing.

The CLI tests run the real command in a subprocess and signal it once it has worked for a
while: measured as the CPU time it has used (``/proc``), which a loaded machine does not
shorten as it does wall-clock waits."""

from __future__ import annotations

import json
import os
import pty
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO
from formation.decpomdp import builders
from formation.decpomdp.evaluate import evaluate
from formation.decpomdp.policy import load_policy
from formation.decpomdp.solvers import dp_jesp, stationary
from formation.signals import StopFlag, signals_to_flag

pytestmark = pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                                reason="the CPU time of a process is read from /proc")


def _start(args: list[str], stderr=subprocess.PIPE) -> subprocess.Popen:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.Popen([sys.executable, "-m", "formation", "solve", *args], cwd=REPO,
                            env=env, stdout=subprocess.PIPE, stderr=stderr, text=True)


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")   # utime + stime


def _wait_cpu(proc: subprocess.Popen, seconds: float, timeout_s: float = 120.0) -> None:
    t0 = time.monotonic()
    while _cpu_s(proc.pid) < seconds:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() - t0 < timeout_s, "the solve did not get going"
        time.sleep(0.05)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_keeps_the_restarts_done(sig, tmp_path: Path) -> None:
    """dp-jesp, 200 restarts of ~0.35 s on hybrid N = 3, h = 3: signalled after a few, it
    reports those, writes their best policy, says so in one line and exits 130."""
    out = tmp_path / "policy.json"
    proc = _start(["hybrid", "--horizon", "3", "--solver", "dp-jesp", "--restarts", "200",
                   "--json", "--out", str(out)])
    _wait_cpu(proc, 4.0)   # imports and the model take ~1 s of it
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    res = json.loads(stdout)
    k = res["restarts"]
    assert 1 <= k < 200
    # nothing else on a stderr that is not a terminal: no progress line
    assert stderr.splitlines() == [f"formation solve: interrupted by {sig.name}: the best "
                                   f"policy found so far ({k} of 200 restarts)"]
    assert len(res["restart_values"]) == k
    assert res["value"] == pytest.approx(max(res["restart_values"]), rel=1e-9)
    assert res["policy_file"] == str(out) and res["solver"] == "dp-jesp"
    # the file is the policy reported: loaded by the controllers' loader, it has that value,
    # and it is what an uninterrupted solve of k restarts (same seed) finds
    model = builders.hybrid(3)
    pf = load_policy(out, expect_agents=3)
    assert (pf.solver, pf.horizon, pf.value) == ("dp-jesp", 3, res["value"])
    assert evaluate(model, pf.joint_policy(), res["discount"]).value == pytest.approx(
        res["value"], rel=1e-12)
    again = dp_jesp(model, 3, restarts=k, seed=0)
    assert again.extras["restart_values"] == pytest.approx(res["restart_values"], rel=1e-12)
    assert again.value == pytest.approx(res["value"], rel=1e-12)


def test_exact_interrupted_in_its_search_keeps_the_incumbent_not_proven(tmp_path: Path) -> None:
    """hybrid N = 3, h = 3 exact: ~1 s of DP-JESP incumbent (3 restarts), then ~7 s of search.
    Signalled in the search, it reports the incumbent as a time limit would: optimal false."""
    out = tmp_path / "exact.json"
    proc = _start(["hybrid", "--horizon", "3", "--solver", "exact", "--restarts", "3",
                   "--out", str(out)])
    _wait_cpu(proc, 4.5)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert stderr.splitlines() == ["formation solve: interrupted by SIGINT: the best policy "
                                   "found so far (not proven optimal)"]
    line, = stdout.splitlines()
    assert " not proven optimal (interrupted; upper bound " in line and line.endswith(
        f" -> {out}")
    pf = load_policy(out, expect_agents=3)
    assert pf.solver == "exact"
    assert f"value={pf.value:.6g} " in line


def test_interrupted_before_any_policy_writes_nothing_and_says_so(tmp_path: Path) -> None:
    """hybrid N = 4, h = 3: DP-JESP's first restart takes ~16 s, a best response ~1 s. On a
    terminal the progress line says the restart has begun; a Ctrl-C then ends the restart at
    its next best response, with no policy: one line, nothing written, exit 130."""
    out = tmp_path / "never.json"
    master, slave = pty.openpty()
    try:
        proc = _start(["hybrid", "--agents", "4", "--horizon", "3", "--solver", "dp-jesp",
                       "--out", str(out)], stderr=slave)
        os.close(slave)
        seen = b""
        t0 = time.monotonic()
        while b"dp-jesp: restart 1/10, best n/a" not in seen:
            assert proc.poll() is None, (proc.communicate(), seen)
            assert time.monotonic() - t0 < 120, seen
            if select.select([master], [], [], 0.1)[0]:
                try:
                    seen += os.read(master, 4096)
                except OSError:   # EIO: the child closed its end without saying so
                    raise AssertionError(f"no progress line: {seen!r}") from None
        _wait_cpu(proc, _cpu_s(proc.pid) + 1.0)   # into the restart's best responses
        proc.send_signal(signal.SIGINT)
        t_sig = time.monotonic()
        stdout, _ = proc.communicate(timeout=60)
        elapsed_s = time.monotonic() - t_sig
        while True:
            try:
                chunk = os.read(master, 4096)
            except OSError:   # EIO: the child closed its end
                break
            if not chunk:
                break
            seen += chunk
    finally:
        os.close(master)
    assert proc.returncode == 130, seen
    assert elapsed_s < 15, elapsed_s   # not the rest of the 16 s restart, nor nine more
    assert stdout == "" and not out.exists()
    assert not list(tmp_path.iterdir())   # no temp file either
    text = seen.decode()
    assert "Traceback" not in text
    last = text.replace("\r\n", "\n").split("\n")
    last = [ln.rsplit("\r", 1)[-1].strip() for ln in last if ln.strip()]
    assert last[-1] == ("formation solve: interrupted by SIGINT before any policy was found "
                        "(DP-JESP was stopped before its first restart finished); nothing "
                        "written"), text


# --------------------------------------------------------------------------- in process
class _SetAfter:
    """A stop that becomes set at its ``n``-th poll: the signal lands at a known check."""

    def __init__(self, n: int) -> None:
        self.n, self.polls = n, 0

    def is_set(self) -> bool:
        self.polls += 1
        return self.polls >= self.n


def test_dp_jesp_stopped_keeps_the_finished_restarts_and_drops_the_one_under_way() -> None:
    from formation.decpomdp.solvers.base import SolverInterrupted

    model = builders.hybrid(2)
    full = dp_jesp(model, 2, restarts=6, seed=3)
    polls_per_restart = []
    for n in range(1, 200):
        stop = _SetAfter(n)
        try:
            res = dp_jesp(model, 2, restarts=6, seed=3, stop=stop)
        except SolverInterrupted:
            polls_per_restart.append(0)
            continue
        k = res.extras["restarts"]
        # the restarts that finished are the uninterrupted solve's first k, in order
        assert res.extras["restart_values"] == full.extras["restart_values"][:k]
        if k == 6:
            break
    assert 0 in polls_per_restart   # a stop in the first restart: nothing to keep
    with pytest.raises(SolverInterrupted, match="before its first restart finished"):
        dp_jesp(model, 2, restarts=6, seed=3, stop=_SetAfter(1))


def test_stationary_stopped_keeps_its_finished_restarts_or_maps() -> None:
    from formation.decpomdp.solvers.base import SolverInterrupted

    model = builders.detached(2)
    # local search (enumerate_limit 1): the restarts counted are the ones that finished, the
    # same as an uninterrupted search's first ones (same seed)
    full = stationary(model, restarts=5, seed=1, enumerate_limit=1)
    kept = set()
    for n in range(1, 2000):
        try:
            part = stationary(model, restarts=5, seed=1, enumerate_limit=1, stop=_SetAfter(n))
        except SolverInterrupted:
            continue
        k = part.extras["restarts"]
        if k == 5:
            assert part.value == full.value and part.extras == full.extras
            break
        assert part.extras["exhaustive"] is False
        assert part.value == stationary(model, restarts=k, seed=1, enumerate_limit=1).value
        kept.add(k)
    assert kept == {1, 2, 3, 4}
    # enumeration: cut short, it is not exhaustive and says how many maps it valued
    enum = stationary(model, stop=_SetAfter(4))
    assert enum.extras["exhaustive"] is False and enum.extras["evaluations"] == 3
    with pytest.raises(SolverInterrupted):
        stationary(model, stop=_SetAfter(1))


def test_a_second_signal_raises_keyboard_interrupt() -> None:
    """The first signal sets the flag; a second, if the solver is slow to stop, ends it."""
    from formation.signals import StopThenInterrupt

    flag = StopThenInterrupt()
    assert isinstance(flag, StopFlag)
    with pytest.raises(KeyboardInterrupt), signals_to_flag(flag):
        os.kill(os.getpid(), signal.SIGINT)
        assert flag.signal_name == "SIGINT"
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1)   # the handler runs at the next bytecode: never reached


class _SetInGame:
    """A stop that becomes set at its ``n``-th poll from inside the type-group branch and bound
    (the stack is read): the signal lands in the middle of one Bayesian game."""

    def __init__(self, n: int) -> None:
        self.n, self.polls_in_game, self.set = n, 0, False

    def is_set(self) -> bool:
        frame = sys._getframe(1)
        while frame is not None and not frame.f_code.co_filename.endswith("group_bnb.py"):
            frame = frame.f_back
        if frame is not None and not self.set:
            self.polls_in_game += 1
            self.set = self.polls_in_game >= self.n
        return self.set


def test_exact_stopped_inside_a_bayesian_game_stops_at_the_next_node() -> None:
    """hybrid N = 3, h = 3 from one DP-JESP restart: the last stage's game takes thousands of
    type-group nodes (~10 ms each; up to the 200,000-node cap on a harder game). A stop set in
    it ends the search at the next node, not after the game, and the result is no worse than
    the incumbent: the rule the game had found by then (here already the optimum's, 64.9134
    against the incumbent's 62.4671) is kept, and the value is what its policy is worth."""
    from formation.decpomdp.solvers import exact

    model = builders.hybrid(3)
    stop = _SetInGame(25)
    res = exact(model, 3, 0.9, restarts=1, seed=0, stop=stop)
    assert stop.set and stop.polls_in_game == 25   # not polled again once it said stop
    assert res.extras["optimal"] is False
    assert res.extras["game_nodes"] == 24
    assert res.value > res.extras["jesp_lower_bound"] + 1.0
    assert evaluate(model, res.policy, 0.9).value == pytest.approx(res.value, rel=1e-12)
