// The dashboard: wires the telemetry stream, the workspace view, the charts and the
// controls together. Plain ES modules, no build step, nothing from a CDN.

import { Api, ApiError, Telemetry, forgetToken, saveToken, takeToken } from "./api.js";
import { RollingChart } from "./chart.js";
import { WorkspaceView } from "./view.js";

const $ = (sel) => document.querySelector(sel);
const ACTIVE = new Set([
  "planning", "navigating", "ugv_lost", "link_too_slow", "blocked", "yielding",
]);
// The live-obstacle overlay changes with every frame: fetched at most this often, and only
// while the status says there is something live to show.
const LIVE_REFRESH_MS = 250;
// The ideal paths of the UGVs that are not selected: fetched when their plan changes, at
// most this often each (a live world replans many times a second), arrows thinned out.
const OTHER_PLAN_REFRESH_MS = 1000;
const OTHER_PLAN_STEP = 64;

const view = new WorkspaceView($("#workspace"));
const charts = {
  error: new RollingChart($("#chart-error"), {
    title: "distance error", unit: "cm", series: [{ label: "error", color: "#ff3b3b" }],
  }),
  delay: new RollingChart($("#chart-delay"), {
    title: "delay", unit: "s",
    series: [
      { label: "round trip", color: "#4aa3ff" },
      { label: "loop", color: "#f0b43c" },
      { label: "camera", color: "#98a2ae" },
    ],
  }),
  gain: new RollingChart($("#chart-gain"), {
    title: "GSM gain", unit: "×", series: [{ label: "gain", color: "#3ccf7a" }],
  }),
};

const state = {
  api: null,
  telemetry: null,
  selected: null, // UGV id
  runId: undefined,
  planVersion: null,
  framesShown: 0,
  live: { loading: false, at: 0, shown: false }, // the live.png overlay's fetches
  ugvs: [], // the newest status of every UGV, in priority order
  states: new Map(), // UGV id -> its state in the previous status
  others: new Map(), // UGV id -> {version, at, loading}: fetches of its ideal path
};

/** Natural order of ids, as the server ranks priority: digit runs compare as numbers
 * (ugv2 < ugv10), and before letters. */
function byPriority(a, b) {
  const pa = a.match(/\d+|\D+/g) || [];
  const pb = b.match(/\d+|\D+/g) || [];
  for (let i = 0; i < Math.min(pa.length, pb.length); i++) {
    const na = /^\d/.test(pa[i]);
    const nb = /^\d/.test(pb[i]);
    if (na && nb && Number(pa[i]) !== Number(pb[i])) return Number(pa[i]) - Number(pb[i]);
    if (na !== nb) return na ? -1 : 1;
    if (!na && pa[i] !== pb[i]) return pa[i] < pb[i] ? -1 : 1;
  }
  return pa.length - pb.length;
}

// -- messages ---------------------------------------------------------------------
function say(text, kind = "ok") {
  const el = $("#message");
  el.textContent = text;
  el.className = `message ${kind}`;
}

// -- token ------------------------------------------------------------------------
function askToken(reason) {
  const dialog = $("#token-dialog");
  $("#token-error").textContent = reason || "";
  if (!dialog.open) dialog.showModal();
}

$("#token-form").addEventListener("submit", () => {
  const token = $("#token-input").value.trim();
  if (!token) return;
  saveToken(token);
  start(token);
});

function start(token) {
  if (state.telemetry) state.telemetry.close();
  state.api = new Api(token);
  view.fetchImage = (path) => state.api.image(path);
  view.overlayKey = null; // fetch the overlays again, with this token
  state.telemetry = new Telemetry(token, {
    onOpen: () => setConnection(true),
    onClose: () => setConnection(false),
    onRefused: (reason) => {
      forgetToken();
      askToken(`The server refused the token: ${reason}`);
    },
    onStatus,
    onFrame,
  });
  loadRuns();
}

function setConnection(on) {
  const el = $("#connection");
  el.textContent = on ? "live" : "offline";
  el.className = `badge ${on ? "on" : "off"}`;
}

// -- telemetry --------------------------------------------------------------------
async function onFrame(blob) {
  let bitmap;
  try {
    bitmap = await createImageBitmap(blob);
  } catch {
    return; // a frame the browser cannot decode: wait for the next one
  }
  if (view.frame && view.frame.close) view.frame.close();
  view.frame = bitmap;
  view.invalidate();
  state.framesShown += 1;
  const frames = $("#frames");
  frames.textContent = String(state.framesShown);
  $("#workspace").dataset.frames = String(state.framesShown);
}

function onStatus(msg) {
  if (msg.type !== "status") return;
  if (msg.workspace) view.setWorkspace(msg.workspace);
  $("#hint").textContent = !msg.camera_connected
    ? "No camera frames: is the camera running?"
    : msg.workspace && !msg.workspace.uploaded
      ? "Obstacles from the camera's first frame (upload an empty-workspace image to replace them)"
      : "";
  const ugvs = [...msg.ugvs].sort((a, b) => byPriority(a.id, b.id));
  state.ugvs = ugvs;
  updateUgvList(ugvs);
  const ugv = ugvs.find((u) => u.id === state.selected) || null;
  view.ugv = ugv;
  view.setFleet(ugvs, state.selected);
  updateFleetList(ugvs);
  updateOtherPaths(ugvs);
  // A run of any UGV that has just ended: list it.
  const ended = ugvs.some((u) => ACTIVE.has(state.states.get(u.id)) && !ACTIVE.has(u.state));
  state.states = new Map(ugvs.map((u) => [u.id, u.state]));
  if (ended) loadRuns();
  if (!ugv) {
    $("#state").textContent = "no UGV";
    $("#state").className = "badge";
    updateLive(null);
    view.invalidate();
    return;
  }
  if (ugv.run_id !== state.runId) onRunChanged(ugv.run_id);
  if (ugv.plan_version !== state.planVersion) loadPlan(ugv.plan_version);
  if (ugv.state === "navigating") view.addPose(ugv);
  showStatus(ugv, msg.t);
  updateLive(ugv);
  const t = msg.t;
  charts.error.push(t, [ugv.distance_error_m === null ? null : 100 * ugv.distance_error_m]);
  charts.delay.push(t, [ugv.rtt_s, ugv.loop_delay_s, ugv.camera_latency_s]);
  charts.gain.push(t, [ugv.gain]);
  for (const chart of Object.values(charts)) chart.draw(t);
  view.invalidate();
}

function updateUgvList(ugvs) {
  const select = $("#ugv");
  const ids = ugvs.map((u) => u.id);
  const have = [...select.options].map((o) => o.value);
  if (ids.join() !== have.join()) {
    select.replaceChildren(...ids.map((id) => new Option(id, id)));
  }
  if (!ids.includes(state.selected)) selectUgv(ids[0] || null);
  if (state.selected) select.value = state.selected;
}

/** The fleet list: an entry per UGV (colour, id, state, distance to its goal), updated
 * in place (an entry replaced under the pointer would lose the click). */
function updateFleetList(ugvs) {
  const list = $("#fleet");
  const ids = ugvs.map((u) => u.id);
  const have = [...list.children].map((li) => li.dataset.ugv);
  if (ids.join() !== have.join()) list.replaceChildren(...ids.map(fleetEntry));
  list.dataset.count = String(ids.length);
  ugvs.forEach((u, i) => {
    const li = list.children[i];
    const colour = view.colourOf(u.id);
    const text = (sel, value) => {
      const el = li.querySelector(sel);
      if (el.textContent !== value) el.textContent = value;
    };
    li.dataset.state = u.state;
    li.dataset.colour = colour;
    li.querySelector(".swatch").style.background = colour;
    text(".ugv-state", u.state);
    li.querySelector(".ugv-state").className = `ugv-state badge ${u.state}`;
    text(".ugv-distance", u.distance_to_goal_m === null || u.distance_to_goal_m === undefined
      ? "–" : `${u.distance_to_goal_m.toFixed(2)} m`);
    const selected = u.id === state.selected;
    li.classList.toggle("selected", selected);
    li.querySelector("button").setAttribute("aria-pressed", String(selected));
    const why = u.live && u.live.yielding_to && u.live.yielding_to.length
      ? `yielding to ${u.live.yielding_to.join(", ")}` : u.error || "";
    li.title = why;
    li.classList.toggle("offline", !u.connected);
  });
}

function fleetEntry(id) {
  const li = document.createElement("li");
  li.dataset.ugv = id;
  const button = document.createElement("button");
  button.type = "button";
  button.title = `select ${id}: a click on the workspace sends it there`;
  const part = (cls, text = "") => {
    const span = document.createElement("span");
    span.className = cls;
    span.textContent = text;
    return span;
  };
  button.append(part("swatch ugv"), part("ugv-id", id), part("ugv-state badge"),
    part("ugv-distance"));
  button.addEventListener("click", () => selectUgv(id));
  li.append(button);
  return li;
}

/** Fetch the ideal path of every UGV but the selected one when its plan changes (the
 * selected one's comes with its field arrows, in loadPlan). */
function updateOtherPaths(ugvs) {
  for (const id of [...state.others.keys()]) {
    if (!ugvs.some((u) => u.id === id)) state.others.delete(id);
  }
  if (!state.api) return;
  const now = performance.now();
  for (const u of ugvs) {
    if (u.id === state.selected) continue;
    let entry = state.others.get(u.id);
    if (!entry) {
      entry = { version: undefined, at: 0, loading: false };
      state.others.set(u.id, entry);
    }
    const version = u.plan_version ?? null;
    if (version === entry.version || entry.loading) continue;
    if (version === null) {
      entry.version = null;
      view.setPath(u.id, null);
      continue;
    }
    if (now - entry.at < OTHER_PLAN_REFRESH_MS) continue;
    entry.loading = true;
    entry.at = now;
    const id = u.id;
    state.api.get(`/api/ugvs/${encodeURIComponent(id)}/plan?step=${OTHER_PLAN_STEP}`)
      .then((plan) => {
        entry.version = version;
        if (state.others.get(id) === entry) view.setPath(id, plan.path);
      })
      .catch(() => {
        // Gone meanwhile (404): the next status says whether there is a plan to fetch.
      })
      .finally(() => {
        entry.loading = false;
      });
  }
}

/** Select a UGV: the one the status panel, charts and overlays show, and the one a
 * click on the workspace sends. */
function selectUgv(id) {
  if (id === state.selected) return;
  const previous = state.selected;
  state.selected = id;
  if (id) $("#ugv").value = id;
  $("#status-ugv").textContent = id ? `of ${id}` : "";
  view.setLive(null);
  state.live.shown = false;
  state.live.at = 0;
  state.runId = undefined;
  state.planVersion = null;
  view.plan = null;
  view.resetTrajectories();
  if (id) view.setPath(id, null); // drawn from its plan now
  // The one no longer selected is drawn from its own plan fetch, like the others.
  if (previous) state.others.delete(previous);
  for (const chart of Object.values(charts)) chart.clear();
  if (state.ugvs.length) {
    view.ugv = state.ugvs.find((u) => u.id === id) || null;
    view.setFleet(state.ugvs, id);
    updateFleetList(state.ugvs);
  }
  view.invalidate();
}

/** Fetch the selected UGV's live overlay while its status counts live obstacles (at
 * most every LIVE_REFRESH_MS, one fetch at a time); clear it when there are none. */
function updateLive(ugv) {
  const live = ugv && ugv.live;
  const canvas = $("#workspace");
  canvas.dataset.movers = String(live && live.movers ? live.movers.length : 0);
  const something = live && (live.blocked_cells > 0 || live.obstacle_cells > 0);
  if (!something || !view.layers.has("live")) {
    if (state.live.shown) view.setLive(null);
    state.live.shown = false;
    state.live.at = 0;
    return;
  }
  const now = performance.now();
  if (state.live.loading || now - state.live.at < LIVE_REFRESH_MS || !state.api) return;
  state.live.loading = true;
  state.live.at = now;
  const id = ugv.id;
  state.api.image(`/api/ugvs/${encodeURIComponent(id)}/live.png?t=${Date.now()}`)
    .then((blob) => {
      // Shown unless the UGV was switched or the live obstacles went meanwhile.
      if (state.selected === id && state.live.at !== 0) {
        view.setLive(blob);
        state.live.shown = true;
      }
    })
    .catch(() => {
      // Not yet (409) or gone: the next status after the interval tries again.
    })
    .finally(() => {
      state.live.loading = false;
    });
}

$("#ugv").addEventListener("change", (e) => selectUgv(e.target.value));

const fmt = (v, digits, unit) => (v === null || v === undefined ? "–" : `${v.toFixed(digits)} ${unit}`);

function showStatus(ugv, t) {
  const badge = $("#state");
  badge.textContent = ugv.state;
  badge.className = `badge ${ugv.state}`;
  const set = (field, text) => {
    document.querySelector(`[data-field="${field}"]`).textContent = text;
  };
  // A lost UGV says why (not seen, or its link dropped); so does a run that stopped.
  const why = ugv.error && !["planning", "navigating"].includes(ugv.state);
  const since = ugv.live && ugv.live.blocked_since;
  const waited = ugv.state === "blocked" && since ? ` for ${Math.max(0, t - since).toFixed(0)} s` : "";
  set("state", `${ugv.state}${waited}${why ? ` (${ugv.error})` : ""}`);
  set("pose", ugv.pose
    ? `x ${ugv.pose.x.toFixed(3)} m, y ${ugv.pose.y.toFixed(3)} m, θ ${(ugv.pose.theta * 180 / Math.PI).toFixed(1)}°`
    : "not seen");
  set("speed", fmt(ugv.speed_mps, 3, "m/s"));
  set("to_goal", fmt(ugv.distance_to_goal_m, 3, "m"));
  set("error", ugv.distance_error_m === null ? "–" : `${(100 * ugv.distance_error_m).toFixed(1)} cm`);
  set("rtt", fmt(ugv.rtt_s, 3, "s"));
  set("loop", fmt(ugv.loop_delay_s, 3, "s"));
  set("camera", fmt(ugv.camera_latency_s, 3, "s"));
  set("gain", ugv.gain === null ? "–" : ugv.gain.toFixed(2));
  set("lookahead", ugv.reference
    ? `δL ${ugv.reference.steps} (${ugv.reference.lookahead_m.toFixed(2)} m)` : "–");
  set("rejected", String(ugv.commands_rejected ?? 0));
  const live = ugv.live;
  set("replans", live ? `${live.replans_per_s.toFixed(1)} /s (${live.replans} in all)` : "live world off");
  set("replan_p95", live && live.replan_ms ? `${live.replan_ms.p95.toFixed(1)} ms` : "–");
  // A blocked UGV is stopped, waiting for a way to open: say so where it is seen first.
  const stateField = document.querySelector('[data-field="state"]');
  stateField.className = ugv.state === "blocked" ? "blocked" : "";
  badge.title = ugv.error || "";
}

function onRunChanged(runId) {
  const previous = state.runId;
  state.runId = runId;
  if (previous === undefined) {
    // Joining a run under way: draw what it has driven so far. Joining after one ended:
    // draw this UGV's latest run, so the page does not open on an empty workspace.
    if (runId !== null && runId !== undefined) drawSoFar(runId);
    else drawLatestRun();
    return;
  }
  if (runId === null || runId === undefined) return;
  view.resetTrajectories();
  for (const chart of Object.values(charts)) chart.clear();
}

function drawSamples(samples) {
  for (const s of samples) {
    view.addPose({
      pose: s.est_x === null ? null : { x: s.est_x, y: s.est_y },
      true_pose: s.true_x === null ? null : { x: s.true_x, y: s.true_y },
    });
  }
}

function drawSoFar(runId) {
  view.resetTrajectories();
  state.api.get(`/api/runs/${runId}`)
    .then((run) => {
      if (state.runId === runId) drawSamples(run.samples); // still the one shown
    })
    .catch(() => {});
}

async function drawLatestRun() {
  try {
    const id = state.selected;
    // The list comes a page at a time: ask for this UGV's newest run alone.
    const runs = await state.api.get(`/api/runs?ugv_id=${encodeURIComponent(id)}&limit=1`);
    const latest = runs[0];
    // None yet, or a new run began (or another UGV was selected) meanwhile.
    if (!latest || state.runId || state.selected !== id) return;
    const run = await state.api.get(`/api/runs/${latest.run_id}`);
    if (!state.runId && state.selected === id) drawSamples(run.samples);
  } catch {
    // Only a convenience: the live view goes on without it.
  }
}

async function loadPlan(version) {
  state.planVersion = version;
  if (version === null || version === undefined) {
    view.plan = null;
    view.invalidate();
    return;
  }
  const id = state.selected;
  try {
    const plan = await state.api.get(`/api/ugvs/${encodeURIComponent(id)}/plan`);
    if (state.selected === id) view.plan = plan; // not if another was selected meanwhile
  } catch {
    if (state.selected === id) {
      view.plan = null;
      state.planVersion = null; // retry on the next status
    }
  }
  view.invalidate();
}

// -- controls ---------------------------------------------------------------------
$("#workspace").addEventListener("click", async (event) => {
  if (!state.api) return;
  if (!state.selected) {
    say("No UGV is connected to the server yet.", "error");
    return;
  }
  const p = view.worldAt(event.clientX, event.clientY);
  if (!p) return;
  say(`Planning to (${p.x.toFixed(2)}, ${p.y.toFixed(2)}) m…`);
  try {
    const r = await state.api.setGoal(state.selected, p.x, p.y);
    say(`Goal (${p.x.toFixed(2)}, ${p.y.toFixed(2)}) m: ${r.state}, path ${r.path_length_m.toFixed(2)} m (run ${r.run_id}).`);
  } catch (err) {
    say(`Goal refused: ${err.message}`, "error");
    if (err instanceof ApiError && err.status === 401) askToken("The token was refused.");
  }
});

$("#stop").addEventListener("click", async () => {
  if (!state.api || !state.selected) return;
  try {
    await state.api.stop(state.selected);
    say("Stopped: the UGV holds still.");
  } catch (err) {
    say(`Stop failed: ${err.message}`, "error");
  }
});

$("#upload-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const file = $("#upload").files[0];
  if (!file) {
    say("Choose a PNG or JPEG image of the empty workspace first.", "error");
    return;
  }
  say(`Uploading ${file.name}…`);
  try {
    const r = await state.api.upload(file);
    say(`Workspace ${r.width_px}×${r.height_px} px, ${(100 * r.obstacle_fraction).toFixed(1)} % obstacles.`);
  } catch (err) {
    say(`Upload refused: ${err.message}`, "error");
  }
});

for (const box of document.querySelectorAll("[data-layer]")) {
  box.addEventListener("change", () => view.setLayer(box.dataset.layer, box.checked));
  view.setLayer(box.dataset.layer, box.checked);
}

// -- runs -------------------------------------------------------------------------
// A run that has just ended is completed by the server once its last commands are
// acknowledged (up to ~2 s under delay): until then the list polls, a bounded number of
// times, since a run cut off by a killed server never completes.
const RUN_CLOSING_POLL_MS = 500;
const RUN_CLOSING_POLLS = 10;

async function loadRuns(polls = RUN_CLOSING_POLLS) {
  if (!state.api) return;
  let runs;
  try {
    // The newest page (GET /api/runs gives 100 by default; its Link header the next).
    runs = await state.api.get("/api/runs");
  } catch (err) {
    say(`Cannot list runs: ${err.message}`, "error");
    return;
  }
  const body = $("#runs tbody");
  body.replaceChildren(...runs.map(runRow));
  const live = new Set((state.ugvs || []).map((u) => u.run_id).filter((id) => id !== null));
  const closing = runs.some((r) => !r.end_state && !live.has(r.run_id));
  if (closing && polls > 0) setTimeout(() => loadRuns(polls - 1), RUN_CLOSING_POLL_MS);
}

function runRow(run) {
  const m = run.metrics || {};
  const cell = (text) => {
    const td = document.createElement("td");
    td.textContent = text;
    return td;
  };
  const num = (v, d) => (v === null || v === undefined ? "–" : v.toFixed(d));
  const tr = document.createElement("tr");
  tr.dataset.run = String(run.run_id);
  tr.append(
    cell(String(run.run_id)),
    cell(run.ugv_id),
    cell(run.goal_x === null ? "–" : `${run.goal_x.toFixed(2)}, ${run.goal_y.toFixed(2)}`),
    cell(run.end_state || "running"),
    cell(num(m.duration_s, 1)),
    cell(num(m.driven_m, 2)),
    cell(m.err_mean_cm === undefined || m.err_mean_cm === null
      ? "–" : `${m.err_mean_cm.toFixed(2)} / ${m.err_max_cm.toFixed(2)}`),
    cell(num(m.rtt_median_s, 3)),
  );
  const td = document.createElement("td");
  const button = document.createElement("button");
  button.type = "button";
  button.className = "small-button";
  button.textContent = "Replay";
  button.addEventListener("click", () => replay(run.run_id, tr));
  td.append(button);
  tr.append(td);
  return tr;
}

let replayTimer = null;

async function replay(runId, row) {
  endReplay();
  let run;
  try {
    run = await state.api.get(`/api/runs/${runId}`);
  } catch (err) {
    say(`Cannot load run ${runId}: ${err.message}`, "error");
    return;
  }
  if (!run.samples.length) {
    say(`Run ${runId} has no samples to replay.`, "error");
    return;
  }
  row.classList.add("replaying");
  $("#replay-stop").hidden = false;
  say(`Replaying run ${runId} (${run.samples.length} samples) at 4× speed.`);
  const samples = run.samples;
  const t0 = samples[0].t;
  const started = performance.now();
  view.replay = { samples, index: 0 };
  replayTimer = setInterval(() => {
    const t = t0 + (4 * (performance.now() - started)) / 1000;
    let i = view.replay.index;
    while (i + 1 < samples.length && samples[i + 1].t <= t) i += 1;
    view.replay.index = i;
    view.invalidate();
    if (i + 1 >= samples.length) {
      clearInterval(replayTimer);
      replayTimer = null;
    }
  }, 50);
}

function endReplay() {
  if (replayTimer) clearInterval(replayTimer);
  replayTimer = null;
  view.replay = null;
  view.invalidate();
  $("#replay-stop").hidden = true;
  for (const row of document.querySelectorAll("tr.replaying")) row.classList.remove("replaying");
}

$("#runs-refresh").addEventListener("click", loadRuns);
$("#replay-stop").addEventListener("click", endReplay);

// -- go ---------------------------------------------------------------------------
const token = takeToken();
if (token) start(token);
else askToken();
