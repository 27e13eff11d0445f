"""The one agent configuration (engagerl.spec.AgentSpec) and the one head-pose configuration
(engagerl.headpose.estimator.HeadposeConfig): each field once, its default once, its rule once,
and every face built from them."""

from __future__ import annotations

import inspect
import math
from dataclasses import fields

import pytest

from engagerl.agent import OnlineAgent
from engagerl.errors import UsageError
from engagerl.headpose import TASK_SETTINGS
from engagerl.headpose.estimator import EngagementEstimator, HeadposeConfig
from engagerl.spec import ACTION_SPACE, AgentSpec, field_docs, spec_fields
from engagerl.task import TaskConfig, task_setting_names


# -- AgentSpec ----------------------------------------------------------------------------
def test_every_field_has_its_doc():
    docs = field_docs(AgentSpec)
    assert set(docs) == set(spec_fields())
    assert all(len(d) > 10 and "\n" not in d for d in docs.values()), docs
    assert "Eq. 8" in docs["sigma_trend"]


def test_online_agent_keywords_are_the_spec_fields_with_the_spec_defaults():
    sig = inspect.signature(OnlineAgent.__init__).parameters
    assert [n for n in sig if n != "self"] == list(spec_fields())
    spec = AgentSpec()
    for f in fields(AgentSpec):
        default, want = sig[f.name].default, getattr(spec, f.name)
        if f.name == "params":  # None: no parameter differs from the preset
            assert default is None and want == {}
        else:
            assert default == want, f.name


def test_the_task_and_the_spec_agree_on_the_action_space():
    task, spec = TaskConfig(), AgentSpec()
    assert {n: getattr(spec, n) for n in ACTION_SPACE} == {n: getattr(task, n)
                                                           for n in ACTION_SPACE}
    assert set(ACTION_SPACE) <= set(task_setting_names())
    other = TaskConfig(n_actions=2, sampling="continuous", param_min=-5.0, param_max=5.0,
                       grid_step=0.5, cube_yaws=(0.0, 1.0), schedule=((1, 0.0),))
    assert {n: getattr(spec.with_task(other), n) for n in ACTION_SPACE} == {
        "n_actions": 2, "sampling": "continuous", "param_min": -5.0, "param_max": 5.0,
        "grid_step": 0.5}


def test_a_spec_builds_the_agent_its_keywords_build():
    spec = AgentSpec("hybrid", {"bonus": 4}, preset="tcds-best", seed=9, n_features=3,
                     sampling="continuous", sigma2q_init=0.25, cacla=True)
    a, b = OnlineAgent(spec), OnlineAgent("hybrid", {"bonus": 4.0}, preset="tcds-best",
                                          seed=9, n_features=3, sampling="continuous",
                                          sigma2q_init=0.25, cacla=True)
    assert a.spec == b.spec == spec and a.params == b.params
    f = [1.0, 0.5, 0.0]
    assert a.act(f) == b.act(f)
    for r in (0.3, -0.2, 0.9, 0.1):
        assert a.learn(r, f) == b.learn(r, f)
    with pytest.raises(UsageError, match="not both"):
        OnlineAgent(spec, seed=2)


def test_to_dict_round_trips_and_from_dict_refuses_unknown_keys():
    spec = AgentSpec("meta", {"gamma": 0.9}, seed=2**64 - 1, n_features=4, grid_step=2.5,
                     sigma_trend=True)
    d = spec.to_dict()
    assert list(d) == list(spec_fields()) and AgentSpec.from_dict(d) == spec
    assert AgentSpec.from_dict({"model": "fixed"}) == AgentSpec("fixed")
    with pytest.raises(UsageError) as info:
        AgentSpec.from_dict({**d, "sigma2q": 0.0})
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith("unknown agent setting(s) 'sigma2q'; valid: model, params, preset")


def test_the_spec_copies_its_params():
    given = {"gamma": 0.9}
    spec = AgentSpec("meta", given)
    given["gamma"] = 0.1
    assert spec.params == {"gamma": 0.9}


@pytest.mark.parametrize(("kw", "needle"), [
    ({"model": "nope"}, "unknown model 'nope'; valid models:"),
    ({"preset": "best"}, "unknown preset 'best'; valid presets: default, tcds-best"),
    ({"params": {"alpha": 1.0}}, "unknown parameter 'alpha'"),
    ({"params": {"gamma": 5.0}}, "gamma"),
    ({"seed": -1}, "seed=-1 is outside [0, 2^64 - 1]"),
    ({"n_actions": 0}, "n_actions=0 must lie in 1..16"),
    ({"n_actions": 17}, "n_actions=17 must lie in 1..16"),
    ({"n_actions": 2.0}, "n_actions=2.0 must be a whole number"),
    ({"n_features": 0}, "n_features=0 must be >= 1"),
    ({"n_features": True}, "n_features=True must be a whole number"),
    ({"sampling": "gaussian"}, "sampling='gaussian'; valid: grid, continuous"),
    ({"param_min": 5.0, "param_max": 5.0}, "param_min=5 must be below param_max=5"),
    ({"param_max": math.inf}, "param_max=inf must be a finite number"),
    ({"grid_step": 0.0}, "grid_step=0 must lie in (0, param_max - param_min] = (0, 200]"),
    ({"grid_step": 300.0}, "grid_step=300 must lie in (0, param_max - param_min]"),
    ({"sigma2q_init": -1.0}, "sigma2q_init=-1 must be >= 0 (a variance)"),
    ({"sigma2q_init": math.nan}, "sigma2q_init=nan must be a finite number"),
    ({"cacla": "yes"}, "cacla='yes' must be true or false"),
    ({"sigma_trend": 1}, "sigma_trend=1 must be true or false"),
    ({"model": "kalman-ql", "sigma_trend": True}, "applies to the models meta and meta-2"),
])
def test_each_mistake_is_one_line_naming_what_is_valid(kw, needle):
    for make in (lambda: AgentSpec(**kw), lambda: OnlineAgent(**kw)):
        with pytest.raises(UsageError) as info:
            make()
        assert needle in str(info.value) and "\n" not in str(info.value)


# -- HeadposeConfig -----------------------------------------------------------------------
def test_the_task_settings_name_every_headpose_field_but_confidence():
    names = {f.name for f in fields(HeadposeConfig)}
    assert set(TASK_SETTINGS) == names - {"confidence"}
    assert set(TASK_SETTINGS.values()) <= set(task_setting_names())
    assert set(field_docs(HeadposeConfig)) == names
    assert all(field_docs(HeadposeConfig).values())


def test_the_config_and_the_task_agree_field_by_field():
    config, task = HeadposeConfig(), TaskConfig()
    for name, alias in TASK_SETTINGS.items():
        assert getattr(config, name) == getattr(task, alias), (name, alias)
    other = TaskConfig(hp_k=2.0, hp_width=1.5, sigma_n=0.7, hp_noise_correction=True,
                       hp_msd_reference="mean", hp_map="instant", eta1=0.2, eta2=0.1, e0=4.0,
                       e_min=1.0, e_max=9.0, lam=0.3)
    read = HeadposeConfig.from_task(other, confidence=0.9)
    for name, alias in TASK_SETTINGS.items():
        assert getattr(read, name) == getattr(other, alias), (name, alias)
    assert read.confidence == 0.9


def test_the_estimator_defaults_to_the_tasks_width_of_10():
    # it defaulted to sqrt(10), while from_task(TaskConfig()) and the server used 10
    assert EngagementEstimator().config == HeadposeConfig.from_task(TaskConfig())
    assert EngagementEstimator().width == 10.0 == TaskConfig().hp_width


def test_the_estimators_keywords_are_the_configs_fields():
    sig = inspect.signature(EngagementEstimator.__init__).parameters
    assert [n for n in sig if n not in ("self", "config")] == [f.name for f in
                                                               fields(HeadposeConfig)]
    est = EngagementEstimator(HeadposeConfig(k=2.0), width=3.0)
    assert (est.k, est.width, est.config) == (2.0, 3.0, HeadposeConfig(k=2.0, width=3.0))
    same = EngagementEstimator(k=2.0, width=3.0)
    yaws = [1.0, -0.5, 0.2, 0.1, -1.2]
    assert est.update(yaws, 0.0) == same.update(yaws, 0.0)
    assert est.interval == same.interval


@pytest.mark.parametrize(("kw", "needle"), [
    ({"e_min": 5.0, "e_max": 5.0, "e0": 5.0}, "e_min < e_max"),
    ({"eta1": 2.0}, "eta1=2.0 must lie in [0, 1]"),
    ({"eta2": -0.1}, "eta2=-0.1 must lie in [0, 1]"),
    ({"lam": 1.5}, "lam=1.5 must lie in [0, 1]"),
    ({"k": math.nan}, "k=nan must be a finite number"),
    ({"noise_correction": 1}, "noise_correction=1 must be true or false"),
    ({"width": 0.0}, "width > 0"),
    ({"confidence": 1.0}, "confidence must lie in (0, 1)"),
    ({"mapping": "linear"}, "mapping='linear'; valid: dynamics, instant"),
])
def test_headpose_mistakes_are_refused_by_the_config_and_the_estimator(kw, needle):
    for make in (lambda: HeadposeConfig(**kw), lambda: EngagementEstimator(**kw)):
        with pytest.raises(UsageError) as info:
            make()
        assert needle in str(info.value)


def test_the_estimate_command_takes_the_configs_task_settings():
    from engagerl.headpose.cli import ESTIMATOR_SETTINGS

    assert ESTIMATOR_SETTINGS == tuple(TASK_SETTINGS.values())


# -- the documentation lists them from the one source --------------------------------------
def _doc_rows() -> dict[str, list[str]]:
    from pathlib import Path

    text = (Path(__file__).parents[1] / "docs" / "robot.md").read_text(encoding="utf-8")
    section = text.split("## Agent configuration", 1)[1].split("\n## ", 1)[0]
    rows: dict[str, list[str]] = {}
    for line in section.splitlines():
        if line.startswith("| `"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            rows.setdefault(cells[0].strip("`"), cells[1:])
    return rows


def test_robot_md_lists_every_field_with_its_default_and_doc():
    rows = _doc_rows()
    agent = AgentSpec().to_dict()
    for name, doc in field_docs(AgentSpec).items():
        default = "{}" if name == "params" else repr(agent[name])
        default = default.replace("None", "null").replace("False", "false")
        assert rows[name] == [f"`{default}`", doc], name
    config = HeadposeConfig()
    for name, doc in field_docs(HeadposeConfig).items():
        alias = f"`{TASK_SETTINGS[name]}`" if name in TASK_SETTINGS else ""
        value = repr(getattr(config, name)).replace("False", "false").replace("True", "true")
        assert rows[name] == [alias, f"`{value}`", doc], name
