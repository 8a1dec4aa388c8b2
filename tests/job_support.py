"""Run a job command (``sweep``, ``tune``) through the real CLI, in a fresh interpreter."""

from __future__ import annotations

import subprocess
from pathlib import Path

from conftest import run_cli


def run_job_cli(command: str, args: list[str], *, cwd: Path | None = None,
                env: dict | None = None, timeout: float = 600) -> subprocess.CompletedProcess:
    return run_cli([command, *args], cwd=cwd, env=env, timeout=timeout)


# A python controller whose factory works only in the process that checked the scenario, as a
# lab's controller needing a resource of that machine alone (a licence, a device) would: every
# run of it in a sweep's worker fails there (status error), where the check passed. The start
# below the stall speed that such tests used is now refused before any run.
_ONLY_IN_THE_CHECK = '''
import importlib.util
import multiprocessing


def make(context, **options):
    if multiprocessing.parent_process() is not None:
        raise RuntimeError("only in the sweep's own process")
    spec = importlib.util.spec_from_file_location("pursuit", {pursuit!r})
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.PursuitController(context, **options)
'''

# --set agents.0.controller to this: agent 1 flown by that controller
FAILS_IN_A_WORKER = "{type: python, factory: only_in_the_check.py:make}"


def scenario_failing_in_workers(folder: Path, scenario: Path) -> Path:
    """A copy of ``scenario`` in ``folder`` beside the controller of FAILS_IN_A_WORKER."""
    from conftest import SCENARIOS

    (folder / "only_in_the_check.py").write_text(_ONLY_IN_THE_CHECK.format(
        pursuit=str(SCENARIOS / "controllers" / "pursuit.py")))
    copy = folder / scenario.name
    copy.write_text(scenario.read_text())
    return copy
