"""The dashboard in a real browser: a real server (a uvicorn subprocess on a loopback port), a
real replay driven into it by the simulator's command line, and Debian's headless Chromium
through Selenium and chromedriver. The page's numbers must equal the API's, the browser must log
no error, and the render time is printed (``pytest -s`` shows it; not asserted).

Without Chromium the tests skip, except in CI (``CI=true``), where they fail: ``make test``
installs ``chromium`` and ``chromium-driver`` first (``make test-deps``).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from simulator.replay import spawned_server

REPO = Path(__file__).resolve().parents[2]
# The README's picture is refreshed only on request (PLOT_UPDATE_SCREENSHOT=1), so that running
# the suite leaves the checkout as it was; otherwise the screenshot goes to runs/.
SCREENSHOT = (
    REPO / "docs" / "dashboard.png"
    if os.environ.get("PLOT_UPDATE_SCREENSHOT") == "1"
    else REPO / "runs" / "dashboard.png"
)
KEY = "browser-test-key"
CHROMEDRIVER = "/usr/bin/chromedriver"


def _chromium() -> tuple[str, str] | None:
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = CHROMEDRIVER if Path(CHROMEDRIVER).is_file() else shutil.which("chromedriver")
    return (browser, driver) if browser and driver else None


@pytest.fixture(scope="module")
def chromium() -> tuple[str, str]:
    found = _chromium()
    if found is None:
        why = "chromium and chromium-driver are not installed (make test-deps installs them)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(f"CI: {why}")
        pytest.skip(why)
    try:
        import selenium  # noqa: F401
    except ImportError:
        pytest.fail("selenium is missing: pip install -e '.[dev]'")
    return found


@pytest.fixture
def browser(chromium: tuple[str, str]) -> Iterator[Any]:
    """Headless Chromium through its own chromedriver: given explicitly, so Selenium Manager
    never looks for (or downloads) a driver or a browser."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    binary, driver_path = chromium
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in (
        "--headless=new",
        "--no-sandbox",  # we run as root in a container
        "--disable-dev-shm-usage",
        "--disable-gpu",
        "--window-size=1400,2000",
        "--hide-scrollbars",
    ):
        options.add_argument(flag)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


def _open(driver: Any, url: str) -> float:
    """Load ``url`` and wait until the script has drawn the charts; the render time in ms
    (navigation start to the charts drawn, from the page's own performance timeline)."""
    driver.get(url)
    _wait(driver, lambda d: d.execute_script("return document.body.dataset.rendered === '1'"))
    return driver.execute_script(
        "return performance.getEntriesByName('dashboard-rendered')[0].startTime"
    )


# The one error the browser logs on purpose: the 401 of a wrong key at the login form.
WRONG_KEY_LOG = (
    "/dashboard/login - Failed to load resource: the server responded with a status of 401"
)


def _errors(driver: Any) -> list[dict[str, Any]]:
    """The browser's console errors since the last call."""
    return [entry for entry in driver.get_log("browser") if entry["level"] == "SEVERE"]


def _wait(driver: Any, condition: Any, seconds: float = 30) -> None:
    from selenium.webdriver.support.ui import WebDriverWait

    WebDriverWait(driver, seconds).until(condition)


def _field(driver: Any, name: str) -> str:
    from selenium.webdriver.common.by import By

    return driver.find_element(By.CSS_SELECTOR, f'#policy [data-field="{name}"]').text


def _chart(driver: Any, chart: str, attribute: str) -> str:
    from selenium.webdriver.common.by import By

    return driver.find_element(By.ID, chart).get_attribute(f"data-{attribute}")


def _percent(accepted: int, decisions: int) -> str:
    per_mille = (2000 * accepted + decisions) // (2 * decisions)  # half up, as the page
    return f"{per_mille // 10}.{per_mille % 10}%"


def _assert_page_equals_api(driver: Any, http: httpx.Client, name: str) -> dict[str, Any]:
    """Every figure of the policy's section, and each chart's totals, against the API."""
    stats = http.get(f"/v1/policies/{name}").raise_for_status().json()["stats"]
    dash = http.get(f"/v1/dashboard/policies/{name}").raise_for_status().json()
    assert stats["decisions"] > 0
    for key in ("decisions", "accepted", "exploratory", "outcomes", "repaid", "defaulted"):
        assert _field(driver, f"stats.{key}") == str(stats[key]), key
    for key in ("pending", "expired", "reward", "model_version", "history"):
        assert _field(driver, f"stats.{key}") == str(stats[key]), key
    assert _field(driver, "accept_rate") == _percent(stats["accepted"], stats["decisions"])
    assert _field(driver, "batches") == str(dash["batches"])
    latency = f"{1000 * dash['last_decide']['seconds']:.1f} ms"
    assert _field(driver, "last_decide.seconds") == latency
    # the charts draw the API's series
    points = len(dash["series"])
    assert 0 < points <= 500
    assert _chart(driver, "chart-reward", "points") == str(points)
    assert _chart(driver, "chart-reward", "last") == str(stats["reward"])
    assert _chart(driver, "chart-accept", "exploratory") == str(stats["exploratory"])
    assert _chart(driver, "chart-outcomes", "outcomes") == str(stats["outcomes"])
    assert _chart(driver, "chart-outcomes", "pending") == str(stats["pending"])
    assert _chart(driver, "chart-pending-age", "pending") == str(stats["pending"])
    assert _chart(driver, "chart-model", "last") == str(stats["model_version"])
    # the policy list's row
    from selenium.webdriver.common.by import By

    row = driver.find_element(By.CSS_SELECTOR, f'#policy-list tr[data-policy="{name}"]')
    cells = {c.get_attribute("data-col"): c.text for c in row.find_elements(By.CSS_SELECTOR, "td")}
    assert cells["decisions"] == str(stats["decisions"])
    assert cells["reward"] == str(stats["reward"])
    assert cells["model_version"] == str(stats["model_version"])
    return dash


def test_replay_then_dashboard_with_login(browser, tmp_path):
    from selenium.webdriver.common.by import By

    with spawned_server(api_key=KEY) as url:
        replay = subprocess.run(
            [
                sys.executable,
                "-m",
                "simulator",
                "replay",
                "--url",
                url,
                "--api-key",
                KEY,
                "--dataset",
                "synthetic",
                "--steps",
                "30",
                "--seeds",
                "1",
                "--policy",
                "plot",
                "--out",
                str(tmp_path / "replay"),
            ],
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert replay.returncode == 0, replay.stderr[-2000:]
        http = httpx.Client(base_url=url, headers={"Authorization": f"Bearer {KEY}"})
        [policy] = http.get("/v1/policies").json()["policies"]
        name = policy["name"]
        assert policy["stats"]["decisions"] > 0 and policy["algorithm"] == "plot"

        # the page asks for the key, never in a URL: a form that posts it
        browser.get(f"{url}/dashboard")
        assert browser.current_url == f"{url}/dashboard/login"
        browser.find_element(By.ID, "key").send_keys("wrong")
        browser.find_element(By.ID, "login").click()
        _wait(browser, lambda d: d.find_elements(By.ID, "login-error"))
        assert browser.find_element(By.ID, "login-error").text == "Wrong API key."
        browser.find_element(By.ID, "key").send_keys(KEY)
        started = time.perf_counter()
        browser.find_element(By.ID, "login").click()
        _wait(browser, lambda d: d.execute_script("return document.body.dataset.rendered === '1'"))
        seconds = time.perf_counter() - started
        print(f"\ndashboard after login (a replay of 30 batches): {seconds:.3f} s")
        assert browser.current_url == f"{url}/dashboard"
        assert KEY not in browser.current_url
        [cookie] = browser.get_cookies()
        assert cookie["httpOnly"] is True and cookie["sameSite"] == "Strict"
        assert KEY not in cookie["value"]
        assert browser.execute_script("return document.cookie") == ""  # HttpOnly: no script

        dash = _assert_page_equals_api(browser, http, name)
        pseudo = sum(b["pseudo_labelled"] for b in dash["series"])
        assert _chart(browser, "chart-pseudo", "pseudo-labelled") == str(pseudo)
        lent = sum(b["pseudo_accepted"] for b in dash["series"])
        assert _chart(browser, "chart-pseudo", "pseudo-accepted") == str(lent)
        assert browser.find_elements(By.CSS_SELECTOR, "#chart-reward polyline")

        # it refreshes itself: new decisions appear without a reload
        rng = np.random.default_rng(0)
        before = int(_field(browser, "stats.decisions"))
        features = policy["features"]
        http.post(
            f"/v1/policies/{name}/decide",
            json={"applicants": rng.normal(size=(5, features)).round(3).tolist()},
        ).raise_for_status()
        _wait(browser, lambda _: _field(browser, "stats.decisions") == str(before + 5))
        _assert_page_equals_api(browser, http, name)
        logged = [e["message"] for e in browser.get_log("browser") if e["level"] == "SEVERE"]
        assert any(WRONG_KEY_LOG in message for message in logged), logged  # the wrong key
        assert [message for message in logged if WRONG_KEY_LOG not in message] == []
        SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        browser.save_screenshot(str(SCREENSHOT))
        assert SCREENSHOT.stat().st_size > 10_000

        # logging out ends the session: the page asks for the key again
        browser.find_element(By.ID, "logout").click()
        _wait(browser, lambda d: d.current_url == f"{url}/dashboard/login")
        browser.get(f"{url}/dashboard")
        assert browser.current_url == f"{url}/dashboard/login"
        assert _errors(browser) == []


def test_render_time_with_2000_batches(browser, monkeypatch):
    """A policy of 2,000 decide batches (a tiny greedy model, 4 applicants a batch, outcomes for
    half the accepts): the page still draws at most 500 points per chart."""
    monkeypatch.setenv("PLOT_SQLITE_SYNCHRONOUS", "OFF")  # the spawned server's: a faster setup
    rng = np.random.default_rng(1)
    with spawned_server() as url, httpx.Client(base_url=url, timeout=60) as http:
        body = {
            "name": "long",
            "algorithm": "greedy",
            "params": {"steps": 1, "hidden": 2, "seed": 1},
            "features": 2,
        }
        http.post("/v1/policies", json=body).raise_for_status()
        started = time.perf_counter()
        for b in range(2000):
            X = rng.normal(size=(4, 2)).round(3)
            decisions = (
                http.post("/v1/policies/long/decide", json={"applicants": X.tolist()})
                .raise_for_status()
                .json()["decisions"]
            )
            outcomes = [
                {"decision_id": d["decision_id"], "repaid": bool(x.sum() > 0)}
                for i, (d, x) in enumerate(zip(decisions, X, strict=True))
                if d["accept"] and (i + b) % 2 == 0
            ]
            if outcomes:
                http.post("/v1/feedback", json={"outcomes": outcomes}).raise_for_status()
        setup = time.perf_counter() - started

        json_started = time.perf_counter()
        dash = http.get("/v1/dashboard/policies/long").raise_for_status().json()
        json_seconds = time.perf_counter() - json_started
        assert dash["batches"] == 2000 and len(dash["series"]) == 500
        assert {b["last_batch"] - b["first_batch"] for b in dash["series"]} == {3}

        render_ms = _open(browser, f"{url}/dashboard?policy=long")
        cold = render_ms
        render_ms = _open(browser, f"{url}/dashboard?policy=long")  # warm: the usual reload
        print(
            f"\n2,000 batches ({dash['stats']['decisions']} decisions, setup {setup:.1f} s): "
            f"JSON {1000 * json_seconds:.0f} ms; page rendered in {cold:.0f} ms (first), "
            f"{render_ms:.0f} ms (reload), navigation start to charts drawn"
        )
        _assert_page_equals_api(browser, http, "long")
        assert _chart(browser, "chart-reward", "points") == "500"
        from selenium.webdriver.common.by import By

        assert not browser.find_elements(By.ID, "chart-pseudo")  # greedy: no PLOT panel
        assert _errors(browser) == []


def test_replay_prints_the_dashboard_url(tmp_path):
    """``--spawn``: the replay names the page of the server it started."""
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "simulator",
            "replay",
            "--spawn",
            "--dataset",
            "synthetic",
            "--steps",
            "2",
            "--seeds",
            "1",
            "--policy",
            "greedy",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    lines = [line for line in result.stdout.splitlines() if "/dashboard" in line]
    assert len(lines) == 1
    assert re.fullmatch(r"dashboard: http://127\.0\.0\.1:\d+/dashboard", lines[0]), lines
