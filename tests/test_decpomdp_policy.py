"""Policy files (formation-policy/1), the per-agent executor, and the ``solve`` CLI module."""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import numpy as np
import pytest

from formation.decpomdp.cli import configure, execute
from formation.decpomdp.evaluate import TreePolicy, evaluate
from formation.decpomdp.policy import load_policy, policy_document, save_policy, save_result
from formation.decpomdp.solvers import exact, stationary
from formation.errors import ConfigError, ModelError

DPOMDP = Path("/work/shared/dpomdp")
TIGER = str(DPOMDP / "dectiger.dpomdp")


def load(name: str):
    from formation.decpomdp import dpomdp_io
    loader = getattr(dpomdp_io, "load_model", None) or dpomdp_io.read_dpomdp
    return loader(str(DPOMDP / f"{name}.dpomdp"))


@pytest.fixture(scope="module")
def tiger():
    return load("dectiger")


def test_tree_file_round_trip_and_format(tiger, tmp_path):
    res = exact(tiger, 3, restarts=2)
    path = save_result(tmp_path / "p.json", tiger, res)
    doc = json.loads(path.read_text())
    assert doc["format"] == "formation-policy/1" and doc["kind"] == "tree" and doc["horizon"] == 3
    assert doc["actions"][0] == ["listen", "open-left", "open-right"]
    assert set(doc["agents"][0]["tree"]) == {"", "0", "1", "0,0", "0,1", "1,0", "1,1"}
    pf = load_policy(path, expect_agents=2, expect_actions=tiger.action_names,
                     expect_observations=tiger.observation_names)
    assert pf.value == pytest.approx(res.value)
    assert evaluate(tiger, pf.joint_policy()).value == pytest.approx(res.value, abs=1e-12)


def test_tree_executor_restarts_every_h_steps(tiger, tmp_path):
    tree = np.arange(7) % 3     # distinct actions per history so the path is visible
    pol = TreePolicy(3, (tree, tree))
    pf = load_policy(save_policy(tmp_path / "t.json", tiger, pol))
    a = pf.agent(1)
    # step 0: root; step 1: history (1,); step 2: (1, 0); step 3: new tree, root again
    seq = [a.act(None), a.act(1), a.act(0), a.act(1), a.act(0), a.act(1)]
    idx = {(): 0, (0,): 1, (1,): 2, (0, 0): 3, (0, 1): 4, (1, 0): 5, (1, 1): 6}
    assert seq == [tree[idx[()]], tree[idx[(1,)]], tree[idx[(1, 0)]],
                   tree[idx[()]], tree[idx[(0,)]], tree[idx[(0, 1)]]]
    a.reset()
    assert a.act(1) == tree[0]   # the observation at a tree's first step is ignored
    with pytest.raises(ModelError, match="observation"):
        a.act(5)


def test_stationary_file_and_executor(tmp_path):
    m = load("recycling")
    res = stationary(m)
    path = save_result(tmp_path / "s.json", m, res)
    doc = json.loads(path.read_text())
    assert doc["kind"] == "stationary" and doc["horizon"] is None
    assert doc["value_undiscounted"] is None and "initial" in doc["agents"][0]
    pf = load_policy(path)
    assert evaluate(m, pf.joint_policy(), m.discount).value == pytest.approx(res.value, abs=1e-12)
    a = pf.agent(0)
    assert a.act(None) == res.policy.initial[0]                  # first step: designated action
    assert [a.act(o) for o in (0, 1, 0)] == [int(res.policy.maps[0][o]) for o in (0, 1, 0)]
    # one agent without "initial": the value would drop every agent's, the executors not
    doc["agents"][1].pop("initial")
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelError) as err:
        load_policy(path)
    assert err.value.field == "agents[1].initial" and "other agents" in str(err.value)
    # without "initial" the map is applied to the first observation
    doc["agents"][0].pop("initial")
    path.write_text(json.dumps(doc))
    b = load_policy(path).agent(0)
    assert b.act(1) == int(res.policy.maps[0][1])
    b.reset()
    with pytest.raises(ModelError, match="initial"):
        b.act(None)
    # misspelt, "initial" was ignored and the map applied to the first observation, which
    # the solver's value does not assume
    doc["agents"][0]["intial"] = int(res.policy.initial[0])
    path.write_text(json.dumps(doc))
    with pytest.raises(ModelError) as err:
        load_policy(path)
    assert err.value.field == "agents[0].intial" and "unknown field" in str(err.value)


def _write(tmp_path, doc):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc))
    return p


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d.update(format="other/1"), "format"),
    (lambda d: d.pop("kind"), "kind"),
    (lambda d: d.update(kind="graph"), "kind"),
    (lambda d: d.update(horizon=0), "horizon"),
    (lambda d: d.update(discount=1.5), "discount"),
    (lambda d: d.update(n_agents=3), "actions"),
    (lambda d: d["agents"][1]["tree"].update({"": 7}), "agents[1].tree['']"),
    (lambda d: d["agents"][0]["tree"].update({"0,0,0": 1}), "agents[0].tree['0,0,0']"),
    (lambda d: d["agents"][0]["tree"].update({"x": 1}), "agents[0].tree['x']"),
    (lambda d: d["agents"][0]["tree"].pop(""), "agents[0].tree"),
    # int() accepts these, the executor's lookup ("1") would not find them in flight
    (lambda d: d["agents"][0]["tree"].update({"01": 1}), "agents[0].tree['01']"),
    (lambda d: d["agents"][0]["tree"].update({" 1": 1}), "agents[0].tree[' 1']"),
    (lambda d: d["agents"][1]["tree"].update({"+0": 1}), "agents[1].tree['+0']"),
    (lambda d: d["agents"].pop(), "agents"),
    # unknown keys were ignored without a word, as a misspelt optional one would be
    (lambda d: d.update(solvr="x"), "solvr"),
    (lambda d: d["agents"][1].update(initial=0), "agents[1].initial"),  # a tree has none
])
def test_malformed_files_name_the_field(tiger, tmp_path, mutate, field):
    doc = policy_document(tiger, TreePolicy(2, (np.zeros(3, int), np.zeros(3, int))), solver="x")
    mutate(doc)
    p = _write(tmp_path, doc)
    with pytest.raises(ModelError) as err:
        load_policy(p)
    assert err.value.field == field and err.value.source == str(p)


def test_policy_file_not_utf8_is_a_model_error_and_a_bom_is_accepted(tiger, tmp_path):
    """A byte that is not UTF-8 escaped load_policy as UnicodeDecodeError (a traceback from
    the flight's policy loading); a Windows byte-order mark was 'not JSON'."""
    from formation.control.policy_exec import load_agent_policy
    good = save_policy(tmp_path / "p.json", tiger,
                       TreePolicy(2, (np.zeros(3, int), np.zeros(3, int))), solver="x")
    bad = tmp_path / "bad.json"
    bad.write_bytes(b"\xff" + good.read_bytes())
    with pytest.raises(ModelError, match="byte 0 is not UTF-8") as err:
        load_policy(bad)
    assert err.value.source == str(bad)
    with pytest.raises(ConfigError, match="not UTF-8") as err:
        load_agent_policy(bad, 0, n_agents=2, n_actions=3, n_observations=2, field="policy")
    assert err.value.field == "policy"
    bom = tmp_path / "bom.json"
    bom.write_bytes(b"\xef\xbb\xbf" + good.read_bytes())
    assert load_policy(bom).agents == load_policy(good).agents


def test_non_canonical_tree_key_was_accepted_then_failed_in_flight(tiger, tmp_path):
    doc = policy_document(tiger, TreePolicy(2, (np.zeros(3, int), np.zeros(3, int))), solver="x")
    tree = doc["agents"][0]["tree"]
    tree["01"] = tree.pop("1")          # same history, written with a leading zero
    with pytest.raises(ModelError, match="no spaces or leading zeros"):
        load_policy(_write(tmp_path, doc))


def test_tree_policy_with_an_absurd_horizon_is_refused_on_load(tiger, tmp_path):
    """A file with 'horizon': 10**30 and just the root validated; joint_policy() then
    computed 2 ** (10**30 - 1) as a Python integer, for ever."""
    import signal
    doc = policy_document(tiger, TreePolicy(2, (np.zeros(3, int), np.zeros(3, int))), solver="x")
    doc["horizon"] = 10 ** 30
    for a in doc["agents"]:
        a["tree"] = {"": 0}
    path = _write(tmp_path, doc)

    def hung(*_):
        raise TimeoutError("load_policy / joint_policy did not return")
    old = signal.signal(signal.SIGALRM, hung)
    signal.alarm(20)
    try:
        with pytest.raises(ModelError, match="more than 10,000,000 nodes") as err:
            load_policy(path).joint_policy()
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)
    assert err.value.field == "horizon"
    doc["horizon"] = 23                                  # 2^23 - 1 nodes: still accepted
    assert load_policy(_write(tmp_path, doc)).horizon == 23


def test_expectations_are_checked(tiger, tmp_path):
    p = save_policy(tmp_path / "p.json", tiger, TreePolicy(2, (np.zeros(3, int), np.zeros(3, int))))
    with pytest.raises(ModelError) as err:
        load_policy(p, expect_agents=3)
    assert err.value.field == "n_agents"
    with pytest.raises(ModelError) as err:
        load_policy(p, expect_actions=[["a", "b", "c"], ["listen", "open-left", "open-right"]])
    assert err.value.field == "actions[0]"
    with pytest.raises(ModelError) as err:
        load_policy(p, expect_observations=[["hear-left", "hear-right"], ["x", "y"]])
    assert err.value.field == "observations[1]"
    (tmp_path / "junk.json").write_text("{not json")
    with pytest.raises(ModelError) as err:
        load_policy(tmp_path / "junk.json")
    assert err.value.line == 1
    with pytest.raises(ModelError):
        load_policy(tmp_path / "missing.json")


# --------------------------------------------------------------------------- CLI
def run_cli(argv, capsys):
    parser = argparse.ArgumentParser()
    configure(parser)
    code = execute(parser.parse_args(argv))
    return code, capsys.readouterr().out


def test_cli_json_and_policy_file(tmp_path, capsys):
    out_path = tmp_path / "tiger.json"
    code, out = run_cli([TIGER, "--horizon", "3", "--solver", "exact", "--json",
                         "--out", str(out_path)], capsys)
    assert code == 0
    res = json.loads(out)
    assert res["value"] == pytest.approx(5.19081, abs=1e-4)
    assert res["value_undiscounted"] == pytest.approx(5.19081, abs=1e-4)
    assert res["solver"] == "exact" and res["horizon"] == 3 and res["time_s"] >= 0
    assert load_policy(out_path).value == pytest.approx(res["value"])


def test_cli_discount_and_other_solvers(capsys):
    _, out = run_cli([TIGER, "--horizon", "2", "--solver", "dp-jesp", "--discount", "0.9",
                      "--restarts", "3", "--seed", "2", "--json"], capsys)
    res = json.loads(out)
    assert res["discount"] == 0.9 and res["value"] <= -3.8 + 1e-9
    assert isinstance(res["value_undiscounted"], float)   # the plain sum is reported too
    _, out = run_cli([TIGER, "--horizon", "inf", "--solver", "stationary", "--discount", "0.9",
                      "--json"], capsys)
    res = json.loads(out)
    assert res["horizon"] is None and res["value_undiscounted"] is None
    _, out = run_cli([TIGER, "--horizon", "2", "--solver", "brute-force"], capsys)
    assert "value=-4" in out


@pytest.mark.parametrize("argv,exc", [
    ([TIGER, "--horizon", "inf", "--solver", "exact"], ConfigError),
    ([TIGER, "--horizon", "3", "--solver", "stationary"], ConfigError),
    ([TIGER, "--horizon", "zero", "--solver", "exact"], ConfigError),
    ([TIGER, "--horizon", "2", "--solver", "exact", "--agents", "3"], ConfigError),
    ([TIGER, "--horizon", "inf", "--solver", "stationary"], ConfigError),   # file discount is 1
    ([TIGER, "--horizon", "6", "--solver", "brute-force"], ConfigError),
    (["/nonexistent/model.dpomdp", "--horizon", "2", "--solver", "exact"], ModelError),
    ([str(DPOMDP / "example.dpomdp"), "--horizon", "2", "--solver", "exact"], ModelError),
])
def test_cli_errors_are_config_errors(argv, exc, capsys):
    with pytest.raises(exc):
        run_cli(argv, capsys)


def test_cli_stationary_discount_one_given_is_not_blamed_on_the_file(capsys):
    """recycling's discount is 0.9: --discount 1 was answered "recycling has 1.0; pass
    --discount", sending the user to the option just given."""
    with pytest.raises(ConfigError) as info:
        run_cli([str(DPOMDP / "recycling.dpomdp"), "--horizon", "inf", "--solver", "stationary",
                 "--discount", "1"], capsys)
    assert "the discount given is 1.0" in info.value.message
    assert "recycling has" not in info.value.message
    with pytest.raises(ConfigError, match=r"\(dectiger has 1.0\); pass --discount"):
        run_cli([TIGER, "--horizon", "inf", "--solver", "stationary"], capsys)


def test_hybrid_policy_file_for_the_controller(tmp_path, capsys):
    """builder -> exact h=2 policy -> file -> per-agent executors, as the hybrid controller runs it."""
    from formation.decpomdp.builders import hybrid
    m = hybrid(3)
    out = tmp_path / "hybrid.json"
    code, text = run_cli(["hybrid", "--agents", "3", "--horizon", "2", "--solver", "exact",
                          "--discount", "0.9", "--json", "--out", str(out)], capsys)
    res = json.loads(text)
    assert code == 0 and res["n_agents"] == 3
    assert res["value"] == pytest.approx(33.66076, abs=1e-4)
    assert res["value_undiscounted"] == pytest.approx(35.59529, abs=1e-4)
    pf = load_policy(out, expect_agents=3, expect_actions=m.action_names,
                     expect_observations=m.observation_names)
    assert len(pf.agents[0]["tree"]) == 9            # root + one entry per observation
    agents = [pf.agent(i) for i in range(3)]
    for a in agents:
        first = a.act(None)
        assert 0 <= first < 27 and 0 <= a.act(3) < 27
        assert a.act(5) == first                      # h = 2: the tree restarts
    assert evaluate(m, pf.joint_policy(), 0.9).value == pytest.approx(res["value"], abs=1e-9)


def test_cli_exact_stopped_by_time_limit_says_so_in_plain_output(capsys):
    """A search cut short by --time-limit printed the same line as a proven optimum; the
    flag was only in --json."""
    code, out = run_cli([TIGER, "--horizon", "6", "--solver", "exact", "--time-limit", "0.01",
                         "--restarts", "1"], capsys)
    assert code == 0
    line, = out.strip().splitlines()
    # the bound exists only when the root's own game finished in time (machine-dependent at
    # 10 ms; the limit is also checked inside a game): either way the line must say it
    assert re.search(r"not proven optimal \(time limit; upper bound (n/a|-?\d[\d.e+-]*)\)$",
                     line), line
    _, out = run_cli([TIGER, "--horizon", "3", "--solver", "exact"], capsys)
    assert "proven" not in out


def test_cli_builder_agents_option(capsys):
    _, out = run_cli(["detached", "--agents", "2", "--horizon", "2", "--solver", "dp-jesp",
                      "--json"], capsys)
    assert json.loads(out)["n_agents"] == 2
    with pytest.raises(ConfigError):
        run_cli(["detached", "--agents", "1", "--horizon", "2", "--solver", "exact"], capsys)
    with pytest.raises(ConfigError, match="stationary"):   # 27^5 initial joint actions: refused, not swapped
        run_cli(["hybrid", "--agents", "5", "--horizon", "inf", "--solver", "stationary"], capsys)


def test_cli_solves_a_factored_native_file_as_the_builder_model(tmp_path, capsys):
    """save_native(hybrid_factored(5)) wrote a 15 kB file that solve refused: load_model
    built T densely (6.84 GiB > 2 GiB) and the message pointed at load_native_factored, a
    Python function. It is now solved on demand, as 'hybrid --agents 5' is."""
    from formation.decpomdp.builders import hybrid_factored
    from formation.decpomdp.dpomdp_io import save_native
    path = save_native(hybrid_factored(5), tmp_path / "hybrid5.npz")
    argv = ["--horizon", "2", "--solver", "dp-jesp", "--restarts", "2", "--json"]
    _, out = run_cli([str(path), *argv], capsys)
    from_file = json.loads(out)
    _, out = run_cli(["hybrid", "--agents", "5", *argv], capsys)
    built = json.loads(out)
    assert from_file["n_agents"] == 5
    assert from_file["value"] == built["value"] and from_file["restart_values"] == built["restart_values"]


# ------------------------------------------------------------------ bad input through the real CLI
def _one_line_exit_2(proc, *fragments):
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    for f in fragments:
        assert f in lines[0], lines[0]
    return lines[0]


@pytest.mark.parametrize("extra,field", [
    (["--seed", "-5"], "seed"),                 # was a numpy ValueError traceback, exit 1
    (["--time-limit", "-1"], "time-limit"),     # was accepted and ignored
    (["--time-limit", "nan"], "time-limit"),
])
def test_cli_bad_numbers_exit_2_one_line_nothing_written(extra, field, tmp_path):
    from conftest import run_cli as run_process
    out = tmp_path / "p.json"
    proc = run_process(["solve", TIGER, "--horizon", "2", "--solver", "exact",
                        "--out", str(out), *extra], timeout=120)
    _one_line_exit_2(proc, f"{field}:")
    assert not out.exists()


@pytest.mark.parametrize("solver", ["brute-force", "jesp", "dp-jesp", "exact"])
@pytest.mark.parametrize("horizon", ["40", "99999999999999999999"])
def test_cli_huge_horizon_is_refused_at_once(solver, horizon, tmp_path):
    """Was: brute force computing A ** (O^h) as a Python integer for ever, the others a
    MemoryError traceback (exit 1) while allocating 8 TiB policy trees."""
    from conftest import run_cli as run_process
    out = tmp_path / "p.json"
    proc = run_process(["solve", TIGER, "--horizon", horizon, "--solver", solver,
                        "--out", str(out)], timeout=60)
    _one_line_exit_2(proc, "horizon:", "too long")
    assert not out.exists()


def test_brute_force_count_beyond_4300_digits_is_a_limit_error(tiger):
    """3^8191 joint policies at h = 14: formatting the count raised Python's int-to-str
    ValueError instead of the SolverLimitError."""
    from formation.decpomdp.solvers import SolverLimitError, brute_force
    from formation.decpomdp.solvers.jesp import _exhaustive_response
    with pytest.raises(SolverLimitError, match=r"about 10\^15633"):
        brute_force(tiger, 14)
    tree = TreePolicy(14, tuple(np.zeros(2 ** 14 - 1, dtype=np.int64) for _ in range(2)))
    with pytest.raises(SolverLimitError, match=r"about 10\^7817 trees for agent 0"):
        _exhaustive_response(tiger, tree, 0, 1.0, 20_000)


def test_exact_evaluation_refuses_a_horizon_whose_histories_do_not_fit(tiger):
    """dectiger has 4^t reachable joint observation histories: the forward pass had no bound
    (dp-jesp at h = 22 passed 11 GB); now a limit error naming the stage and the horizon.
    Shorter horizons still evaluate."""
    from formation.decpomdp.evaluate import EvaluationLimitError, evaluate_tree, forward_stages
    zeros = lambda h: TreePolicy(h, tuple(np.zeros(2 ** h - 1, dtype=np.int64) for _ in range(2)))
    assert evaluate_tree(tiger, zeros(6)).value == pytest.approx(-12.0)   # listen six times
    # 4^3 histories x (2 states + 2 indices) = 256 numbers fit in 600, 4^4 x 4 do not
    assert len(list(forward_stages(tiger, zeros(4), max_elements=600))) == 4
    with pytest.raises(EvaluationLimitError, match="stage 4 .* horizon 8") as info:
        list(forward_stages(tiger, zeros(8), max_elements=600))
    assert isinstance(info.value, ConfigError) and info.value.field == "horizon"


def test_exact_evaluation_in_chunks_gives_the_same_numbers(tiger):
    """The forward pass runs in chunks of histories (hybrid N = 4 at h = 3: 1.08 GB -> 0.49 GB
    peak); chunked and unchunked stages are identical."""
    import formation.decpomdp.evaluate as ev
    from formation.decpomdp.solvers.jesp import random_tree_policy
    pol = random_tree_policy(tiger, 7, np.random.default_rng(4))
    whole = [(a.copy(), [i.copy() for i in ind]) for _, a, ind, _ in ev.forward_stages(tiger, pol)]
    saved = ev.FORWARD_CHUNK_ELEMENTS
    try:
        ev.FORWARD_CHUNK_ELEMENTS = 8 * 3          # three histories per chunk
        chunked = [(a, ind) for _, a, ind, _ in ev.forward_stages(tiger, pol)]
    finally:
        ev.FORWARD_CHUNK_ELEMENTS = saved
    assert len(whole) == len(chunked) == 7
    for (a1, i1), (a2, i2) in zip(whole, chunked):
        assert np.array_equal(a1, a2) and all(np.array_equal(x, y) for x, y in zip(i1, i2))


# "x" * 300: a name no file system takes made the check's own stat() a traceback
@pytest.mark.parametrize("out", [".", "sub", "sub/", "missing/p.json", "x" * 300 + ".json"])
def test_cli_unwritable_out_exit_2_and_nothing_left_behind(out, tmp_path):
    """--out . was a ValueError traceback (Path('.').with_name), --out DIR exited 2 but left
    DIR.tmp behind; both are now refused before the solve, with nothing written."""
    from conftest import run_cli as run_process
    work = tmp_path / "work"
    (work / "sub").mkdir(parents=True)
    proc = run_process(["solve", TIGER, "--horizon", "2", "--solver", "exact", "--out", out],
                       cwd=work, timeout=120)
    _one_line_exit_2(proc, "cannot write policy")
    left = sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*"))
    assert left == ["work", "work/sub"]


def test_cli_out_in_a_folder_this_user_may_not_write_is_refused_before_the_solve(tmp_path):
    """The folder was found unwritable only when the policy was saved: the solve ran (minutes
    for an exact one) and its value was lost behind 'Permission denied'. Root writes any
    folder: its capabilities are dropped."""
    import os
    import shutil
    import subprocess
    import sys
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    prefix = []
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("root, and no setpriv to drop the capability that writes any folder")
        prefix = ["setpriv", "--bounding-set=-all", "--inh-caps=-all"]
    repo = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=str(repo) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    # brute force at h = 3 is refused by the solve itself: only a check made before it can
    # name the folder
    proc = subprocess.run([*prefix, sys.executable, "-m", "formation", "solve", TIGER,
                           "--horizon", "3", "--solver", "brute-force",
                           "--out", str(locked / "p.json")],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    _one_line_exit_2(proc, "cannot write policy", "is not writable")
    assert proc.stdout == "" and list(locked.iterdir()) == []


def test_save_policy_into_a_directory_leaves_no_temp_file(tiger, tmp_path):
    result = exact(tiger, 2)
    for target in (tmp_path, tmp_path / "."):
        with pytest.raises(IsADirectoryError):
            save_result(target, tiger, result)
    assert list(tmp_path.parent.glob(tmp_path.name + "*.tmp")) == []
    assert list(tmp_path.iterdir()) == []
    save_result(tmp_path / "p.json", tiger, result)     # a file path still works
    assert [p.name for p in tmp_path.iterdir()] == ["p.json"]


def test_exact_evaluation_of_hybrid_four_agents_h3_fits_the_limit():
    """1.4 M reachable histories at stage 2 (4,096 joint observations): within the forward
    pass's limit, so dp-jesp still plans hybrid N = 4 at h = 3 (63.8982 with 2 restarts)."""
    from formation.decpomdp.builders import hybrid_factored
    from formation.decpomdp.evaluate import evaluate_tree, forward_stages
    from formation.decpomdp.ondemand import from_factored
    from formation.decpomdp.solvers.jesp import random_tree_policy
    m = from_factored(hybrid_factored(4))
    pol = random_tree_policy(m, 3, np.random.default_rng(0))
    sizes = [len(a) for _, a, _, _ in forward_stages(m, pol)]
    assert sizes == [1, 2416, 1436794]
    ev = evaluate_tree(m, pol, 0.9)
    assert ev.stage_rewards[0] == pytest.approx(16.25) and np.isfinite(ev.value)


@pytest.mark.parametrize("solver", ["jesp", "dp-jesp"])
def test_cli_time_limit_stops_jesp_restarts(solver, capsys):
    """--time-limit was taken and ignored by jesp and dp-jesp: exhaustive JESP on
    fireFighting h = 3 ran past a minute per restart with a 50 s limit given."""
    _, out = run_cli([TIGER, "--horizon", "2", "--solver", solver, "--restarts", "40",
                      "--time-limit", "1e-9", "--json"], capsys)
    res = json.loads(out)
    assert res["restarts"] == 1 and len(res["restart_values"]) == 1   # the first always runs
    _, out = run_cli([TIGER, "--horizon", "2", "--solver", solver, "--restarts", "3",
                      "--json"], capsys)
    assert json.loads(out)["restarts"] == 3


@pytest.mark.parametrize("solver,horizon", [("brute-force", "2"), ("stationary", "inf")])
def test_cli_time_limit_refused_where_it_cannot_apply(solver, horizon, tmp_path):
    from conftest import run_cli as run_process
    out = tmp_path / "p.json"
    proc = run_process(["solve", TIGER, "--horizon", horizon, "--solver", solver, "--discount",
                        "0.9", "--time-limit", "5", "--out", str(out)], timeout=120)
    _one_line_exit_2(proc, "time-limit:", solver)
    assert not out.exists()
