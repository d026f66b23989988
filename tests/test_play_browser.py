"""The play page in a real browser: Debian's headless Chromium, driven by Playwright.

Run with ``pytest -m browser`` (needs ``pip install 'ssrl[play]' playwright`` and
``apt-get install chromium``). With SSRL_PLAY_SCREENSHOT=<file> the page-load test saves its
screenshot there (docs/figures/play.png is one)."""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.browser

pytest.importorskip("aiohttp")
sync_api = pytest.importorskip("playwright.sync_api")

from ssrl.play.browser import CHROMIUM, ServerThread, launch_chromium  # noqa: E402
from ssrl.play.engine import read_steps  # noqa: E402
from ssrl.play.replay import read_play_trials, replay_play_trial  # noqa: E402
from ssrl.play.session import MAX_STEER, PlayConfig, PlaySession  # noqa: E402

if not os.path.exists(CHROMIUM):
    pytest.skip(f"no {CHROMIUM}: apt-get install chromium", allow_module_level=True)


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        b = launch_chromium(p)
        yield b
        b.close()


@pytest.fixture
def served(tmp_path):
    session = PlaySession(PlayConfig(time_limit=4.0, k=2), tmp_path / "session")
    with ServerThread(session, speed=2.0) as server:
        yield server


def wait_for(page, expression: str, timeout: float = 15_000):
    page.wait_for_function(expression, timeout=timeout)


def open_page(browser, served):
    # The page's CSP forbids eval, which Playwright's wait_for_function uses: lifted for tests.
    page = browser.new_page(viewport={"width": 1000, "height": 680}, bypass_csp=True)
    page.goto(served.url)
    wait_for(page, "window.__ssrl && window.__ssrl.setup && window.__ssrl.role === 'play'")
    return page


def test_page_loads_and_draws(browser, served, tmp_path):
    page = open_page(browser, served)
    assert "ssrl play" in page.title()
    wait_for(page, "window.__ssrl.frames > 10")
    assert page.locator("#goal").inner_text() not in ("", "-")
    page.keyboard.press("Space")
    page.keyboard.down("ArrowUp")
    wait_for(page, "window.__ssrl.state && window.__ssrl.state.step >= 12")
    shot = tmp_path / "play.png"
    page.screenshot(path=str(shot))
    page.keyboard.up("ArrowUp")
    assert shot.stat().st_size > 10_000
    target = os.environ.get("SSRL_PLAY_SCREENSHOT")
    if target:
        shutil.copyfile(shot, Path(target))
    page.close()


def test_held_keys_steer_and_the_trial_replays(browser, served):
    page = open_page(browser, served)
    page.keyboard.down("ArrowUp")  # held before the trial starts: its first step has them
    page.keyboard.down("ArrowLeft")
    page.keyboard.press("Space")
    wait_for(page, "window.__ssrl.state.step >= 8")
    page.keyboard.up("ArrowLeft")
    page.keyboard.down("ArrowRight")
    wait_for(page, "window.__ssrl.state.step >= 16")
    page.keyboard.up("ArrowRight")
    wait_for(page, "window.__ssrl.trialEnds.length >= 1")
    page.close()
    out = served.session.out
    st = read_steps(out, "ssrl")
    theta = st["leader_action"][:, 0]
    # The recorded theta_L follows the keys: left (+max) first, then right (-max), then 0
    # (a step may fall between one key's release and the next one's press: 0 there).
    changes = [theta[0]] + [b for a, b in zip(theta[:-1], theta[1:], strict=True) if b != a]
    assert [v for v in changes if v != 0.0] == [MAX_STEER, -MAX_STEER] and theta[-1] == 0.0
    assert np.sum(theta == MAX_STEER) >= 4 and np.sum(theta == -MAX_STEER) >= 4
    assert np.all(st["leader_action"][:, 1] == 3.0)  # up was held throughout
    r = replay_play_trial(out, 0)
    assert np.array_equal(r.path, r.recorded_path)


def test_mind_panel_updates(browser, served):
    page = open_page(browser, served)
    assert page.locator("#mind-goal").inner_text() == "-"
    page.keyboard.press("Space")
    wait_for(page, "window.__ssrl.state.step >= 3")
    wait_for(page, "document.getElementById('mind-goal').textContent !== '-'")
    mind = page.evaluate("window.__ssrl.state.mind")
    assert page.locator("#mind-goal").inner_text() == mind["goal"].replace("_", " ")
    assert page.locator("#mind-situation").inner_text() == str(mind["situation"])
    page.close()


def test_closing_the_page_mid_trial_keeps_the_data(browser, served):
    page = open_page(browser, served)
    page.keyboard.press("Space")
    page.keyboard.down("ArrowUp")
    wait_for(page, "window.__ssrl.state.step >= 6")
    page.close()
    deadline = time.monotonic() + 10
    while not (served.session.out / "trials.csv").exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    row = read_play_trials(served.session.out)[0]
    assert row["status"] == "disconnected" and row["steps"] >= 6
    r = replay_play_trial(served.session.out, 0)
    assert np.array_equal(r.path, r.recorded_path)


def test_bad_messages_from_the_browser_are_refused(browser, served):
    page = open_page(browser, served)
    errors = page.evaluate(
        """async () => {
          const ws = new WebSocket(`ws://${location.host}/ws`);
          const got = [];
          ws.onmessage = (ev) => {
            const m = JSON.parse(ev.data);
            if (m.type === 'error') got.push(m.error);
          };
          await new Promise((ok) => { ws.onopen = ok; });
          ws.send('{bad');
          ws.send(JSON.stringify({type: 'stick', steer: 7, push: 0}));
          ws.send(JSON.stringify({type: 'start'}));
          for (let i = 0; i < 100 && got.length < 3; i++) {
            await new Promise((ok) => setTimeout(ok, 20));
          }
          ws.close();
          return got;
        }"""
    )
    assert "not JSON" in errors[0]
    assert "'steer' must be a number in [-1, 1], got 7" in errors[1]
    assert "watching" in errors[2]  # the page itself holds the seat
    assert page.evaluate("window.__ssrl.role") == "play"
    page.close()
