"""Durable agent state: OnlineAgent.state / from_state / save / load.

The central check: N steps without a stop equal k steps, save, load in a new process and
N - k more steps (same decisions, same internal values, bit for bit), for every model of
the kernel and both sigma rules.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engagerl.agent import STATE_FORMAT, STATE_VERSION, OnlineAgent
from engagerl.errors import UsageError
from engagerl.models import MODELS, S_META1, S_META2

# The closed loop, shared verbatim by this process and the child: the reward depends on the
# decision, so a continuation that drifts by one draw or one bit shows up in the decisions.
DRIVER = textwrap.dedent("""
    import math

    def reward_of(decision, t):
        # the best action moves every 8 steps and the best parameter with it: exploration
        # stays alive in every model
        best = (t // 8) % 6 + 1
        hit = 1.0 if decision.action == best else -0.3
        return hit - abs(decision.param - 10.0 * best) / 100.0 + 0.1 * math.sin(t)

    def features_of(t, n):
        if n is None:
            return None
        return [1.0] + [((t + j) % 3) / 2.0 for j in range(1, n)]

    def run_steps(agent, t0, t1, n):
        out = []
        for t in range(t0, t1):
            d = agent.learn(reward_of(agent.decision, t), features_of(t + 1, n))
            out.append([d.action, d.param, agent.beta, agent.sigma])
        return out
""")
_ns: dict = {}
exec(DRIVER, _ns)  # noqa: S102  (the same code the child runs)
run_steps = _ns["run_steps"]
features_of = _ns["features_of"]

CHILD = DRIVER + textwrap.dedent("""
    import json, sys
    from engagerl.agent import OnlineAgent

    cases = json.load(open(sys.argv[1]))
    result = []
    for c in cases:
        agent = OnlineAgent.load(c["path"])
        start = agent.decision
        trace = run_steps(agent, c["k"], c["n"], c["n_features"])
        result.append({"start": [start.action, start.param], "trace": trace,
                       "step": agent.step,
                       "state": json.dumps(agent.state(), allow_nan=False)})
    json.dump(result, open(sys.argv[2], "w"))
""")

N, K = 80, 37


def _cases():
    for name, m in MODELS.items():
        yield pytest.param({"model": name}, id=name)
        if m.sigma_rule in (S_META1, S_META2):
            yield pytest.param({"model": name, "sigma_trend": True}, id=f"{name}-trend")
    yield pytest.param({"model": "hybrid", "sampling": "continuous", "cacla": True},
                       id="hybrid-continuous-cacla")
    yield pytest.param({"model": "kalman-ql", "n_features": 3}, id="kalman-ql-3-features")


CASES = list(_cases())


def _new(kw: dict) -> OnlineAgent:
    kw = dict(kw)
    model = kw.pop("model")
    try:  # the fitted parameters where the original has them (the seven models)
        return OnlineAgent(model, preset="tcds-best", seed=7, **kw)
    except UsageError:
        return OnlineAgent(model, preset="default", seed=7, **kw)


def _state_text(agent: OnlineAgent) -> str:
    return json.dumps(agent.state(), allow_nan=False)


def test_every_model_and_sigma_rule_continues_bit_exactly_in_a_new_process(tmp_path):
    plan, expected = [], []
    for p in CASES:
        kw = p.values[0]
        n_f = kw.get("n_features")
        whole = _new(kw)
        whole.act(features_of(0, n_f))
        trace_whole = run_steps(whole, 0, N, n_f)
        first = _new(kw)
        first.act(features_of(0, n_f))
        trace_first = run_steps(first, 0, K, n_f)
        path = tmp_path / f"{p.id}.json"
        first.save(path)
        plan.append({"path": str(path), "k": K, "n": N, "n_features": n_f})
        expected.append((p.id, whole, trace_whole, trace_first))
    script = tmp_path / "child.py"
    script.write_text(CHILD)
    out = tmp_path / "out.json"
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    subprocess.run([sys.executable, str(script), str(tmp_path / "plan.json"), str(out)],
                   check=True, timeout=300)
    got = json.loads(out.read_text())
    assert len(got) == len(CASES)
    for (cid, whole, trace_whole, trace_first), res in zip(expected, got, strict=True):
        assert trace_first == trace_whole[:K], cid
        assert res["start"] == trace_whole[K - 1][:2], cid  # the pending decision came back
        assert res["trace"] == trace_whole[K:], cid           # same decisions, beta, sigma
        assert res["step"] == whole.step == N, cid
        assert res["state"] == _state_text(whole), cid        # every internal value, bit for bit


def test_decisions_actually_depend_on_the_saved_stream_position():
    # Guards the test above: with the agent's stream one draw off, the decisions differ.
    a = _new({"model": "meta"})
    a.act()
    run_steps(a, 0, K, None)
    st = a.state()
    b = OnlineAgent.from_state(st)
    st["streams"]["agent"] += 1
    c = OnlineAgent.from_state(st)
    assert run_steps(b, K, N, None) != run_steps(c, K, N, None)


def test_state_is_strict_json_and_round_trips_through_from_state():
    a = _new({"model": "kalman-uncertainty"})
    assert a.decision is None and a.step == 0
    fresh = OnlineAgent.from_state(json.loads(json.dumps(a.state(), allow_nan=False)))
    assert fresh.decision is None
    assert fresh.act() == a.act() == a.decision
    run_steps(a, 0, 10, None)
    st = a.state()
    assert st["format"] == STATE_FORMAT and st["version"] == STATE_VERSION
    assert st["step"] == 10 and st["decision"] == {"action": a.decision.action,
                                                     "param": a.decision.param}
    text = json.dumps(st, allow_nan=False)  # raises on NaN or infinity
    assert _state_text(OnlineAgent.from_state(json.loads(text))) == text


def test_save_writes_the_file_atomically_and_load_restores(tmp_path):
    a = _new({"model": "meta"})
    a.act()
    run_steps(a, 0, 5, None)
    path = tmp_path / "sub" / "agent.json"
    assert a.save(path) == path
    assert [p.name for p in path.parent.iterdir()] == ["agent.json"]  # no temporary left
    assert _state_text(OnlineAgent.load(path)) == _state_text(a)
    assert OnlineAgent.load(path, model="meta").step == 5


def _saved(tmp_path: Path) -> tuple[Path, dict]:
    a = _new({"model": "hybrid"})
    a.act()
    run_steps(a, 0, 4, None)
    path = a.save(tmp_path / "agent.json")
    return path, json.loads(path.read_text())


def _refused(path: Path, **kw) -> str:
    with pytest.raises(UsageError) as info:
        OnlineAgent.load(path, **kw)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_truncated_files_are_refused_with_one_line(tmp_path):
    path, _ = _saved(tmp_path)
    data = path.read_bytes()
    for cut in (0, 1, len(data) // 3, len(data) // 2, len(data) - 3):
        path.write_bytes(data[:cut])
        assert "truncated" in _refused(path)


def test_other_version_format_model_and_shape_are_refused(tmp_path):
    path, st = _saved(tmp_path)

    def write(d):
        path.write_text(json.dumps(d))
        return d

    write({**st, "version": STATE_VERSION + 1})
    assert "version" in _refused(path)
    write({**st, "format": "something-else"})
    assert "format" in _refused(path)
    write(st)
    assert "holds model 'hybrid', not 'meta'" in _refused(path, model="meta")
    write({**st, "spec": {**st["spec"], "n_actions": 5}})
    assert "shape" in _refused(path)
    write({**st, "spec": {**st["spec"], "n_features": 4}})
    assert "shape" in _refused(path)
    write({**st, "spec": {**st["spec"], "model": "no-such-model"}})
    assert "unknown model" in _refused(path)
    write({**st, "spec": {**st["spec"], "n_action": 5}})
    assert "unknown agent setting(s) 'n_action'; valid: model, params" in _refused(path)
    lr = dict(st["learners"])
    lr["vec"] = lr["vec"][:-1]
    write({**st, "learners": lr})
    assert "shape" in _refused(path)
    write({k: v for k, v in st.items() if k != "streams"})
    assert "missing field 'streams'" in _refused(path)
    write({**st, "decision": {"action": 1 + st["decision"]["action"] % 6, "param": 0.0}})
    assert "decision" in _refused(path)
    write({**st, "streams": {**st["streams"], "agent": -1}})
    assert "stream position" in _refused(path)
    with pytest.raises(UsageError, match="does not exist"):
        OnlineAgent.load(tmp_path / "absent.json")


@settings(max_examples=25, deadline=None)
@given(model=st.sampled_from(sorted(MODELS)), seed=st.integers(0, 2**63 - 1),
       k=st.integers(0, 30), rewards=st.lists(st.floats(-5, 5), min_size=31, max_size=31))
def test_any_agent_round_trips_through_json_and_continues_identically(model, seed, k, rewards):
    a = OnlineAgent(model, seed=seed)
    a.act()
    for r in rewards[:k]:
        a.learn(r)
    b = OnlineAgent.from_state(json.loads(json.dumps(a.state(), allow_nan=False)))
    assert b.decision == a.decision and b.step == a.step == k
    for r in rewards[k:]:
        assert b.learn(r) == a.learn(r)
    assert _state_text(b) == _state_text(a)


# -- format versions -----------------------------------------------------------------------
V1 = Path(__file__).parent / "data" / "agent_state_v1"
"""Version-1 state files and the decisions after them (action, param, beta, sigma), written by
the code before AgentSpec (the commit before version 2; the script is in this directory's
README) with the driver above: k = 23 steps saved, steps 23..39 recorded."""


@pytest.mark.parametrize("name", ["meta-trend", "kalman-ql-3-features"])
def test_version_1_files_still_load_and_continue_bit_exactly(tmp_path, name):
    v1 = json.loads((V1 / f"{name}.json").read_text())
    assert v1["version"] == 1 and "config" in v1 and "spec" not in v1
    agent = OnlineAgent.load(V1 / f"{name}.json")
    n_f = v1["config"]["n_features"]
    assert agent.spec.n_features == n_f and agent.spec.model == v1["model"]
    assert agent.spec.sigma2q_init == v1["config"]["sigma2q_init"]
    assert agent.params == v1["params"]
    # saved again it is a version-2 file, and that continues the same
    again = OnlineAgent.load(agent.save(tmp_path / "v2.json"))
    assert json.loads((tmp_path / "v2.json").read_text())["version"] == STATE_VERSION == 2
    want = json.loads((V1 / f"{name}.trace.json").read_text())
    assert run_steps(agent, 23, 40, n_f) == want
    assert run_steps(again, 23, 40, n_f) == want


def test_version_2_carries_the_spec_and_reads_back_the_same_agent():
    a = OnlineAgent("hybrid", {"bonus": 4.0}, preset="tcds-best", seed=3, n_features=2,
                    sigma2q_init=0.5, param_min=-20.0, param_max=20.0, grid_step=2.5)
    st = a.state()
    assert st["spec"] == a.spec.to_dict()
    assert st["spec"]["preset"] == "tcds-best" and st["spec"]["params"] == {"bonus": 4.0}
    assert "config" not in st and "model" not in st
    b = OnlineAgent.from_state(st)
    assert b.spec == a.spec and b.params == a.params


def test_saved_parameter_values_win_over_a_preset_that_reads_otherwise():
    a = OnlineAgent("meta", preset="tcds-best", seed=4)
    a.act()
    st = json.loads(json.dumps(a.state()))
    st["params"]["gamma"] = a.params["gamma"] / 2  # as if the preset's file had changed since
    b = OnlineAgent.from_state(st)
    assert b.params == st["params"]
    assert b.spec.params["gamma"] == st["params"]["gamma"]
