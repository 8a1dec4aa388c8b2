"""MADP .dpomdp reader/writer, native format and load_model."""

from __future__ import annotations

import itertools
import re
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from formation.decpomdp import builders
from formation.decpomdp.dpomdp_io import (format_dpomdp, load_model, load_native,
                                          load_native_factored, parse_dpomdp, read_dpomdp,
                                          save_native, write_dpomdp)
from formation.decpomdp.model import joint_components, joint_index
from formation.errors import ModelError
from conftest import DPOMDP_DIR

BENCH = DPOMDP_DIR

# name: (agents, states, actions per agent, observations per agent, discount)
SIZES = {
    "2generals": (2, 2, (2, 2), (2, 2), 1.0),
    "Grid3x3corners": (2, 81, (5, 5), (9, 9), 1.0),
    "GridSmall": (2, 16, (5, 5), (2, 2), 0.9),
    "Mars": (2, 256, (6, 6), (8, 8), 1.0),
    "boxPushingUAI07": (2, 100, (4, 4), (5, 5), 1.0),
    "broadcastChannel": (2, 4, (2, 2), (2, 2), 1.0),
    "dectiger": (2, 2, (3, 3), (2, 2), 1.0),
    "dectiger_skewed": (2, 2, (3, 3), (2, 2), 1.0),
    "fireFighting_2_3_3": (2, 432, (3, 3), (2, 2), 1.0),
    "prisoners": (2, 1, (2, 2), (2, 2), 1.0),
    "recycling": (2, 4, (3, 3), (2, 2), 0.9),
    "relay4": (2, 4, (3, 3), (3, 3), 0.95),
}

pytestmark = pytest.mark.skipif(not BENCH.is_dir(), reason="benchmark files not present")


def _dectiger_text() -> str:
    return (BENCH / "dectiger.dpomdp").read_text()


def brute_force_h2(model, gamma: float = 1.0) -> float:
    """Optimal value of horizon 2 by enumerating every decentralised policy (tiny models)."""
    A, Osz, n = model.action_sizes, model.observation_sizes, model.n_agents
    per_agent = [list(itertools.product(range(A[i]), repeat=Osz[i])) for i in range(n)]
    jos = [joint_components(jo, Osz) for jo in range(model.n_joint_observations)]
    best = -np.inf
    for ja0 in range(model.n_joint_actions):
        first = model.initial_belief @ model.R(ja0)
        p = (model.initial_belief @ model.T(ja0))[:, None] * model.O(ja0)   # P(s1, o1)
        for pols in itertools.product(*per_agent):
            second = sum(p[:, jo] @ model.R(joint_index([pols[i][jos[jo][i]] for i in range(n)], A))
                         for jo in range(len(jos)))
            best = max(best, first + gamma * second)
    return best


# ------------------------------------------------------------------ benchmarks parse
@pytest.mark.parametrize("name", sorted(SIZES))
def test_benchmark_parses_with_right_sizes(name):
    m = read_dpomdp(BENCH / f"{name}.dpomdp")
    n, S, A, O, gamma = SIZES[name]
    assert (m.n_agents, m.n_states, m.action_sizes, m.observation_sizes) == (n, S, A, O)
    assert m.discount == gamma
    assert m.transition.shape[1:] == (S, S) and m.observation.shape[1:] == (S, int(np.prod(O)))
    m.validate()


def test_dectiger_contents():
    m = read_dpomdp(BENCH / "dectiger.dpomdp")
    listen = joint_index([0, 0], m.action_sizes)
    assert np.array_equal(m.T(listen), np.eye(2))
    assert np.allclose(m.T(joint_index([1, 2], m.action_sizes)), 0.5)
    assert m.O(listen)[0].tolist() == [0.7225, 0.1275, 0.1275, 0.0225]
    assert np.allclose(m.O(joint_index([1, 1], m.action_sizes)), 0.25)
    assert m.R(listen).tolist() == [-2, -2]
    assert m.R(joint_index([1, 1], m.action_sizes)).tolist() == [-50, 20]
    assert m.R(joint_index([0, 1], m.action_sizes)).tolist() == [-101, 9]
    assert np.array_equal(m.initial_belief, [0.5, 0.5])


@pytest.mark.parametrize("name, gamma, value", [
    ("dectiger", 1.0, -4.0), ("broadcastChannel", 1.0, 2.0), ("recycling", 0.9, 6.8),
    # GridSmall's rewards are 'R: * : * : s2 : * : r' lines that add T(s2|s,a) r:
    ("GridSmall", 1.0, 0.91)])
def test_values_match_literature(name, gamma, value):
    assert brute_force_h2(read_dpomdp(BENCH / f"{name}.dpomdp"), gamma) == pytest.approx(value)


def test_start_forms():
    assert read_dpomdp(BENCH / "broadcastChannel.dpomdp").initial_belief.tolist() == [0, 0, 0, 1]
    assert read_dpomdp(BENCH / "relay4.dpomdp").initial_belief.tolist() == [0, 0, 0, 1]
    assert read_dpomdp(BENCH / "dectiger_skewed.dpomdp").initial_belief.tolist() == [0.8, 0.2]
    ff = read_dpomdp(BENCH / "fireFighting_2_3_3.dpomdp").initial_belief
    assert np.count_nonzero(ff) == 27 and np.allclose(ff[ff > 0], 1 / 27)
    head = ("agents: 2\ndiscount: 1\nvalues: reward\nstates: a b c d\n{start}\nactions:\n1\n1\n"
            "observations:\n1\n1\nT: * :\nidentity\nO: * :\nuniform\n")
    b = lambda start: parse_dpomdp(head.format(start=start)).initial_belief.tolist()
    assert b("start exclude: b 3") == [0.5, 0, 0.5, 0]
    assert b("start include: 1 c") == [0, 0.5, 0.5, 0]
    assert b("start: 2") == [0, 0, 1, 0]
    assert b("start: d") == [0, 0, 0, 1]
    assert b("start:\nuniform") == [0.25] * 4
    assert b("start:\n0.1 0.2 0.3 0.4") == [0.1, 0.2, 0.3, 0.4]


_FORMS_TEXT = """agents: 2
discount: 0.5
values: reward
states: x y
start:
uniform
actions:
p q
2
observations:
2
u v
# matrix, then a row, then one entry overwrite earlier lines
T: * :
0.5 0.5
0.5 0.5
T: p * : x :
1 0
T: 3 : y : x : 0.25
T: 3 : y : y : 0.75
O: * :
uniform
O: q 1 : * : 1 * : 0
O: q 1 : * : 0 u : 1
O: q 1 : * : 0 v : 0
# R: set, then add T*r, then add T*O*r: order matters
R: * : * : * : * : 1
R: p 0 : x : y : * : 10
R: q 1 : y : x : 0 u : 8
R: q 1 : y : y : 0 v : 100
R: p 1 : x : x :
1 2 3 4
R: q 0 : y :
4 0 0 0
0 0 0 8
"""


def test_forms_and_overwrites_and_reward_order():
    text = _FORMS_TEXT
    m = parse_dpomdp(text)
    assert m.transition.shape == (4, 2, 2)
    assert m.T(0)[0].tolist() == [1, 0] and m.T(1)[0].tolist() == [1, 0]
    assert m.T(2)[0].tolist() == [0.5, 0.5]
    assert m.T(3)[1].tolist() == [0.25, 0.75]
    assert m.O(3)[0].tolist() == [1, 0, 0, 0] and m.O(2)[0].tolist() == [0.25] * 4
    # (p, 0) from x: T(y|x) = 0 so adding 10 changes nothing; (q, 1) from y: 1 + 0.25*1*8
    # (O(0u|y) = 1), and the 100 meets O(0v|y) = 0.
    assert m.R(0).tolist() == [1, 1]
    assert m.R(3).tolist() == [1, 1 + 0.25 * 8]
    # row form: T(x|x,(p,1)) = 1, O uniform: 0.25 (1+2+3+4); matrix form: 0.5*0.25*4 + 0.5*0.25*8
    assert m.R(1).tolist() == [1 + 2.5, 1]
    assert m.R(2).tolist() == [1, 1 + 1.5]
    assert m.reward.shape == (2, 4)


def test_action_independent_O_stays_broadcast():
    m = read_dpomdp(BENCH / "GridSmall.dpomdp")
    assert m.observation.shape == (1, 16, 4)


def test_crlf_and_comments_accepted():
    text = _dectiger_text().replace("\n", "\r\n")
    m = parse_dpomdp(text)
    assert m.n_joint_actions == 9


def _many_agents_text(n: int, reward_ja: str) -> str:
    return (f"agents: {n}\ndiscount: 1\nvalues: reward\nstates: 2\nstart:\nuniform\n"
            "actions:\n" + "10\n" * n + "observations:\n" + "1\n" * n +
            "T: * :\nuniform\nO: * :\nuniform\n" + f"R: {reward_ja} : * : * : * : 1\n")


@pytest.mark.parametrize("case,n,max_bytes,reward_ja", [
    ("small-partial", 6, 2**20, "* * * * * 0"),       # R would be 16 MB: was accepted
    ("small-one", 6, 2**20, "0 0 0 0 0 0"),
    ("huge-one", 12, None, " ".join(["0"] * 12)),      # was numpy's "Unable to allocate"
    ("huge-partial", 12, None, " ".join(["*"] * 11 + ["0"])),   # was 8 GB and 50 s
])
def test_joint_action_statement_past_max_bytes_is_refused_before_allocating(
        case, n, max_bytes, reward_ja):
    """R had no size check when it became per joint action, and a partial wildcard built its
    index array of up to JA entries before anything was checked."""
    kwargs = {} if max_bytes is None else {"max_bytes": max_bytes}
    text = _many_agents_text(n, reward_ja)
    started = time.perf_counter()
    with pytest.raises(ModelError) as info:
        parse_dpomdp(text, source="many.dpomdp", **kwargs)
    assert time.perf_counter() - started < 5.0
    assert info.value.line == text.count("\n")          # the R line, the last one
    assert "GiB" in str(info.value) and "limit" in str(info.value), str(info.value)


@pytest.mark.parametrize("kind,matrix", [
    ("T", "1 0\n# the second row is short of 1\n0.5 0.4\n"),
    ("O", "0.25 0.25 0.25 0.25\n0.25 0.25 0.25 0.15\n"),
])
def test_bad_matrix_row_is_reported_at_its_own_line(kind, matrix):
    """A matrix row that does not sum to 1 was reported at the statement's line, however
    many rows below it was (fireFighting: 432 rows per T matrix)."""
    text = _dectiger_text() + f"{kind}: open-left open-left :\n" + matrix
    err = _error(text)
    lines = text.split("\n")
    assert err.line == len(lines) - 1, (err.line, str(err))   # the last row, the bad one
    assert "sums to 0.9" in err.message
    # a later per-entry line that breaks a matrix row is the row's last writer
    good = text.replace("0.4\n", "0.5\n").replace("0.15\n", "0.25\n")
    entry = {"T": "tiger-left : tiger-left", "O": "tiger-left : hear-left hear-left"}[kind]
    assert _error(good + f"{kind}: open-left open-left : {entry} : 0.9\n").line == len(lines)


@pytest.mark.parametrize("start", ["start: uniform", "start: 0.5 0.5"])
def test_distribution_on_the_start_line_says_where_it_goes(start):
    """'start: uniform' was "unknown state name 'uniform'"."""
    text = _dectiger_text()
    assert "start: \nuniform" in text or "start:\nuniform" in text
    text = re.sub(r"start: ?\nuniform", start, text)
    err = _error(text)
    assert err.field == "start" and "distribution (or 'uniform') on the next line" in err.message
    assert err.line == text.split("\n").index(start) + 1


def test_byte_order_mark_and_lone_cr_line_ends_accepted(tmp_path):
    """A UTF-8 BOM (Notepad) failed at line 1 with "got '\\ufeff'"; CR-only line ends made
    the whole file one comment line ("file ends before the 'agents:' header entry")."""
    want = parse_dpomdp(_dectiger_text())
    path = tmp_path / "bom.dpomdp"
    path.write_bytes(b"\xef\xbb\xbf" + _dectiger_text().encode())
    for m in (read_dpomdp(path), parse_dpomdp(_dectiger_text().replace("\n", "\r"))):
        assert np.array_equal(m.transition, want.transition)
        assert np.array_equal(m.observation, want.observation)
        assert np.array_equal(m.reward, want.reward)
    # line numbers still count CR-ended lines
    bad = _dectiger_text().replace("hear-left hear-left : 0.7225", "hear-middle hear-left : 0.7225")
    line = next(i for i, t in enumerate(bad.split("\n"), 1) if "hear-middle" in t)
    assert _error(bad.replace("\n", "\r")).line == line


# ------------------------------------------------------------------ errors
def _error(text: str) -> ModelError:
    with pytest.raises(ModelError) as info:
        parse_dpomdp(text, source="bad.dpomdp")
    assert info.value.source == "bad.dpomdp"
    return info.value


def _line_of(text: str, fragment: str) -> int:
    return next(i for i, line in enumerate(text.split("\n"), 1) if fragment in line)


def test_example_dpomdp_rejected_with_line():
    with pytest.raises(ModelError) as info:
        read_dpomdp(BENCH / "example.dpomdp")
    # Agent 2 has 2 actions, so "T: 1 2 :" names an action that does not exist (MADP only checks
    # individual indices against the number of *joint* actions and lets it through).
    assert info.value.line == 199 and "action index 2 out of range" in str(info.value)
    assert str(info.value).startswith(str(BENCH / "example.dpomdp") + ":199: ")


def test_example_dpomdp_state_index_rejected():
    """With the action indices repaired, the deliberately invalid state index is what fails."""
    text = (BENCH / "example.dpomdp").read_text()
    text = re.sub(r"^([TOR]): *([0-9*]) +2 *:", r"\1: \2 1 :", text, flags=re.M)
    err = _error(text)
    assert err.line == 262 and "state index 3 out of range (2 states" in err.message


def test_row_not_summing_to_one(tmp_path):
    text = _dectiger_text().replace("tiger-left : hear-left hear-left : 0.7225",
                                    "tiger-left : hear-left hear-left : 0.6925")
    path = tmp_path / "bad.dpomdp"
    path.write_text(text)
    with pytest.raises(ModelError) as info:
        read_dpomdp(path)
    err = info.value
    assert "row for joint action (listen, listen), next state 'tiger-left' sums to 0.97, not 1" \
        in err.message
    assert err.source == str(path)
    assert err.line == _line_of(text, "O: listen listen : tiger-left : hear-right hear-right")


def test_transition_row_error_names_last_writing_line():
    text = _dectiger_text().replace("T: listen listen :\nidentity",
                                    "T: listen listen :\nidentity\nT: listen listen : 1 : 0 : 0.5")
    err = _error(text)
    assert "T row for joint action (listen, listen), state 'tiger-right' sums to 1.5" in err.message
    assert err.line == _line_of(text, "T: listen listen : 1 : 0 : 0.5")


def test_unknown_name():
    text = _dectiger_text().replace("tiger-right : hear-left hear-left : 0.0225",
                                    "tiger-right : hear-middle hear-left : 0.0225")
    err = _error(text)
    assert err.message == "unknown observation name 'hear-middle'"
    assert err.line == _line_of(text, "hear-middle")


def test_wrong_number_of_entries():
    text = _dectiger_text().replace("O: * :\nuniform", "O: * : tiger-left :\n0.25 0.25 0.5")
    err = _error(text)
    assert "expected 4 entries, got 3" in err.message
    assert err.line == _line_of(text, "0.25 0.25 0.5")


def test_wrong_matrix_rows():
    text = _dectiger_text().replace("T: * :\nuniform", "T: * :\n0.5 0.5")
    err = _error(text)
    assert "expected 2 rows, got 1" in err.message


@pytest.mark.parametrize("old, new, fragment", [
    ("T: listen listen :", "T: listen listen", "syntax error"),
    ("R: listen listen: * : * : * : -2", "R: listen listen:", "syntax error in R statement"),
    ("R: listen listen: * : * : * : -2", "R: listen listen: * : * : * : -2 : 3",
     "syntax error in R statement"),
    ("R: listen listen: * : * : * : -2", "R: listen listen: * : * : * : minus2",
     "expected a number"),
    ("R: listen listen: * : * : * : -2", "Q: listen listen: * : * : * : -2", "syntax error"),
    ("O: * :\nuniform", "O: * :\nuniformly", "expected numbers"),
    ("T: listen listen :", "T: listen listen open-left :", "has 3 components, expected 2"),
    ("T: listen listen :", "T: listen :", "has 1 component"),
    ("T: listen listen :", "T: 9 :", "joint action index 9 out of range"),
    ("discount: 1 ", "discount: one", "discount must be a number"),
    ("values: reward", "values: cost", "not supported"),
    ("states: tiger-left tiger-right", "states: tiger-left tiger-left", "duplicate state"),
    ("start: \nuniform", "start: \n0.5 0.6", "sums to 1.1"),
    ("agents: 2 ", "agents: 3", "'actions:' needs 3 lines (one per agent), found 2"),
])
def test_bad_input_rejected_with_line(old, new, fragment):
    text = _dectiger_text()
    assert old in text
    text = text.replace(old, new, 1)
    err = _error(text)
    assert fragment in err.message
    assert err.line is not None and err.line >= 1


def test_header_order_enforced():
    text = _dectiger_text().replace("discount: 1 \n", "").replace("values: reward\n",
                                                                   "values: reward\ndiscount: 1\n")
    err = _error(text)
    assert "expected 'discount:'" in err.message


def test_unreadable_files(tmp_path):
    with pytest.raises(ModelError, match="file not found"):
        read_dpomdp(tmp_path / "missing.dpomdp")
    binary = tmp_path / "binary.dpomdp"
    binary.write_bytes(b"agents: 2\n\xff\xfe\n")
    with pytest.raises(ModelError, match="not a text file"):
        read_dpomdp(binary)


def test_huge_declarations_refused_before_allocating():
    text = _dectiger_text()
    err = _error(text.replace("states: tiger-left tiger-right", "states: 99999999999"))
    assert "more than this reader supports" in err.message
    many = "\n".join(["1000"] * 4)
    err = _error(text.replace("agents: 2 ", "agents: 4").replace(
        "observations: \nhear-left hear-right\nhear-left hear-right", "observations:\n" + many)
        .replace("actions: \nlisten open-left open-right\nlisten open-left open-right",
                 "actions:\n" + "\n".join(["1"] * 4)))
    assert "too large" in err.message and "GiB" in err.message


def test_memory_guard_on_expansion():
    m = builders.hybrid(2)
    text = format_dpomdp(m).replace("O: * :", "O: 0 0 :", 1)  # O now per joint action
    with pytest.raises(ModelError, match="GiB"):
        parse_dpomdp(text, max_bytes=10_000)


# ------------------------------------------------------------------ speed
@pytest.mark.parametrize("name", ["Mars", "fireFighting_2_3_3", "Grid3x3corners"])
def test_big_files_parse_fast(name):
    start = time.perf_counter()
    read_dpomdp(BENCH / f"{name}.dpomdp")
    assert time.perf_counter() - start < 2.0   # ~0.3 s measured; generous for a loaded machine


# ------------------------------------------------------------------ writer
def _same(a, b):
    assert a.agent_names == b.agent_names and a.state_names == b.state_names
    assert a.action_names == b.action_names and a.observation_names == b.observation_names
    assert a.discount == b.discount
    for attr in ("initial_belief", "transition", "observation", "reward"):
        x, y = getattr(a, attr), getattr(b, attr)
        assert x.shape == y.shape and np.array_equal(x, y), attr


@pytest.mark.parametrize("name", sorted(SIZES))
def test_round_trip_benchmarks(name, tmp_path):
    m = read_dpomdp(BENCH / f"{name}.dpomdp")
    path = write_dpomdp(m, tmp_path / f"{name}.dpomdp")
    _same(m, read_dpomdp(path))
    _assert_madp_grammar(path.read_text(), m)


@pytest.mark.parametrize("make", [lambda: builders.detached(3), lambda: builders.detached(5),
                                  lambda: builders.hybrid(2), lambda: builders.hybrid(3)],
                         ids=["detached3", "detached5", "hybrid2", "hybrid3"])
def test_round_trip_builders(make, tmp_path):
    m = make()
    path = write_dpomdp(m, tmp_path / "m.dpomdp")
    back = read_dpomdp(path)
    _same(m, back)
    text = path.read_text()
    _assert_madp_grammar(text, m)
    assert "\nO: * :\n" in text          # action-independent O written once
    if m.metadata.get("builder") == "hybrid":
        assert "uniform over the other 7" in text   # the wrong-observation rule is in the file


def _assert_madp_grammar(text: str, model) -> None:
    """The constraints of MADP's parser that our lenient reader would not enforce."""
    assert text.endswith("\n") and "\r" not in text
    lines = text.split("\n")[:-1]
    assert all(line.strip() for line in lines), "no blank lines"
    body = [l for l in lines if not l.startswith("#")]
    keys = [l.split(":")[0] for l in body if re.match(r"[a-z]+( include| exclude)?\s*:", l)]
    assert keys == ["agents", "discount", "values", "states",
                                                    "start", "actions", "observations"]
    number = re.compile(r"[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$")
    for line in body:
        if line.startswith(("T:", "O:", "R:")):
            last = line.rsplit(":", 1)[1].strip()
            assert last == "" or number.match(last), line
        assert "#" not in line
    for line in body:
        for tok in line.split():
            assert tok.lower() not in ("nan", "inf", "-inf"), line


def test_writer_uses_17_digits():
    m = builders.detached(3)
    text = format_dpomdp(m)
    assert repr(1 / 37) in text         # the s'=3 observation probability, full precision


def test_writer_refuses_rows_madp_would_reject():
    m = builders.detached(2)
    m.transition = m.transition.copy()
    m.transition[0, 0] *= 1 + 1e-11
    with pytest.raises(ModelError, match="MADP would reject"):
        format_dpomdp(m)


def test_writer_refuses_what_its_reader_would_reject(tmp_path):
    """An initial belief off by 1e-10 and a T entry of -1e-12 pass DecPOMDP.validate (1e-9),
    were written, and the file then failed to read back ('start distribution sums to
    1.0000000001, not 1', 'has a negative entry'). The writer now refuses them."""
    m = builders.detached(2)
    m.initial_belief = np.array([0.25 + 1e-10, 0.25, 0.25, 0.25])
    m.validate()
    with pytest.raises(ModelError, match="initial belief sums to 1.0000000001"):
        write_dpomdp(m, tmp_path / "b0.dpomdp")
    assert not (tmp_path / "b0.dpomdp").exists()
    m = builders.detached(2)
    m.transition = m.transition.copy()
    row = m.transition[0, 0]
    j = int(np.flatnonzero(row == 0)[0]) if (row == 0).any() else None
    k = int(row.argmax())
    row[k] += 1e-12
    if j is None:
        j = (k + 1) % len(row)
        row[j] -= 1e-12
    else:
        row[j] = -1e-12
    m.validate()
    assert (m.transition < 0).any()
    with pytest.raises(ModelError, match="negative entry"):
        format_dpomdp(m)
    m = builders.detached(2)                         # a valid model still round-trips
    text = format_dpomdp(m)
    assert np.array_equal(parse_dpomdp(text).initial_belief, m.initial_belief)


def test_writer_refuses_unwritable_names():
    m = builders.detached(2)
    m.state_names = ("0danger", "b", "c", "d")
    with pytest.raises(ModelError, match="cannot be written"):
        format_dpomdp(m)


# ------------------------------------------------------------------ native + load_model
def test_native_round_trip_dense(tmp_path):
    m = read_dpomdp(BENCH / "Mars.dpomdp")
    path = save_native(m, tmp_path / "mars.npz")
    _same(m, load_native(path))


def test_native_round_trip_factored_is_small(tmp_path):
    m = builders.hybrid(3)
    path = save_native(m, tmp_path / "hybrid3.npz")
    assert path.stat().st_size < 50_000       # factors only, not 19,683 x 8 x 8
    back = load_native(path)
    _same(m, back)
    assert back.metadata["wrong_observation"] == "uniform"
    assert back.metadata["factored"].action_sizes == (27, 27, 27)


def test_native_factored_five_agents(tmp_path):
    fm = builders.hybrid_factored(5)
    path = save_native(fm, tmp_path / "hybrid5.npz")
    assert path.stat().st_size < 1_000_000
    back = load_native_factored(path)
    assert back.factored.action_sizes == (27,) * 5
    ja = [0, 4_000_000, 27 ** 5 - 1]
    assert np.array_equal(back.factored.batch(ja), fm.factored.batch(ja))
    assert np.array_equal(back.observation, fm.observation)
    assert back.metadata["wrong_observation"] == "uniform"
    with pytest.raises(ModelError, match="load_native_factored"):
        load_native(path)
    with pytest.raises(ModelError, match="dense T"):
        load_native_factored(save_native(builders.detached(2), tmp_path / "d.npz"))


def test_native_refusals_are_not_reported_as_broken_files(tmp_path):
    # The size refusal and the wrong-kind refusal were caught by the broad "incomplete or
    # inconsistent" handler and came out as that text around the repr of the real error
    # (the file named twice, in quotes): `formation solve hybrid5.npz` printed it.
    path = save_native(builders.hybrid_factored(5), tmp_path / "hybrid5.npz")
    with pytest.raises(ModelError) as info:
        load_native(path)
    assert info.value.source == str(path)
    assert info.value.message.startswith("dense T for 14,348,907 joint actions")
    assert info.value.message.endswith("load_native_factored reads it without building T")
    dense = save_native(builders.detached(2), tmp_path / "d.npz")
    with pytest.raises(ModelError) as info:
        load_native_factored(dense)
    assert str(info.value) == f"{dense}: this native file holds a dense T; use load_native"


def test_native_bad_files(tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(ModelError, match="not a native model file"):
        load_native(junk)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(2))
    with pytest.raises(ModelError, match="no readable header"):
        load_native(other)


def test_load_model_dispatch(tmp_path):
    assert load_model(BENCH / "dectiger.dpomdp").n_joint_actions == 9
    assert load_model(str(BENCH / "dectiger.dpomdp")).name == "dectiger"
    path = save_native(builders.detached(2), tmp_path / "d.npz")
    assert load_model(path).n_agents == 2
    assert load_model("hybrid:n_agents=2").n_joint_actions == 729
    assert load_model("detached", n_agents=4).n_joint_actions == 16
    with pytest.raises(ModelError, match="unknown model"):
        load_model("tiger")
    with pytest.raises(ModelError, match="bad options"):
        load_model("detached:agents=2")
    with pytest.raises(ModelError, match="key=value"):
        load_model("detached:2")


# ------------------------------------------------------------------ fuzzing
_ALPHABET = st.sampled_from(list(" :*\n#-+.0123456789eEabclisten-opgrhuTOR") +
                            ["uniform", "identity", "tiger-left", "hear-left", "listen", "1e999", "1e308",
                             "nan", "inf", "\r", "\t", "\x00", "é"])


_TOKENS = st.sampled_from(["*", ":", "0", "1", "2", "3", "9", "99", "0.5", "-1", "1.0",
                           "uniform", "identity", "listen", "open-left", "tiger-right",
                           "hear-right", "s2", "a12", "T:", "O:", "R:", "start", "include:",
                           "exclude:", "", "* *", "0 0", "1 1 1"])


@st.composite
def _mutations(draw):
    # Seeds covering every statement form: dectiger, the repaired syntax demo, a small model
    # written by us (matrices, rows, joint indices).
    example = re.sub(r"^([TOR]): *([0-9*]) +2 *:", r"\1: \2 1 :",
                     (BENCH / "example.dpomdp").read_text(), flags=re.M)
    seeds = [_dectiger_text(), example, _FORMS_TEXT]
    text = seeds[draw(st.integers(0, len(seeds) - 1))]
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.sampled_from(["delete", "insert", "replace", "dupline", "dropline",
                                     "token"]))
        pos = draw(st.integers(0, len(text)))
        if kind == "delete":
            text = text[:pos] + text[pos + draw(st.integers(1, 20)):]
        elif kind == "insert":
            text = text[:pos] + draw(_ALPHABET) + text[pos:]
        elif kind == "replace":
            text = text[:pos] + draw(_ALPHABET) + text[pos + 1:]
        elif kind == "token":
            # swap one whitespace-separated token for another: structurally plausible lines
            lines = text.split("\n")
            i = pos % len(lines)
            tokens = lines[i].split(" ")
            j = draw(st.integers(0, len(tokens) - 1))
            tokens[j] = draw(_TOKENS)
            lines[i] = " ".join(tokens)
            text = "\n".join(lines)
        else:
            lines = text.split("\n")
            i = pos % len(lines)
            lines = lines[:i] + ([lines[i]] * 2 if kind == "dupline" else []) + lines[i + 1:]
            text = "\n".join(lines)
    return text


@pytest.mark.filterwarnings("error::RuntimeWarning")
@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_mutations())
def test_fuzzed_input_raises_only_model_error(text):
    try:
        m = parse_dpomdp(text, source="fuzz.dpomdp")
    except ModelError as err:
        assert err.source == "fuzz.dpomdp"
        # the parser's safety net for unanticipated errors must not be what caught it
        assert "cannot interpret statement" not in err.message, err.message
        return
    m.validate()   # whatever parses is a valid model


@pytest.mark.parametrize("old,new,expected", [
    ("R: listen listen: * : * : * : -2", "R: listen listn: * : * : * : -2",
     ":106: R: unknown action name 'listn'"),
    ("start: \nuniform", "start: tiger-middle", ":29: start: unknown state name 'tiger-middle'"),
    ("discount: 1", "discount: one", ":14: discount: discount must be a number"),
    ("O: listen listen : tiger-left : hear-left hear-left : 0.7225",
     "O: listen listen : tiger-left : hear-left hear-left : 0.7225 0.1",
     ":85: O: expected a number after the last ':'"),
])
def test_cli_parse_error_names_file_line_and_field(tmp_path, old, new, expected):
    """One line naming file, line and field (the header entry or statement kind); the field
    was missing, so 'unknown action name' did not say it was in an R statement."""
    from conftest import run_cli
    text = (DPOMDP_DIR / "dectiger.dpomdp").read_text()
    assert old in text
    bad = tmp_path / "bad.dpomdp"
    bad.write_text(text.replace(old, new, 1))
    out = tmp_path / "p.json"
    proc = run_cli(["solve", str(bad), "--horizon", "2", "--solver", "exact", "--out", str(out)],
                   timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr
    assert lines[0].startswith(f"formation solve: {bad}{expected}"), lines[0]
    assert not out.exists()


def test_cli_builder_with_options_points_to_agents():
    """``hybrid:n_agents=2`` (the spec load_model takes) is not a CLI model: the error now
    says how the CLI sizes a builder instead of only listing the builders."""
    from conftest import run_cli
    proc = run_cli(["solve", "hybrid:n_agents=2", "--horizon", "2", "--solver", "jesp"],
                   timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "formation solve: hybrid:n_agents=2: no such model file or builder (builders: "
        "detached, hybrid; a builder's size is --agents N)"]


def test_cli_model_file_of_unknown_type_does_not_suggest_a_builder_spec(tmp_path):
    """An existing file that is neither .dpomdp nor .npz got load_model's text, whose example
    'hybrid:n_agents=3' the CLI itself refuses (previous test): it now says how the CLI takes
    a builder."""
    from conftest import run_cli
    model = tmp_path / "dectiger.txt"
    model.write_text((DPOMDP_DIR / "dectiger.dpomdp").read_text())
    proc = run_cli(["solve", str(model), "--horizon", "2", "--solver", "jesp"], timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        f"formation solve: {model}: unknown model file type (expected a .dpomdp or .npz "
        "file, or a builder name: detached, hybrid, sized with --agents N)"]


def test_native_model_with_nan_is_refused(tmp_path):
    """NaN fails every comparison, so DecPOMDP.validate let a NaN reward, T row, O row or
    initial belief through; solvers then reported value=nan for a file that had loaded."""
    cases = {
        "reward": ("reward", (1, 4), "reward for joint action 4 .*, state 'tiger-right' is not "
                                     "finite"),
        "transition": ("transition", (0, 1, 0), "T row for .*, state 'tiger-right' has a "
                                                "non-finite entry"),
        "observation": ("observation", (2, 0, 3), "O row for .*, next state 'tiger-left' has a "
                                                  "non-finite entry"),
        "initial_belief": ("initial_belief", (0,), "initial belief has a non-finite entry"),
    }
    for name, (attr, index, message) in cases.items():
        m = read_dpomdp(BENCH / "dectiger.dpomdp")
        array = getattr(m, attr).copy()
        array[index] = np.nan
        setattr(m, attr, array)
        with pytest.raises(ModelError, match=message):
            load_native(save_native(m, tmp_path / f"nan_{name}.npz"))


def test_native_model_with_a_negative_entry_says_so(tmp_path):
    """A row such as [1.5, -0.5] sums to 1: DecPOMDP.validate rejected it as 'sums to 1, not 1'
    (and named an O row's next state 'state'), where the .dpomdp reader says 'has a negative
    entry'."""
    m = read_dpomdp(BENCH / "Mars.dpomdp")
    t = m.transition.copy()
    t[0, 1] = 0.0
    t[0, 1, 0], t[0, 1, 1] = 1.5, -0.5
    m.transition = t
    with pytest.raises(ModelError) as err:
        load_native(save_native(m, tmp_path / "neg_t.npz"))
    assert f"T row for joint action 0 {m.joint_action_label(0)}, state " \
           f"{m.state_names[1]!r} has a negative entry" in err.value.message
    m = read_dpomdp(BENCH / "Mars.dpomdp")
    o = m.observation.copy()
    o[0, 2] = 0.0
    o[0, 2, 0], o[0, 2, 1] = 2.0, -1.0
    m.observation = o
    with pytest.raises(ModelError, match=f"O row for .*, next state {m.state_names[2]!r} has a "
                                         "negative entry"):
        load_native(save_native(m, tmp_path / "neg_o.npz"))
    m = read_dpomdp(BENCH / "Mars.dpomdp")
    b0 = np.zeros_like(m.initial_belief)
    b0[0], b0[1] = 1.5, -0.5
    m.initial_belief = b0
    with pytest.raises(ModelError, match="initial belief has a negative entry"):
        load_native(save_native(m, tmp_path / "neg_b0.npz"))
