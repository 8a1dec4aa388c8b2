"""A log the file system stops taking mid-flight (a full disk, a file size limit): one line
that says why, the flight's figures kept, the log written until then repairable. Real runs
in a fresh interpreter; the refusal comes from the kernel (RLIMIT_FSIZE, or a 1 MiB tmpfs
where this user may mount one)."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import REPO, SCENARIOS
from mcap_check import check_with_node

LIMIT_BYTES = 300_000  # a 20 s sine_pid log is ~1 MB; its first chunks fit


def _cli(args: list[str], *, limit_bytes: int | None = None,
         cwd: Path | None = None) -> subprocess.CompletedProcess:
    def limited() -> None:
        # a write past the limit fails with EFBIG instead of killing the process
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit_bytes, limit_bytes))

    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return subprocess.run([sys.executable, "-m", "formation", *args], cwd=cwd or REPO, env=env,
                          capture_output=True, text=True, timeout=300,
                          preexec_fn=limited if limit_bytes is not None else None)


def _ours(stderr: str) -> list[str]:
    # the SDK itself prints "error logging message: ..." for messages logged after the failed
    # write, in the writer's own process; the command's own words are the lines it prefixes
    assert "Traceback" not in stderr and "panicked" not in stderr, stderr
    return [ln for ln in stderr.splitlines() if ln.startswith("formation ")]


@pytest.mark.parametrize("writer", ["process", "inline"])
def test_a_log_the_file_system_refuses_mid_flight(tmp_path: Path, writer: str) -> None:
    """The process writer said "log writer failed:  right: 0" (the last line of a native panic
    after its traceback); the inline writer ended in two chained tracebacks, no summary. Now
    both fly on unlogged, exit 1 with one line naming the SDK's error and its cause (EFBIG
    here), keep the figures, and the log until the failure repairs."""
    out, summary = tmp_path / "x.mcap", tmp_path / "x.json"
    proc = _cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--duration", "20", "--no-progress",
                 "--out", str(out), "--summary", str(summary), "--log-writer", writer],
                limit_bytes=LIMIT_BYTES)
    assert proc.returncode == 1, proc.stderr
    partial = Path(f"{out}.partial")
    lines = _ours(proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith(f"formation run: {partial}: log writer failed: FoxgloveError: "
                               "MCAP error: I/O error from writing"), lines[0]
    # the cause the SDK's error leaves out, from a write of the file system's own
    assert f": File too large (in {tmp_path});" in lines[0]
    assert "log writer failed: error:" not in lines[0]
    assert (f"the flight went on unlogged to status completed: the log up to the failure is "
            f"{partial} (formation repair {partial}), the summary {summary}") in lines[0]
    s = json.loads(summary.read_text())
    assert s["status"] == "completed" and s["sim_time_s"] == 20.0 and s["log"] is None
    assert "I/O error from writing" in s["log_error"]
    assert partial.stat().st_size <= LIMIT_BYTES and not out.exists()
    fixed = tmp_path / "fixed.mcap"
    repaired = _cli(["repair", str(partial), "--out", str(fixed)])
    assert repaired.returncode == 0, repaired.stderr
    assert check_with_node(fixed)["message_count"] > 1000


def test_repair_onto_a_file_system_that_refuses_the_output(tmp_path: Path) -> None:
    """A RuntimeError traceback from the SDK's writer; now one line naming the output, exit 1,
    and an earlier file at --out is left as it was."""
    log = tmp_path / "x.mcap"
    flown = _cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--duration", "20", "--no-progress",
                  "--out", str(log)])
    assert flown.returncode == 0, flown.stderr
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.read_bytes()[:LIMIT_BYTES * 2])
    earlier = tmp_path / "earlier.mcap"
    earlier.write_bytes(b"an earlier file")
    proc = _cli(["repair", str(cut), "--out", str(earlier), "--force"], limit_bytes=LIMIT_BYTES)
    assert proc.returncode == 1, proc.stderr
    lines = _ours(proc.stderr)
    assert len(lines) == 1 and lines[0].startswith(
        f"formation repair: {earlier}: cannot write the repaired log: FoxgloveError: "), lines
    assert lines[0].endswith(f": File too large (in {tmp_path})")
    assert earlier.read_bytes() == b"an earlier file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap", "earlier.mcap", "x.json",
                                                           "x.mcap"]


@pytest.fixture()
def full_disk(tmp_path: Path):
    """A 1 MiB tmpfs, where this user may mount one (root on the development machines)."""
    mount = tmp_path / "tiny"
    mount.mkdir()
    made = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {made.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", str(mount)], check=True)


def test_a_full_disk_is_named_as_such(full_disk: Path) -> None:
    """The SDK's error names no cause: the one line now says "No space left on device"
    (a write beside the log, which fails the same way), and a summary that cannot be written
    either names its file (it said "cannot write: No space left on device") and leaves no
    empty .partial; the flight's figures are in the line."""
    out = full_disk / "x.mcap"
    proc = _cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--duration", "40", "--no-progress",
                 "--out", str(out)])
    assert proc.returncode == 1, proc.stderr
    lines = _ours(proc.stderr)
    assert len(lines) == 1, proc.stderr
    assert (f"I/O error from writing, or reading a compression stream: No space left on device "
            f"(in {full_disk})") in lines[0], lines[0]
    summary = full_disk / "x.json"
    assert (f"the summary {summary} could not be written either (No space left on device): "
            "sine_pid: completed after 40.0 s") in lines[0], lines[0]
    assert sorted(p.name for p in full_disk.iterdir()) == ["x.mcap.partial"]
    # a summary alone onto the full disk: named, and the figures printed before the error
    elsewhere = _cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--duration", "2",
                      "--no-progress", "--no-log", "--summary", str(full_disk / "s.json")])
    assert elsewhere.returncode == 1, elsewhere.stderr
    assert _ours(elsewhere.stderr) == [f"formation run: cannot write {full_disk / 's.json'}: "
                                       "No space left on device"]
    assert elsewhere.stdout.startswith("sine_pid: completed after 2.0 s")
    assert sorted(p.name for p in full_disk.iterdir()) == ["x.mcap.partial"]


def test_a_summary_the_file_system_refuses_is_one_line(tmp_path: Path) -> None:
    """A file size limit (EFBIG) on the summary: a traceback after the result line, where a
    full disk (ENOSPC) was one line. Now the same line, naming the file."""
    summary = tmp_path / "s.json"
    proc = _cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--duration", "2", "--no-progress",
                 "--no-log", "--summary", str(summary)], limit_bytes=100)
    assert proc.returncode == 1, proc.stderr
    assert _ours(proc.stderr) == [f"formation run: cannot write {summary}: File too large"]
    assert proc.stdout.startswith("sine_pid: completed after 2.0 s")
    assert list(tmp_path.iterdir()) == []


def test_a_bug_after_the_log_failed_is_the_error_reported(tmp_path: Path) -> None:
    """The inline log stopped taking chunks, then a bug of the simulator's: the crash path's
    close of the log raised the log's error in its place, and the bug's traceback was the
    second of two. Now the bug is the traceback, and the log's failure is not raised over it."""
    out = tmp_path / "x.mcap"
    code = f"""
import resource, signal
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, ({LIMIT_BYTES}, {LIMIT_BYTES}))
import formation.metrics as metrics
real_update = metrics.RunMetrics.update

def update(self, t, *args):
    if t > 15.0:
        raise ZeroDivisionError("a bug of the simulator's")
    return real_update(self, t, *args)

metrics.RunMetrics.update = update
from formation.cli import main
main(["run", {str(SCENARIOS / "sine_pid.yaml")!r}, "--duration", "20", "--no-progress",
      "--out", {str(out)!r}, "--log-writer", "inline"])
"""
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, env=env)
    assert proc.returncode == 1
    assert proc.stderr.rstrip().splitlines()[-1] == "ZeroDivisionError: a bug of the simulator's"
    assert "LogWriterError" not in proc.stderr and "During handling" not in proc.stderr
