"""The dashboard in headless Chromium, against real server, UGV and camera processes."""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Iterator
from typing import Any

import pytest

from camera_sim.scenes import builtin_scenario, scene_from_scenario
from experiments.launcher import LocalSystem, fleet_of, wait_for
from experiments.rig import System

pytestmark = [pytest.mark.integration, pytest.mark.slow]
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
    wait_for(lambda: tab.frames() >= 2, 15, "a camera frame on the page")
    first = tab.frames()
    wait_for(lambda: tab.frames() >= first + 5, 15, "the live frame to update")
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
    wait_for(lambda: tab.frames() >= 1, 15, "a camera frame")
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
    wait_for(lambda: tab.frames() >= 1, 15, "a camera frame")
    tab.click_world(live, *live.scene.goal_xy)
    page.locator("#state", has_text="navigating").wait_for(timeout=15_000)
    canvas = page.locator("#workspace")

    def drawn() -> int:
        return int(canvas.get_attribute("data-estimate-points") or 0)

    wait_for(lambda: drawn() >= 5, 20, "the red trajectory to start")
    first = drawn()
    wait_for(lambda: drawn() >= first + 20, 20, "the red trajectory to grow")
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
        wait_for(lambda: tab.frames() >= 1, 15, "a camera frame")
        width = page.evaluate("document.documentElement.scrollWidth")
        assert width <= 390, f"the page is {width} px wide on a 390 px screen"
        box = page.locator("#workspace").bounding_box()
        assert box["width"] <= 390 and box["width"] > 300
        # Opened after the run ended, it shows that run's trajectory rather than nothing.
        canvas = page.locator("#workspace")
        wait_for(
            lambda: int(canvas.get_attribute("data-estimate-points") or 0) > 20,
            10,
            "the last run's trajectory",
        )
        page.screenshot(path=shots / "narrow.png", full_page=True)
        assert tab.unexpected_errors() == []
    finally:
        tab.context.close()


# -- a fleet ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def fleet(browser, numba_cache_warm) -> Iterator[LocalSystem]:
    """Two UGV processes (ugv1, ugv2) under one camera, the workspace uploaded, both seen.
    (After ``browser``: without Chromium nothing is started.)"""
    spec = builtin_scenario("fleet-swap")
    spec = spec.model_copy(update={"ugvs": spec.ugvs[:2]})
    system = LocalSystem(scene_from_scenario(spec), prefix="ispace-fleet-", ugvs=fleet_of(spec))
    try:
        with system.client() as http:
            system.prepare(http)
        yield system
    finally:
        system.stop()


def canvas_pixel(page: Any, system: LocalSystem, x: float, y: float) -> tuple[int, int, int]:
    """The workspace canvas's colour at world (x, y) meters, from its pixels."""
    w_m, h_m = system.scene.geometry.size_m
    rgba = page.evaluate(
        """([fx, fy]) => {
            const c = document.querySelector("#workspace");
            const px = Math.min(c.width - 1, Math.round(fx * c.width));
            const py = Math.min(c.height - 1, Math.round(fy * c.height));
            return Array.from(c.getContext("2d").getImageData(px, py, 1, 1).data);
        }""",
        [x / w_m, 1 - y / h_m],
    )
    r, g, b = rgba[:3]
    return r, g, b


def hex_rgb(colour: str | None) -> tuple[int, int, int]:
    assert colour is not None and re.fullmatch(r"#[0-9a-fA-F]{6}", colour), colour
    return int(colour[1:3], 16), int(colour[3:5], 16), int(colour[5:7], 16)


def near(a: tuple[int, ...], b: tuple[int, ...], tol: int = 24) -> bool:
    return all(abs(p - q) <= tol for p, q in zip(a, b, strict=True))


def test_a_fleet_is_drawn_in_its_colours_and_a_click_sends_the_selected_ugv(browser, fleet, shots):
    system = fleet
    tab = Page(browser, system)
    try:
        page = tab.page
        page.locator("#connection", has_text="live").wait_for(timeout=15_000)
        wait_for(lambda: tab.frames() >= 1, 15, "a camera frame")
        entries = page.locator("#fleet li")
        wait_for(lambda: entries.count() == 2, 10, "both UGVs in the list")
        canvas = page.locator("#workspace")
        wait_for(lambda: canvas.get_attribute("data-ugvs") == "2", 10, "both UGVs drawn")
        ids = [entries.nth(i).get_attribute("data-ugv") for i in range(2)]
        assert ids == ["ugv1", "ugv2"]  # by priority, as GET /api/ugvs
        # A colour each: the list's swatch is the colour drawn.
        colours = {i: entries.nth(k).get_attribute("data-colour") for k, i in enumerate(ids)}
        assert len(set(colours.values())) == 2, colours
        for k, ugv_id in enumerate(ids):
            swatch = entries.nth(k).locator(".swatch")
            shown = swatch.evaluate("el => getComputedStyle(el).backgroundColor")
            assert shown == "rgb({}, {}, {})".format(*hex_rgb(colours[ugv_id]))
            assert entries.nth(k).get_attribute("data-state") == "idle"
            assert "idle" in entries.nth(k).inner_text()
        # The first is selected at first; every UGV is drawn where it stands, in its colour.
        assert canvas.get_attribute("data-selected") == "ugv1"
        assert "selected" in (entries.nth(0).get_attribute("class") or "")
        with system.client() as http:
            listed = {u["id"]: u for u in http.get("/api/ugvs").json()["ugvs"]}
        for ugv_id, u in listed.items():
            want = hex_rgb(colours[ugv_id])
            wait_for(
                lambda u=u, want=want: near(
                    canvas_pixel(page, system, u["pose"]["x"], u["pose"]["y"]), want
                ),
                5,
                f"{ugv_id} drawn in {colours[ugv_id]}",
            )

        # Chosen in the list, ugv2 is selected (the <select> follows) ...
        page.locator('#fleet li[data-ugv="ugv2"] button').click()
        wait_for(lambda: canvas.get_attribute("data-selected") == "ugv2", 5, "ugv2 selected")
        assert page.locator("#ugv").input_value() == "ugv2"
        assert "ugv2" in page.locator("#status-ugv").inner_text()
        # ... and a click on the workspace sends ugv2, not ugv1.
        goal = (3.3, 0.6)
        tab.click_world(system, *goal)
        page.locator("#message", has_text="Goal (").wait_for(timeout=10_000)
        assert "error" not in (page.locator("#message").get_attribute("class") or "")
        with system.client() as http:
            ugv2 = http.get("/api/ugvs/ugv2").json()
            ugv1 = http.get("/api/ugvs/ugv1").json()
        assert ugv2["goal"] is not None
        assert math.dist((ugv2["goal"]["x"], ugv2["goal"]["y"]), goal) < 0.03
        assert ugv1["goal"] is None and ugv1["state"] == "idle"
        entry2 = page.locator('#fleet li[data-ugv="ugv2"]')
        wait_for(
            lambda: entry2.get_attribute("data-state") in ("navigating", "arrived"),
            15,
            "ugv2 to navigate",
        )
        assert re.search(r"\d+\.\d\d m", entry2.inner_text())  # its distance to the goal
        # Its goal is marked in its colour; ugv1 is still drawn, in its own.
        wait_for(
            lambda: near(canvas_pixel(page, system, *goal), hex_rgb(colours["ugv2"])),
            5,
            "ugv2's goal marked in its colour",
        )
        p1 = listed["ugv1"]["pose"]
        assert near(canvas_pixel(page, system, p1["x"], p1["y"]), hex_rgb(colours["ugv1"]))
        page.wait_for_timeout(1500)  # a little of the way, for the picture
        page.screenshot(path=shots / "fleet.png")

        # The <select> still selects, and the list follows; ugv2's path is then drawn as
        # one of the others' (fetched from its plan).
        page.select_option("#ugv", "ugv1")
        wait_for(lambda: canvas.get_attribute("data-selected") == "ugv1", 5, "ugv1 selected")
        assert "selected" in (entries.nth(0).get_attribute("class") or "")
        assert "selected" not in (entries.nth(1).get_attribute("class") or "")
        wait_for(lambda: canvas.get_attribute("data-paths") == "1", 10, "ugv2's path")
        assert tab.unexpected_errors() == []
    finally:
        tab.context.close()


# How often the meeting is staged before the test fails. In CI (a fresh clone, two
# cores) ugv2 sometimes did not reach `yielding` within 40 s, in 2 of 3 runs on
# 2026-12-16, though it always did here; the cause is not found. Each miss is reported
# as a warning with the states ugv2 went through, so that the next look has them.
YIELD_ATTEMPTS = 3


def test_a_yielding_ugv_shows_where_it_yields(browser, shots):
    """Head-on in a corridor too narrow for both, ugv2 (the lower priority) gets out of
    ugv1's way: the list says so and its yield point is drawn, in its colour."""
    for attempt in range(1, YIELD_ATTEMPTS + 1):
        try:
            _stage_a_yield(browser, shots)
            return
        except YieldMissed as missed:
            warnings.warn(f"attempt {attempt} of {YIELD_ATTEMPTS}: {missed}", stacklevel=1)
    pytest.fail(f"ugv2 never yielded in {YIELD_ATTEMPTS} attempts (see the warnings)")


class YieldMissed(Exception):
    """ugv2 did not reach the yielding state in time."""


def fleet_brief(http) -> str:
    """Each UGV's state, pose, sync and live-world timing: short enough to survive the
    folding of a CI log, which the whole status does not."""
    out = []
    for u in http.get("/api/ugvs").json()["ugvs"]:
        live, pose = u.get("live") or {}, u.get("pose") or {}
        out.append(
            f"{u['id']}: {u['state']} at ({pose.get('x', 0):.2f}, {pose.get('y', 0):.2f}) "
            f"synced={u.get('synced')} replan_ms={live.get('replan_ms')} "
            f"held_by={live.get('held_by')} yielding_to={live.get('yielding_to')}"
        )
    return "; ".join(out)


def _stage_a_yield(browser, shots) -> None:
    spec = builtin_scenario("fleet-corridor")
    system = LocalSystem(scene_from_scenario(spec), prefix="ispace-fleet-", ugvs=fleet_of(spec))
    tab = None
    try:
        with system.client() as http:
            system.prepare(http)
            tab = Page(browser, system)
            page = tab.page
            page.locator("#connection", has_text="live").wait_for(timeout=15_000)
            canvas = page.locator("#workspace")
            wait_for(lambda: canvas.get_attribute("data-ugvs") == "2", 10, "both UGVs drawn")
            page.locator('#fleet li[data-ugv="ugv2"] button').click()  # drawn thicker
            wait_for(lambda: canvas.get_attribute("data-selected") == "ugv2", 5, "ugv2 selected")
            for entry in spec.ugvs:
                r = http.post(
                    f"/api/ugvs/{entry.id}/goal", json={"x": entry.goal[0], "y": entry.goal[1]}
                )
                assert r.status_code == 202, r.text
            entry2 = page.locator('#fleet li[data-ugv="ugv2"]')
            seen: list[str] = []  # what the server said, so that a failure tells the story

            def yielding_shown() -> bool:
                u = http.get("/api/ugvs/ugv2").json()
                if not seen or seen[-1] != u["state"]:
                    seen.append(u["state"])
                return entry2.get_attribute("data-state") == "yielding"

            try:
                wait_for(yielding_shown, 40, "ugv2 to yield")
            except AssertionError as err:
                raise YieldMissed(f"{err}; ugv2 went {seen}; {fleet_brief(http)}") from err
            assert "yielding to ugv1" in (entry2.get_attribute("title") or "")
            wait_for(lambda: canvas.get_attribute("data-yield-points") == "1", 5, "a yield point")
            colour = hex_rgb(entry2.get_attribute("data-colour"))

            def ring_drawn() -> bool:
                # A hollow circle of 8 canvas px around the yield point, in ugv2's colour.
                u = http.get("/api/ugvs/ugv2").json()
                yp = u["live"]["yield_point"]
                if u["state"] != "yielding" or yp is None:
                    return False
                w_m, _ = system.scene.geometry.size_m
                px_m = w_m / int(canvas.get_attribute("width"))  # meters per canvas px
                ring = [
                    canvas_pixel(
                        page,
                        system,
                        yp[0] + 8 * px_m * math.cos(a),
                        yp[1] + 8 * px_m * math.sin(a),
                    )
                    for a in (k * math.pi / 4 for k in range(8))
                ]
                return sum(near(p, colour, 40) for p in ring) >= 5

            wait_for(ring_drawn, 5, "the yield point's ring in ugv2's colour")
            page.screenshot(path=shots / "yielding.png")
            assert tab.unexpected_errors() == []
    finally:
        if tab is not None:
            tab.context.close()
        system.stop()
