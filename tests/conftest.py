"""Shared fixtures: the logged runs of the TCDS 2018 code (tests/data/tcds2018, BSD-2, see
its LICENSE)."""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent / "data" / "tcds2018"

# The commands' compile notices ("engagerl: compiling ...") off in tests, and in the commands
# they start, whose stderr many tests read line by line: which kernel a test finds compiled
# depends on the tests before it. tests/test_hardening.py checks the notices themselves.
os.environ["ENGAGERL_COMPILE_NOTICES"] = "0"


def load_log(name: str) -> dict[str, np.ndarray]:
    with (DATA / f"{name}.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


@pytest.fixture(scope="session")
def exp41() -> dict[str, np.ndarray]:
    return load_log("experiment41")


@pytest.fixture(scope="session")
def data_dir() -> Path:
    return DATA


def run_episode(env, agent, seed) -> np.ndarray:
    """Engagement of a Gymnasium episode driven by an OnlineAgent (env actions are 0-based)."""
    obs, info = env.reset(seed=seed)
    d = agent.act(obs)
    es = [info["engagement"]]
    while True:
        obs, r, term, trunc, info = env.step((d.action - 1, np.array([d.param], np.float32)))
        es.append(info["engagement"])
        if term or trunc:
            return np.array(es)
        d = agent.learn(r, obs)
