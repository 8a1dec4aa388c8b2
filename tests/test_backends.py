"""``formation.backends``: a worker that dies costs its own job only, on the local pool as on
Ray, and the pool goes on with the others."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import pytest

from formation import backends
from formation.backends import BackendSpec, BatchInterrupted, JobFailure, Runner, run_jobs

TESTS = Path(__file__).resolve().parent
VICTIM = 1
JOBS = [(i, VICTIM) for i in range(8)]


def die_on_victim(job: tuple[int, int]) -> int:
    """Module level, so spawned workers import it. Every job takes a moment, so the other
    worker is busy with its own job when the victim's worker dies."""
    index, victim = job
    time.sleep(0.1)
    if index == victim:
        os._exit(7)
    return index * 10


def killed_on_victim(job: tuple[int, int]) -> int:
    """As the kernel's OOM killer does it."""
    index, victim = job
    time.sleep(0.1)
    if index == victim:
        os.kill(os.getpid(), signal.SIGKILL)
    return index * 10


def _expect_only_victim_lost(results: list) -> None:
    lost = results[VICTIM]
    assert isinstance(lost, JobFailure) and lost.kind == "worker_lost", lost
    assert [r for i, r in enumerate(results) if i != VICTIM] == \
        [i * 10 for i in range(len(JOBS)) if i != VICTIM]


@pytest.mark.parametrize("fn, how", [(die_on_victim, "exit code 7"),
                                     (killed_on_victim, "SIGKILL")])
def test_a_dead_local_worker_loses_only_its_own_job(fn, how) -> None:
    with Runner(BackendSpec("local", 2)) as runner:
        results = runner.map(fn, JOBS)
        _expect_only_victim_lost(results)
        assert how in results[VICTIM].message
        # the runner replaced the worker: a later batch (tune's next generation) runs whole
        assert runner.map(fn, [(i, -1) for i in range(4)]) == [0, 10, 20, 30]


def test_ray_loses_the_same_job_with_the_same_kind(monkeypatch) -> None:
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'formation[ray]')")
    # Ray workers import this module by name: the runtime env passes PYTHONPATH on
    monkeypatch.setenv("PYTHONPATH", str(TESTS))
    ray_results = run_jobs(die_on_victim, JOBS, BackendSpec("ray", 2))
    _expect_only_victim_lost(ray_results)
    local_results = run_jobs(die_on_victim, JOBS, BackendSpec("local", 2))
    assert local_results[VICTIM].kind == ray_results[VICTIM].kind
    assert local_results[:VICTIM] + local_results[VICTIM + 1:] == \
        ray_results[:VICTIM] + ray_results[VICTIM + 1:]


def test_ray_workers_get_an_absolute_aircraft_path(tmp_path, monkeypatch) -> None:
    """FORMATION_AIRCRAFT_PATH=aircraft went to a cluster's workers as is, where it names a
    folder under the cluster's working directory, not the user's."""
    from formation.backends import _ray_runtime_env

    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("FORMATION_AIRCRAFT_PATH", "aircraft")
    assert _ray_runtime_env()["env_vars"]["FORMATION_AIRCRAFT_PATH"] == str(
        tmp_path.resolve() / "aircraft")


def sleep_for(seconds: float) -> float:
    time.sleep(seconds)
    return seconds


def test_ray_a_second_interrupt_while_ray_shuts_down_leaves_the_results(monkeypatch) -> None:
    """Ray's shutdown takes a second or more, just when a second Ctrl-C comes: cut off, it
    left Ray's agents running with no parent, and its bare KeyboardInterrupt replaced the
    BatchInterrupted, so a sweep lost the table of every finished run."""
    pytest.importorskip("ray", reason="Ray is not installed (pip install 'formation[ray]')")
    monkeypatch.setenv("PYTHONPATH", str(TESTS))
    pressing, ended = threading.Event(), threading.Event()
    presses: list[float] = []

    def ctrl_c(_signum, frame) -> None:
        # only while the backend has control: the presses are for it, not for this test
        while frame is not None:
            if frame.f_code.co_filename == backends.__file__:
                raise KeyboardInterrupt
            frame = frame.f_back

    def keep_pressing() -> None:   # "it did not stop, press again", until the batch ends
        pressing.wait()
        give_up = time.monotonic() + 20
        while not ended.is_set() and time.monotonic() < give_up:
            presses.append(time.monotonic())
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)

    def first_press(done: int, _total: int) -> None:
        pressing.set()
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, ctrl_c)
    presser = threading.Thread(target=keep_pressing)
    presser.start()
    try:
        run_jobs(sleep_for, [0.1, 30.0, 30.0], BackendSpec("ray", 2), progress=first_press)
    except BatchInterrupted as exc:
        results = exc.results
    except KeyboardInterrupt:
        pytest.fail("a bare KeyboardInterrupt came out: the finished job's result was lost")
    else:
        pytest.fail("the batch was not interrupted")
    finally:
        ended.set()
        pressing.set()
        presser.join()
        signal.signal(signal.SIGINT, previous)
    assert results == [0.1, None, None]
    assert len(presses) >= 10   # pressed all through Ray's shutdown (a second or more)


def test_a_burst_of_interrupts_is_one_interrupt() -> None:
    """timeout(1) signals the command and then its process group: a second SIGINT a moment
    after the first landed in the cleanup as a "press again", so a sweep killed its workers
    with their logs unclosed and lost its table. Within a Runner, signals closer together than
    INTERRUPT_BURST_S are one KeyboardInterrupt (real signals from another process, 20 ms
    apart); a later one is the user's second Ctrl-C and still raises."""
    import subprocess

    seen = []
    pid = os.getpid()
    with Runner(BackendSpec("local", 1)):
        try:
            try:
                subprocess.Popen(["sh", "-c", f"kill -INT {pid}; sleep 0.02; kill -INT {pid}"])
                time.sleep(5)
            except KeyboardInterrupt:
                seen.append("interrupted")
                time.sleep(0.3)   # the cleanup, where the second signal lands
                seen.append("cleaned up")
                os.kill(pid, signal.SIGINT)   # > 0.5 s after the first? not yet: absorbed
                time.sleep(0.1)
                seen.append("still cleaning up")
            time.sleep(backends.INTERRUPT_BURST_S)
            os.kill(pid, signal.SIGINT)
            time.sleep(1)
        except KeyboardInterrupt:
            seen.append("pressed again")
    assert seen == ["interrupted", "cleaned up", "still cleaning up", "pressed again"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
