"""Sweep files: parsing, validation messages, the shipped files."""

from __future__ import annotations

import pytest

from _sweep_util import SMALL, spec_of
from engagerl.cli import main
from engagerl.errors import UsageError
from engagerl.models import get_model, preset_params
from engagerl.sweep import load_spec, shipped_sweeps
from engagerl.sweep.spec import parse_spec_text, with_overrides

MODELS7 = ("fixed", "kalman-ql", "sigma2q", "hybrid", "meta", "meta-2", "kalman-uncertainty")


def test_small_spec_resolves():
    spec = spec_of(SMALL)
    assert spec.model == "meta" and spec.seed == 11 and spec.runs == 3
    assert spec.swept_names == ("gamma", "alpha_a", "tau1", "mu")
    assert spec.grid[1].values == pytest.approx((0.1, 0.2, 0.3))
    assert spec.n_settings == 2 * 3 * 4
    assert spec.params["gain"] == 80.0
    assert spec.task.steps == 60
    assert spec.store_runs  # default when runs > 1
    assert spec.log_scaled() == {"gamma": False, "alpha_a": False, "tau1": True, "mu": False}


def test_identity_ignores_description_and_chunking_but_not_values():
    a = spec_of(SMALL)
    b = spec_of(SMALL.replace("runs = 3", "runs = 3\nchunk_size = 7\ndescription = 'x'"))
    c = spec_of(SMALL.replace("gain = 80", "gain = 81"))
    assert a.identity() == b.identity()
    assert a.identity() != c.identity()
    assert a.identity() != with_overrides(a, samples=5).identity()
    d = spec_of(SMALL.replace("runs = 3", "runs = 3\nsigma2q_init = 0.0"))
    assert d.agent_options().sigma2q_init == 0.0 and a.identity() != d.identity()
    assert a.resolved()["agent"]["sigma2q_init"] == a.agent_options().sigma2q_init


def test_list_and_single_setting():
    spec = spec_of('[sweep]\nmodel = "fixed"\n[list]\nbeta = [1, 2, 3]\nsigma = [4, 5, 6]\n')
    assert spec.n_settings == 3 and spec.swept_names == ("beta", "sigma")
    one = spec_of('[sweep]\nmodel = "fixed"\nbase = "tcds-best"\nruns = 5\n')
    assert one.n_settings == 1 and one.params == preset_params("fixed", "tcds-best")


@pytest.mark.parametrize(("text", "needle"), [
    ('[sweep]\nmodel = "meta"\nmodle = 1\n', "unknown key 'modle' in [sweep]; valid keys: model"),
    ('[sweep]\nmodel = "metaa"\n', "unknown model 'metaa'; valid models: fixed"),
    ("[sweep]\nseed = 1\n", "'model' is required"),
    ('[sweep]\nmodel = "meta"\n[grids]\n', "unknown key 'grids' in the sweep file"),
    ('[sweep]\nmodel = "meta"\n[grid]\ntau = [1, 2]\n', "unknown parameter 'tau' in [grid]"),
    ('[sweep]\nmodel = "meta"\n[grid]\nbeta = [1, 2]\n',
     "parameter 'beta' does not affect model 'meta'; its parameters: gamma"),
    ('[sweep]\nmodel = "meta"\n[random]\nsamples = 3\nmu = [1, 0]\n',
     "[random] mu: bad range: low=1.0 must be < high=0.0"),
    ('[sweep]\nmodel = "meta"\n[random]\nsamples = 3\nmu = [0, 1, 2]\n', "a range is [low, high]"),
    ('[sweep]\nmodel = "meta"\n[random]\nsamples = 3\nmu = {low = 0, high = 1, log = true}\n',
     "log = true needs low > 0"),
    ('[sweep]\nmodel = "meta"\n[random]\nsamples = 3\ntau1 = [-1, 10]\n',
     "tau1=-1 is outside its valid range (0, inf)"),
    ('[sweep]\nmodel = "meta"\n[random]\nmu = [0, 1]\n', "'samples' (the number of random"),
    ('[sweep]\nmodel = "meta"\n[random]\nsamples = 3\n', "'samples' is given but no parameter"),
    ('[sweep]\nmodel = "meta"\n[random]\nsamples = 0\nmu = [0, 1]\n', "0 must be >= 1"),
    ('[sweep]\nmodel = "meta"\n[random]\nsamples = 2\nsamplez = 1\n',
     "unknown key 'samplez' in [random]"),
    ('[sweep]\nmodel = "meta"\n[grid]\nmu = {start = 0, stop = 1}\n', "missing 'num'"),
    ('[sweep]\nmodel = "meta"\n[grid]\nmu = {start = 0, stop = 1, num = 3, step = 1}\n',
     "unknown key 'step' in [grid] mu"),
    ('[sweep]\nmodel = "meta"\n[grid]\nmu = []\n', "the list of values is empty"),
    ('[sweep]\nmodel = "meta"\n[grid]\nmu = [0.1, 0.1]\n', "must be distinct"),
    ('[sweep]\nmodel = "meta"\n[grid]\nmu = ["a"]\n', "expected a number, got 'a'"),
    ('[sweep]\nmodel = "meta"\n[grid]\ngamma = [-0.5, 0.5]\n',
     "gamma=-0.5 is outside its valid range"),
    ('[sweep]\nmodel = "meta"\n[list]\nmu = [0.1, 0.2]\ngamma = [0.9]\n',
     "has 1 values but [list] mu has 2"),
    ('[sweep]\nmodel = "meta"\n[params]\nmu = 0.1\n[grid]\nmu = [0.1, 0.2]\n',
     "'mu' appears in both [params] and [grid]"),
    ('[sweep]\nmodel = "meta"\n[params]\nsigmaa = 1\n', "unknown parameter 'sigmaa' in [params]"),
    ('[sweep]\nmodel = "meta"\n[task]\nblock = 3\n', "unknown task setting 'block' in [task]"),
    ('[sweep]\nmodel = "meta"\n[task]\nblocks = 0\n', "blocks must be >= 1"),
    ('[sweep]\nmodel = "meta"\nruns = 0\n', "[sweep] runs: 0 must be >= 1"),
    ('[sweep]\nmodel = "meta"\nruns = 2.5\n', "expected a whole number"),
    ('[sweep]\nmodel = "meta"\nbase = "best"\n', "unknown preset 'best'"),
    ('[sweep]\nmodel = "meta"\nname = "a/b"\n', "must be a plain, non-empty file name"),
    ('[sweep]\nmodel = "meta"\nstore_runs = 1\n', "expected true or false"),
    ('[sweep]\nmodel = "meta"\nsigma2q_init = -1\n', "-1.0 must be >= 0 (a variance)"),
    ("[sweep\n", "not valid TOML"),
])
def test_bad_sweep_files_name_the_problem(text, needle):
    with pytest.raises(UsageError) as err:
        parse_spec_text(text, source="bad.toml")
    msg = str(err.value)
    assert needle in msg
    assert msg.startswith("bad.toml: ")
    assert "\n" not in msg


def test_task_settings_accept_toml_types():
    spec = spec_of('[sweep]\nmodel = "meta"\n[task]\nblocks = 2\nsampling = "continuous"\n'
                   "schedule = [[6, -40], [2, 40]]\nlam = 0.5\nhp_noise_correction = true\n")
    assert spec.task.blocks == 2 and spec.task.sampling == "continuous"
    assert spec.task.schedule == ((6, -40.0), (2, 40.0)) and spec.task.lam == 0.5
    assert spec.task.hp_noise_correction is True


def test_cli_bad_file_is_one_line_exit_2(tmp_path, capsys):
    f = tmp_path / "bad.toml"
    f.write_text('[sweep]\nmodel = "meta"\n[grid]\nbeta = [1, 2]\n')
    assert main(["sweep", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("engagerl sweep: error: ") and "does not affect model 'meta'" in err
    assert len(err.splitlines()) == 1
    assert main(["sweep", "no-such-sweep"]) == 2
    assert "not a shipped sweep; shipped sweeps: " in capsys.readouterr().err
    assert main(["analyze", str(tmp_path)]) == 2
    assert "not a sweep results directory" in capsys.readouterr().err


ORIGINAL_RANGES = {
    "beta": (0, 150), "gamma": (0, 1), "alpha_c": (0, 1), "alpha_a": (0, 1),
    "sigma": (0, 25), "alpha_q": (0, 1), "gain": (0, 1000), "bonus": (0, 20),
    "eta": (0, 1), "kappa": (0, 1), "var_obs": (0, 1), "tau1": (0, 1000), "tau2": (0, 1000),
    "mu": (0, 1),
}
RANDOM_PARAMS = {
    "fixed": {"beta", "gamma", "alpha_c", "alpha_a", "sigma", "alpha_q"},
    "kalman-ql": {"beta", "gamma", "alpha_c", "alpha_a", "gain", "bonus", "eta", "kappa",
                  "var_obs"},
    "sigma2q": {"beta", "gamma", "alpha_c", "alpha_a", "gain", "bonus"},
    "hybrid": {"gamma", "alpha_c", "alpha_a", "gain", "bonus", "tau1", "tau2", "mu"},
    "meta": {"gamma", "alpha_c", "alpha_a", "tau1", "tau2", "mu"},
    "meta-2": {"gamma", "alpha_c", "alpha_a", "tau1", "tau2", "mu"},
}
RANDOM_PARAMS["kalman-uncertainty"] = RANDOM_PARAMS["kalman-ql"]


@pytest.mark.parametrize("model", MODELS7)
def test_shipped_random_search_has_the_original_ranges(model):
    spec = load_spec(f"{model}-random")
    assert spec.model == model and spec.runs == 1 and spec.samples == 1_000_000
    assert spec.task.steps == 5000 and spec.base == "default"
    assert {r.name for r in spec.random} == RANDOM_PARAMS[model]
    for r in spec.random:
        assert (r.low, r.high) == ORIGINAL_RANGES[r.name]
        assert r.name in get_model(model).uses


@pytest.mark.parametrize("model", MODELS7)
def test_shipped_grid_is_centred_on_the_stored_best(model):
    spec = load_spec(f"{model}-grid")
    best = preset_params(model, "tcds-best")
    assert spec.runs == 100 and spec.base == "tcds-best" and spec.task.steps == 5000
    for axis in spec.grid:
        assert best[axis.name] in axis.values
    assert 1 < spec.n_settings <= 1000


def test_shipped_list():
    names = shipped_sweeps()
    for model in MODELS7:
        assert f"{model}-random" in names and f"{model}-grid" in names
    assert "smoke" in names
    assert load_spec("smoke").n_settings == 12
