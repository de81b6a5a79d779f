"""The dashboard in headless Chromium, against real server, UGV and camera processes."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

import pytest

from tests.integration.system import System, wait_until

pytestmark = pytest.mark.integration
# Chromium logs every 4xx response as a console error; these are the refusals the
# tests provoke on purpose, and the page shows them.
EXPECTED_REFUSAL = re.compile(r"Failed to load resource: .* status of (409|422)")


class Page:
    """A dashboard tab that records console errors and uncaught exceptions."""

    def __init__(self, browser: Any, system: System, viewport=(1280, 800), token: bool = True):
        self.context = browser.new_context(viewport={"width": viewport[0], "height": viewport[1]})
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.page.on("console", lambda m: m.type == "error" and self.errors.append(m.text))
        self.page.on("pageerror", lambda e: self.errors.append(f"uncaught: {e}"))
        url = f"http://127.0.0.1:{system.port}/"
        self.page.goto(url + (f"#token={system.token}" if token else ""))

    def unexpected_errors(self) -> list[str]:
        return [e for e in self.errors if not EXPECTED_REFUSAL.search(e)]

    def frames(self) -> int:
        return int(self.page.locator("#workspace").get_attribute("data-frames") or 0)

    def field(self, name: str) -> str:
        return self.page.locator(f'[data-field="{name}"]').inner_text()

    def click_world(self, system: System, x: float, y: float) -> None:
        """Click the workspace canvas at world (x, y) meters."""
        box = self.page.locator("#workspace").bounding_box()
        w_m, h_m = system.scene.geometry.size_m
        self.page.mouse.click(
            box["x"] + x / w_m * box["width"], box["y"] + (1 - y / h_m) * box["height"]
        )


@pytest.fixture
def tab(browser, live) -> Iterator[Page]:
    page = Page(browser, live)
    try:
        yield page
    finally:
        page.context.close()


def test_page_loads_without_errors_and_the_live_frame_updates(tab, live, shots):
    page = tab.page
    page.locator("#connection", has_text="live").wait_for(timeout=15_000)
    wait_until(lambda: tab.frames() >= 2, 15, "a camera frame on the page")
    first = tab.frames()
    wait_until(lambda: tab.frames() >= first + 5, 15, "the live frame to update")
    assert page.locator("#state").inner_text() == "idle"
    shown = re.match(r"x (-?\d+\.\d+) m, y (-?\d+\.\d+) m", tab.field("pose"))
    assert shown, tab.field("pose")
    start_x, start_y, _ = live.start_pose  # the UGV's estimated start pose, in meters
    assert float(shown[1]) == pytest.approx(start_x, abs=0.02)
    assert float(shown[2]) == pytest.approx(start_y, abs=0.02)
    assert "/#token" not in page.url and "token" not in page.url  # kept out of the bar
    # The overlays come from /api with the token (fetched, shown from blob: URLs).
    page.locator("#workspace[data-overlays]").wait_for(state="attached", timeout=10_000)
    for layer in ("edges", "obstacles", "arrows"):
        page.check(f'[data-layer="{layer}"]')
    page.screenshot(path=shots / "loaded.png")
    assert tab.unexpected_errors() == []


def test_a_click_in_an_obstacle_shows_the_servers_reason(tab, live, shots):
    tab.page.locator("#connection", has_text="live").wait_for(timeout=15_000)
    wait_until(lambda: tab.frames() >= 1, 15, "a camera frame")
    tab.click_world(live, 0.78, 2.38)  # inside the top-left box
    message = tab.page.locator("#message")
    message.filter(has_text="Goal refused").wait_for(timeout=10_000)
    assert "obstacle" in message.inner_text()
    assert "error" in (message.get_attribute("class") or "")
    tab.page.screenshot(path=shots / "refused.png")
    assert tab.page.locator("#state").inner_text() == "idle"  # nothing moved
    assert tab.unexpected_errors() == []


def test_a_click_sets_a_goal_the_ugv_moves_and_the_run_is_listed(tab, live, shots):
    page = tab.page
    page.locator("#connection", has_text="live").wait_for(timeout=15_000)
    wait_until(lambda: tab.frames() >= 1, 15, "a camera frame")
    tab.click_world(live, *live.scene.goal_xy)
    page.locator("#state", has_text="navigating").wait_for(timeout=15_000)
    canvas = page.locator("#workspace")

    def drawn() -> int:
        return int(canvas.get_attribute("data-estimate-points") or 0)

    wait_until(lambda: drawn() >= 5, 20, "the red trajectory to start")
    first = drawn()
    wait_until(lambda: drawn() >= first + 20, 20, "the red trajectory to grow")
    assert abs(live.truth()["linear_x"]) > 0.01  # the real UGV is moving
    assert "m/s" in tab.field("speed") and "cm" in tab.field("error")
    page.screenshot(path=shots / "navigating.png")
    page.locator("#state", has_text="arrived").wait_for(timeout=90_000)
    runs = live.http.get("/api/runs", headers=live.auth).json()
    run_id = live.status()["run_id"] or max(r["run_id"] for r in runs)
    row = page.locator(f'#runs tr[data-run="{run_id}"]')
    row.filter(has_text="arrived").wait_for(timeout=10_000)
    assert re.search(r"\d+\.\d+ / \d+\.\d+", row.inner_text())  # error mean / max, cm
    row.get_by_role("button", name="Replay").click()
    page.locator("#replay-stop").wait_for(state="visible", timeout=5_000)
    page.wait_for_timeout(1500)
    page.screenshot(path=shots / "arrived-replay.png")
    assert tab.unexpected_errors() == []


def test_the_token_is_asked_for_once_and_a_wrong_one_is_refused(browser, live, shots):
    tab = Page(browser, live, token=False)
    try:
        page = tab.page
        dialog = page.locator("#token-dialog")
        dialog.wait_for(state="visible", timeout=10_000)
        page.fill("#token-input", "not-the-token")
        page.click("#token-form button")
        page.locator("#token-error", has_text="refused").wait_for(timeout=10_000)
        page.fill("#token-input", live.token)
        page.click("#token-form button")
        page.locator("#connection", has_text="live").wait_for(timeout=15_000)
        # Kept for the session: a reload connects without asking again.
        page.reload()
        page.locator("#connection", has_text="live").wait_for(timeout=15_000)
        assert not dialog.is_visible()
        page.screenshot(path=shots / "token.png")
    finally:
        tab.context.close()


def test_the_page_fits_a_narrow_screen(browser, live, shots):
    tab = Page(browser, live, viewport=(390, 844))
    try:
        page = tab.page
        page.locator("#connection", has_text="live").wait_for(timeout=15_000)
        wait_until(lambda: tab.frames() >= 1, 15, "a camera frame")
        width = page.evaluate("document.documentElement.scrollWidth")
        assert width <= 390, f"the page is {width} px wide on a 390 px screen"
        box = page.locator("#workspace").bounding_box()
        assert box["width"] <= 390 and box["width"] > 300
        # Opened after the run ended, it shows that run's trajectory rather than nothing.
        canvas = page.locator("#workspace")
        wait_until(
            lambda: int(canvas.get_attribute("data-estimate-points") or 0) > 20,
            10,
            "the last run's trajectory",
        )
        page.screenshot(path=shots / "narrow.png", full_page=True)
        assert tab.unexpected_errors() == []
    finally:
        tab.context.close()
