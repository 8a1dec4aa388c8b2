"""What is not an input file gets one line and exit 2, from every reader (formation.inputfile):
a named pipe nobody writes to (the commands waited on it for ever), a device (/dev/zero was
read until the kernel killed the process), a policy or model whose numbers or array headers
are out of range (tracebacks), and the messages that named the wrong file or option."""

from __future__ import annotations

import io
import json
import os
import threading
import zipfile
from pathlib import Path

import numpy as np
import pytest

from conftest import DPOMDP_DIR, SCENARIOS, run_cli

DPOMDP = DPOMDP_DIR
POLICY = SCENARIOS / "policies" / "hybrid_jesp_h2.json"


def _one_line(proc, *words: str) -> str:
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    return lines[0]


def _hybrid_with_policy(tmp_path: Path, policy: Path) -> Path:
    import yaml

    d = yaml.safe_load((SCENARIOS / "sine_hybrid.yaml").read_text())
    for a in d["agents"]:
        a["controller"]["policy"] = str(policy)
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(d))
    return path


def test_a_named_pipe_nobody_writes_is_refused_not_waited_on(tmp_path: Path) -> None:
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    _one_line(run_cli(["validate", str(fifo)], timeout=60), f"{fifo}:", "pipe")
    _one_line(run_cli(["run", str(fifo), "--out", str(tmp_path / "r.mcap")], timeout=60),
              "pipe")
    assert not (tmp_path / "r.mcap").exists()
    model = tmp_path / "fifo.dpomdp"
    os.mkfifo(model)
    _one_line(run_cli(["solve", str(model), "--horizon", "2", "--solver", "jesp"], timeout=60),
              f"{model}:", "pipe")
    policy = tmp_path / "fifo.json"
    os.mkfifo(policy)
    _one_line(run_cli(["validate", str(_hybrid_with_policy(tmp_path, policy))], timeout=60),
              "agents[0].controller.policy", "pipe")


def test_a_pipe_being_written_is_read_as_a_file(tmp_path: Path) -> None:
    # what `formation validate <(generate.py)` hands the command: /dev/fd/N, a pipe
    r, w = os.pipe()
    text = (SCENARIOS / "sine_pid.yaml").read_bytes()

    def write() -> None:
        with os.fdopen(w, "wb") as f:
            f.write(text)

    writer = threading.Thread(target=write)
    writer.start()
    import subprocess
    import sys

    from conftest import REPO

    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "formation", "validate", f"/dev/fd/{r}"],
                          pass_fds=(r,), capture_output=True, text=True, timeout=60, env=env)
    os.close(r)
    writer.join()
    assert proc.returncode == 0, proc.stderr
    assert "ok (sine_pid: 3 agents" in proc.stdout


def test_a_device_is_refused_without_reading_it(tmp_path: Path) -> None:
    zero = tmp_path / "zero.json"
    zero.symlink_to("/dev/zero")
    _one_line(run_cli(["validate", str(_hybrid_with_policy(tmp_path, zero))], timeout=60),
              "agents[0].controller.policy", "device")
    model = tmp_path / "zero.dpomdp"
    model.symlink_to("/dev/zero")
    _one_line(run_cli(["solve", str(model), "--horizon", "2", "--solver", "jesp"], timeout=60),
              "device")
    _one_line(run_cli(["validate", "/dev/zero"], timeout=60), "/dev/zero:", "device")
    # plot said "no such file" of a file that is there
    _one_line(run_cli(["plot", str(zero)], timeout=60), f"{zero}:", "device")


def test_a_controller_file_that_is_a_pipe_is_named_so(tmp_path: Path) -> None:
    os.mkfifo(tmp_path / "lab.py")
    import yaml

    d = yaml.safe_load((SCENARIOS / "sine_pid.yaml").read_text())
    d["agents"][0]["controller"] = {"type": "python", "factory": "lab.py:Lab"}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(d))
    _one_line(run_cli(["validate", str(path)], timeout=60), "agents[0].controller.factory",
              "lab.py' is a pipe")  # it said "no controller file"


@pytest.mark.parametrize("edit,says", [
    (lambda doc: doc.update(value=10**400), "value: must be a finite number"),
    (lambda doc: doc["agents"][0]["tree"].update({"": 10**5000}), "action inf not in"),
])
def test_a_policy_with_numbers_beyond_range_is_refused(tmp_path: Path, edit, says) -> None:
    # 1 and 400 zeros: OverflowError in isfinite; a 5000-digit action: ValueError from json
    doc = json.loads(POLICY.read_text())
    edit(doc)
    policy = tmp_path / "p.json"
    import sys

    limit = sys.get_int_max_str_digits()
    sys.set_int_max_str_digits(0)
    try:
        policy.write_text(json.dumps(doc))
    finally:
        sys.set_int_max_str_digits(limit)
    _one_line(run_cli(["validate", str(_hybrid_with_policy(tmp_path, policy))], timeout=60),
              "agents[0].controller.policy", says)


def _npz(path: Path, members: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return path


def test_a_native_model_whose_array_header_claims_too_much_is_refused(tmp_path: Path) -> None:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(
        buf, {"descr": "<f8", "fortran_order": False, "shape": (100_000, 100_000)})
    model = _npz(tmp_path / "bomb.npz", {"transition.npy": buf.getvalue()})
    _one_line(run_cli(["solve", str(model), "--horizon", "2", "--solver", "jesp"], timeout=60),
              f"{model}:", "claims more memory")
    # eight bytes of text: numpy took them for a pickle ("contains pickled (object) data")
    text = tmp_path / "text.npz"
    text.write_text("hello\n\n\n")
    _one_line(run_cli(["solve", str(text), "--horizon", "2", "--solver", "jesp"], timeout=60),
              f"{text}:", "not an .npz archive")


def test_rewards_that_overflow_a_value_are_refused_and_nothing_is_written(tmp_path: Path) -> None:
    # solve reported value=inf, exit 0, and wrote "value": Infinity, which load_policy refuses
    text = (DPOMDP / "dectiger.dpomdp").read_text()
    model = tmp_path / "huge.dpomdp"
    model.write_text(text + "\nR: listen listen : * : * : * : 1e308\n")
    out = tmp_path / "p.json"
    for solver in ("brute-force", "exact"):
        _one_line(run_cli(["solve", str(model), "--horizon", "2", "--solver", solver,
                           "--out", str(out)], timeout=120),
                  f"{model}:", "scale the rewards down")
    assert not out.exists()
    # within range, as before
    ok = tmp_path / "big.dpomdp"
    ok.write_text(text + "\nR: listen listen : * : * : * : 1e200\n")
    proc = run_cli(["solve", str(ok), "--horizon", "2", "--solver", "exact", "--out", str(out)],
                   timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "value=2e+200" in proc.stdout


def test_set_into_a_list_the_scenario_lacks_says_so(tmp_path: Path) -> None:
    # it said "sine_pid.yaml:10: faults: Input should be a valid list", line 10 being name:
    line = _one_line(run_cli(["validate", str(SCENARIOS / "sine_pid.yaml"), "--set",
                              "faults.0.agent=1"]), "faults is not in the scenario")
    assert "valid list" not in line


def test_an_unwritable_log_is_blamed_on_out_and_a_defaulted_summary_on_out_too(
        tmp_path: Path) -> None:
    # the summary beside the log was probed first: "/proc/x.json: --summary", an option and
    # a path the user never typed
    _one_line(run_cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--out", "/proc/x.mcap"]),
              "/proc/x.mcap: --out: cannot write")
    (tmp_path / "r.json").mkdir()
    _one_line(run_cli(["run", str(SCENARIOS / "sine_pid.yaml"), "--out",
                       str(tmp_path / "r.mcap")]),
              f"{tmp_path / 'r.json'}: the summary beside --out: is a directory")
    assert not (tmp_path / "r.mcap").exists()
