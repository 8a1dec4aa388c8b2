"""``formation.backends``: a worker that dies costs its own job only, on the local pool as on
Ray, and the pool goes on with the others."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest

from formation.backends import BackendSpec, JobFailure, Runner, run_jobs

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
