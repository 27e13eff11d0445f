"""The dashboard in a real browser: headless Chromium (Debian's chromium and chromium-driver,
driven by Selenium) opens the page of a real `engagerl serve`, sees a session appear, and its
plots gain points as learn calls arrive over the WebSocket.

Set ENGAGERL_DASHBOARD_PNG=path to keep the screenshot (docs/img/dashboard.png was made so).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("starlette", reason="needs the 'serve' extra")
pytest.importorskip("selenium", reason="needs selenium (the 'test' extra)")

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
DRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not (os.path.exists(CHROMIUM) and os.path.exists(DRIVER)),
                       reason="needs Chromium and its driver (apt-get install chromium "
                              "chromium-driver; .ci/run installs them)"),
]

FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-dev-shm-usage", "--window-size=1400,980")


@pytest.fixture
def browser():
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    os.environ.setdefault("SE_AVOID_STATS", "true")
    profile = tempfile.mkdtemp(prefix="engagerl-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={profile}")
    driver = webdriver.Chrome(options=opts, service=Service(executable_path=DRIVER))
    try:
        yield driver
    finally:
        driver.quit()
        shutil.rmtree(profile, ignore_errors=True)


def wait_for(check, timeout=20.0, what="condition"):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_dashboard_shows_a_session_and_its_plots_grow(tmp_path, browser):
    from selenium.webdriver.common.by import By

    from test_serve_faults import Server

    srv = Server(tmp_path / "state")
    try:
        browser.get(srv.url + "/")
        status = browser.find_element(By.ID, "status")
        wait_for(lambda: status.text == "live", what="the WebSocket")
        assert browser.find_elements(By.CSS_SELECTOR, "li.session") == []

        # the calibrated head-pose configuration: one action (pointing), a continuous parameter
        code, out = srv.call("POST", "/sessions", {"experiment": "calibrated", "seed": 1,
                                                   "label": "participant 07"})
        assert code == 201
        sid = out["id"]
        item = wait_for(lambda: browser.find_elements(By.CSS_SELECTOR,
                                                      f'li.session[data-id="{sid}"]'),
                        what="the new session in the list")[0]
        assert "participant 07" in item.text and "calibrated" in item.text
        item.click()
        plots = browser.find_element(By.ID, "plots")
        wait_for(lambda: plots.get_attribute("data-points") == "0", what="the empty plots")
        assert len(browser.find_elements(By.CSS_SELECTOR, "#plots .plot canvas")) == 6

        # a simulated person whose gaze spreads more the further the parameter is from 5;
        # every sixth trial brings a plain reward instead of yaw samples
        rng = np.random.default_rng(3)
        decisions, param, n = [], out["decision"]["param"], 60
        for k in range(n):
            spread = 1.0 + 0.8 * abs(param - 5.0)
            body = ({"reward": float(rng.normal(0, 0.3))} if k % 6 == 5 else
                    {"yaws": rng.normal(0.0, spread, 5).tolist(), "target_yaw": 0.0})
            code, out = srv.call("POST", f"/sessions/{sid}/learn", body)
            assert code == 200
            decisions.append(out["decision"])
            param = out["decision"]["param"]
            if k == 4:
                wait_for(lambda: plots.get_attribute("data-points") == "5",
                         what="5 points")
        wait_for(lambda: plots.get_attribute("data-points") == str(n), what=f"{n} points")
        # what the plots hold is what the server answered, trial by trial
        series = browser.execute_script(
            "return window.dashboard.charts.map(c => [c.data[0], c.data[1]]);")
        steps, actions, params = series[4][0], series[4][1], series[5][1]
        assert steps == list(range(1, n + 1))
        assert actions[1:] == [d["action"] for d in decisions[:-1]]
        assert params[1:] == [d["param"] for d in decisions[:-1]]
        e_hat = series[0][1]
        assert [v is None for v in e_hat] == [k % 6 == 5 for k in range(n)]
        assert f"step {n}" in browser.find_element(By.ID, "info").text
        # the page loaded nothing from anywhere but this server
        names = browser.execute_script(
            "return performance.getEntriesByType('resource').map(e => e.name);")
        assert names and all(n.startswith(srv.url) or n.startswith("ws://" + srv.url[7:])
                             for n in names), names
        shot = Path(os.environ.get("ENGAGERL_DASHBOARD_PNG", tmp_path / "dashboard.png"))
        assert browser.save_screenshot(str(shot)) and shot.stat().st_size > 10_000

        srv.call("DELETE", f"/sessions/{sid}")
        wait_for(lambda: not browser.find_elements(By.CSS_SELECTOR, "li.session"),
                 what="the deleted session to leave the list")
    finally:
        srv.stop()
