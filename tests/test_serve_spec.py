"""A served session is configured by the one AgentSpec and the one HeadposeConfig: POST
/sessions takes every field of each, the session is the OnlineAgent of that spec, and the
session files written before the spec (version 1) still load."""

from __future__ import annotations

import json
import shutil
import warnings
from dataclasses import fields
from pathlib import Path

import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("httpx", reason="needs the 'serve' extra (the test client uses httpx)")

with warnings.catch_warnings():
    warnings.filterwarnings("ignore", message="Using `httpx`")
    from starlette.testclient import TestClient  # noqa: E402

from engagerl.agent import OnlineAgent  # noqa: E402
from engagerl.errors import UsageError  # noqa: E402
from engagerl.headpose.estimator import HeadposeConfig  # noqa: E402
from engagerl.serve.app import CreateBody, HeadposeBody, create_app  # noqa: E402
from engagerl.serve.sessions import SessionConfig, SessionStore, resolve_config  # noqa: E402
from engagerl.spec import AgentSpec, field_docs, spec_fields  # noqa: E402

V1 = Path(__file__).parent / "data" / "serve_session_v1"
"""session.json files (version 1) written by the server before AgentSpec (commit 6a0cc66)."""
SID = "A" * 22

# a value of every AgentSpec field that differs from its default
EVERY_FIELD = {"model": "meta-2", "params": {"gamma": 0.8}, "preset": "tcds-best",
               "seed": 12, "n_actions": 4, "n_features": 2, "sampling": "continuous",
               "param_min": -40.0, "param_max": 60.0, "grid_step": 2.5, "cacla": True,
               "sigma2q_init": 0.0, "sigma_trend": True}


@pytest.fixture
def api(tmp_path):
    store = SessionStore(tmp_path / "state").open()
    client = TestClient(create_app(store))
    client.__enter__()
    yield client
    client.__exit__(None, None, None)
    store.close()


def test_create_body_takes_every_field_of_both_configurations():
    assert set(spec_fields()) <= set(CreateBody.model_fields)
    assert {f.name for f in fields(HeadposeConfig)} == set(HeadposeBody.model_fields)
    docs = field_docs(AgentSpec)
    for name in spec_fields():  # the schema's descriptions are the field docs
        assert CreateBody.model_fields[name].description == docs[name]
    assert set(EVERY_FIELD) == set(spec_fields())
    for name, value in EVERY_FIELD.items():
        assert value != getattr(AgentSpec(), name), name


def test_every_agent_option_reaches_a_served_session(api):
    r = api.post("/sessions", json=EVERY_FIELD)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    config = api.get(f"/sessions/{sid}").json()["config"]
    assert {k: config[k] for k in spec_fields()} == EVERY_FIELD
    features = [1.0, 1.0]  # the default state of an agent of 2 features
    ref = OnlineAgent(**EVERY_FIELD)
    assert r.json()["decision"] == vars(ref.act(features))
    for k in range(12):
        reward = 0.5 - 0.1 * k
        out = api.post(f"/sessions/{sid}/learn", json={"reward": reward, "step": k})
        assert out.status_code == 200, out.text
        assert out.json()["decision"] == vars(ref.learn(reward, features))
    state = api.get(f"/sessions/{sid}/agent-state").json()
    assert state["spec"] == AgentSpec(**EVERY_FIELD).to_dict()


def test_sigma2q_init_changes_a_served_agent_as_it_changes_an_online_agent(api):
    # the drift this configuration ends: sigma2q_init reached OnlineAgent, not the server
    seen = []
    for s2q in (1.0, 0.0):
        body = {"model": "sigma2q", "preset": "tcds-best", "seed": 4, "sigma2q_init": s2q}
        r = api.post("/sessions", json=body)
        assert r.status_code == 201, r.text
        ref = OnlineAgent("sigma2q", preset="tcds-best", seed=4, sigma2q_init=s2q)
        ref.act()
        sid = r.json()["id"]
        for k in range(30):
            out = api.post(f"/sessions/{sid}/learn", json={"reward": (k % 3) - 1.0, "step": k})
            assert out.json()["decision"] == vars(ref.learn((k % 3) - 1.0))
        seen.append([(t["action"], t["param"], t["sigma"])
                     for t in api.get(f"/sessions/{sid}/trials").json()["trials"]])
    assert seen[0] != seen[1]  # the option changes what the agent does


@pytest.mark.parametrize(("body", "needle"), [
    ({"model": "meta", "n_features": 0}, "n_features: Input should be greater than or equal"),
    ({"model": "meta", "sigma2q_init": -1.0}, "sigma2q_init: Input should be greater"),
    ({"model": "meta", "param_min": 10.0, "param_max": 0.0}, "param_min=10 must be below"),
    ({"model": "meta", "grid_step": 1e-3}, "a served session takes at most 100001"),
    ({"model": "meta", "sigma2q": 0.0}, "unknown field 'sigma2q'; valid fields: model,"),
    ({"model": "meta", "headpose": {"e_min": 5.0, "e_max": 5.0, "e0": 5.0}}, "e_min < e_max"),
])
def test_a_bad_option_is_refused_in_one_line(api, body, needle):
    r = api.post("/sessions", json=body)
    assert r.status_code == 422, r.text
    assert needle in r.json()["error"], r.json()


def _open_v1(tmp_path: Path, name: str):
    directory = tmp_path / "state" / "sessions" / SID
    directory.mkdir(parents=True)
    shutil.copy(V1 / f"{name}.session.json", directory / "session.json")
    return SessionStore(tmp_path / "state").open()


def test_a_version_1_session_file_still_loads_with_the_defaults_it_ran_with(tmp_path):
    conf = json.loads((V1 / "hybrid.session.json").read_text())
    assert conf["version"] == 1 and "sigma2q_init" not in conf["config"]
    store = _open_v1(tmp_path, "hybrid")
    try:
        s = store.get(SID)
        assert s.config.agent == AgentSpec("hybrid", {"bonus": 3.0}, preset="tcds-best",
                                           seed=5, n_actions=4, sampling="continuous",
                                           cacla=True)
        assert s.config.headpose == HeadposeConfig(k=2.0) and s.config.label == "P01"
        ref = OnlineAgent("hybrid", {"bonus": 3.0}, preset="tcds-best", seed=5, n_actions=4,
                          sampling="continuous", cacla=True)
        assert s.decision == ref.act()
        with s.lock:
            for k in range(5):
                assert s.learn(reward=0.2 * k).action == ref.learn(0.2 * k).action
                assert s.decision == ref.decision
    finally:
        store.close()
    # the store wrote nothing over the old file
    assert json.loads((tmp_path / "state" / "sessions" / SID / "session.json").read_text()
                      ) == conf


def test_an_experiment_resolves_as_it_did_before_the_spec():
    old = json.loads((V1 / "calibrated.session.json").read_text())["config"]
    assert resolve_config({"seed": 9}, experiment="calibrated") == SessionConfig.from_json(old)


def test_a_session_file_with_an_unknown_or_missing_field_is_refused(tmp_path):
    for change in (lambda c: c.update(sigma2q=0.0), lambda c: c.pop("seed")):
        state = tmp_path / str(id(change))
        directory = state / "sessions" / SID
        directory.mkdir(parents=True)
        d = json.loads((V1 / "hybrid.session.json").read_text())
        change(d["config"])
        (directory / "session.json").write_text(json.dumps(d))
        with pytest.raises(UsageError) as info:
            SessionStore(state).open()
        assert "session.json: its 'config' is not valid" in str(info.value)
