// The workspace as the controller sees it: the camera frame and toggleable overlays.
//
// World frame (DESIGN.md): meters, origin bottom-left, x right, y up. A workspace of
// W x H pixels of side `res` is drawn at `scale` canvas pixels per image pixel, so
// canvas (cx, cy) = (x / res, H - y / res) * scale.
//
// A fleet: every UGV is drawn in its own colour (UGV_PALETTE, by its place in the ids
// in priority order): pose and heading, goal, ideal path (dashed), recent trail, yield
// point and a "id · state" label. The selected UGV is drawn thicker, with the overlays
// of one UGV (field arrows, white ideal path, red/green trajectories, look-ahead).

const COLOURS = {
  path: "#ffffff",
  estimate: "#ff3b3b",
  truth: "#3cff8f",
  reference: "#ffd23c",
  arrows: "rgba(80, 170, 255, 0.85)",
  goal: "#ffd23c",
  replay: "#d08cff",
  mover: "#ff8c1a",
};
const SCALE = 2;
// One colour per UGV, none of them one of COLOURS (nor the obstacle reds and oranges).
export const UGV_PALETTE = ["#00e5ff", "#ff4fd8", "#8f7dff", "#b6ff2e", "#2e8bff", "#e8c39e"];
const TRAIL_POINTS = 1500; // per UGV, a point every 5 mm: the last ~7 m driven
const LABEL_PX = 12; // labels' size on the screen, about (the canvas is shown scaled)

/** The colour of the UGV at `index` in the ids in priority order. */
export function ugvColour(index) {
  return UGV_PALETTE[((index % UGV_PALETTE.length) + UGV_PALETTE.length) % UGV_PALETTE.length];
}

export class WorkspaceView {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.layers = new Set(["frame", "path", "estimate", "truth", "reference"]);
    this.workspace = null; // {width_px, height_px, resolution_m, version}
    this.frame = null; // ImageBitmap
    this.overlays = {}; // layer -> HTMLImageElement showing a blob: URL
    this.fetchImage = null; // path -> Promise<Blob>, with the token (set by the app)
    this.overlayKey = null; // the workspace the overlays show
    this.overlayLoading = null; // the workspace whose overlays are being fetched
    this.overlayRetryAt = 0;
    this.plan = null; // {path, arrows, goal}
    this.ugv = null; // status of the selected UGV
    this.fleet = []; // [{status, colour}] of every UGV, in priority order
    this.selectedId = null;
    this.trails = new Map(); // UGV id -> [[x, y]] of its recent poses (from telemetry)
    this.trailRuns = new Map(); // UGV id -> the run its trail belongs to
    this.paths = new Map(); // UGV id -> [[x, y]] ideal path of a UGV that is not selected
    this.estimate = [];
    this.truth = [];
    this.replay = null; // {samples, index}
    this.live = null; // HTMLImageElement of the selected UGV's live.png (blob: URL)
    this.liveSeq = 0;
    this.dirty = true;
    const loop = () => {
      if (this.dirty) this.draw();
      requestAnimationFrame(loop);
    };
    requestAnimationFrame(loop);
  }

  setWorkspace(ws) {
    this.workspace = ws;
    const w = ws.width_px * SCALE;
    const h = ws.height_px * SCALE;
    if (this.canvas.width !== w || this.canvas.height !== h) {
      this.canvas.width = w;
      this.canvas.height = h;
    }
    const key = `${ws.version}-${ws.uploaded}-${ws.width_px}`;
    const due = performance.now() >= this.overlayRetryAt;
    if (ws.has_map && this.fetchImage && due && key !== this.overlayKey
      && key !== this.overlayLoading) {
      this.loadOverlays(key);
    }
    this.dirty = true;
  }

  /** Fetch the edge and obstacle overlays of workspace `key` (status messages come at
   * 10 Hz: a failed fetch waits a little before the next status tries again). */
  async loadOverlays(key) {
    this.overlayLoading = key;
    const layers = ["edges", "obstacles"];
    let blobs;
    try {
      blobs = await Promise.all(
        layers.map((layer) => this.fetchImage(`/api/workspace/overlay/${layer}.png?v=${key}`)),
      );
    } catch {
      this.overlayRetryAt = performance.now() + 2000;
      return;
    } finally {
      if (this.overlayLoading === key) this.overlayLoading = null;
    }
    const latest = this.workspace;
    if (latest && `${latest.version}-${latest.uploaded}-${latest.width_px}` !== key) return;
    layers.forEach((layer, i) => {
      const img = new Image();
      img.onload = () => this.invalidate();
      img.src = URL.createObjectURL(blobs[i]);
      const old = this.overlays[layer];
      if (old) URL.revokeObjectURL(old.src); // no longer drawn: free the image data
      this.overlays[layer] = img;
    });
    this.overlayKey = key;
    this.canvas.dataset.overlays = key; // for the browser tests: which workspace is shown
  }

  setLayer(layer, on) {
    if (on) this.layers.add(layer);
    else this.layers.delete(layer);
    this.dirty = true;
  }

  invalidate() {
    this.dirty = true;
  }

  /** Show the live-obstacle overlay from `blob` (null: clear it). The newest call wins,
   * even over an earlier image that is still loading. */
  setLive(blob) {
    const seq = ++this.liveSeq;
    const drop = () => {
      if (this.live) URL.revokeObjectURL(this.live.src); // no longer drawn: free it
      this.live = null;
    };
    if (blob) {
      const img = new Image();
      img.onload = () => {
        if (seq !== this.liveSeq) {
          URL.revokeObjectURL(img.src);
          return;
        }
        drop();
        this.live = img;
        this.invalidate();
      };
      img.src = URL.createObjectURL(blob);
    } else {
      drop();
      this.invalidate();
    }
    // For the browser tests: whether a live overlay is shown.
    this.canvas.dataset.live = blob ? "shown" : "none";
  }

  /** World (x, y) in meters of a click at client coordinates. */
  worldAt(clientX, clientY) {
    if (!this.workspace) return null;
    const rect = this.canvas.getBoundingClientRect();
    const cx = ((clientX - rect.left) / rect.width) * this.canvas.width;
    const cy = ((clientY - rect.top) / rect.height) * this.canvas.height;
    const res = this.workspace.resolution_m;
    return { x: (cx / SCALE) * res, y: (this.workspace.height_px - cy / SCALE) * res };
  }

  /** A font of about `px` screen pixels, whatever the canvas is scaled to. */
  font(px, weight = "") {
    const shown = this.canvas.clientWidth || this.canvas.width;
    const size = Math.round(Math.min(2 * px, Math.max(px, (px * this.canvas.width) / shown)));
    return `${weight} ${size}px system-ui, sans-serif`.trim();
  }

  toCanvas(x, y) {
    const res = this.workspace.resolution_m;
    return [(x / res) * SCALE, (this.workspace.height_px - y / res) * SCALE];
  }

  /** The newest status of every UGV (`ugvs` in priority order) and which is selected:
   * keeps each one's trail, a trail starting again with each new run. */
  setFleet(ugvs, selectedId) {
    this.selectedId = selectedId;
    this.fleet = ugvs.map((status, i) => ({ status, colour: ugvColour(i) }));
    const ids = new Set(ugvs.map((u) => u.id));
    for (const map of [this.trails, this.trailRuns, this.paths]) {
      for (const id of [...map.keys()]) if (!ids.has(id)) map.delete(id);
    }
    for (const u of ugvs) {
      let trail = this.trails.get(u.id);
      const run = u.run_id ?? null;
      if (!trail || (run !== null && run !== this.trailRuns.get(u.id))) {
        trail = [];
        this.trails.set(u.id, trail);
        this.trailRuns.set(u.id, run);
      }
      if (!u.pose) continue;
      const prev = trail[trail.length - 1];
      if (!prev || Math.hypot(prev[0] - u.pose.x, prev[1] - u.pose.y) > 0.005) {
        trail.push([u.pose.x, u.pose.y]);
        if (trail.length > TRAIL_POINTS) trail.splice(0, trail.length - TRAIL_POINTS);
      }
    }
    // For people with devtools and for the browser tests: which UGVs are drawn, where.
    const shown = ugvs.filter((u) => u.pose);
    this.canvas.dataset.ugvs = String(shown.length);
    this.canvas.dataset.selected = selectedId || "";
    this.canvas.dataset.yieldPoints = String(
      ugvs.filter((u) => u.live && u.live.yield_point).length,
    );
    this.dirty = true;
  }

  /** The ideal path of a UGV that is not the selected one (null: it has none). */
  setPath(id, path) {
    if (path && path.length) this.paths.set(id, path);
    else this.paths.delete(id);
    this.canvas.dataset.paths = String(this.paths.size);
    this.dirty = true;
  }

  colourOf(id) {
    const entry = this.fleet.find((f) => f.status.id === id);
    return entry ? entry.colour : null;
  }

  resetTrajectories() {
    this.estimate = [];
    this.truth = [];
    this.canvas.dataset.estimatePoints = "0";
    this.canvas.dataset.truthPoints = "0";
    this.dirty = true;
  }

  addPose(status) {
    const last = (track) => track[track.length - 1];
    const add = (track, p) => {
      const prev = last(track);
      // A new point every 5 mm keeps long runs cheap to draw.
      if (!prev || Math.hypot(prev[0] - p.x, prev[1] - p.y) > 0.005) track.push([p.x, p.y]);
    };
    if (status.pose) add(this.estimate, status.pose);
    if (status.true_pose) add(this.truth, status.true_pose);
    // For people with devtools and for the browser tests: how much has been drawn.
    this.canvas.dataset.estimatePoints = String(this.estimate.length);
    this.canvas.dataset.truthPoints = String(this.truth.length);
    this.dirty = true;
  }

  draw() {
    this.dirty = false;
    const { ctx, canvas } = this;
    ctx.fillStyle = "#000";
    ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (!this.workspace) return;
    if (this.layers.has("frame") && this.frame) {
      ctx.drawImage(this.frame, 0, 0, canvas.width, canvas.height);
    }
    ctx.imageSmoothingEnabled = false;
    for (const layer of ["obstacles", "edges"]) {
      const img = this.overlays[layer];
      if (this.layers.has(layer) && img && img.complete && img.naturalWidth) {
        ctx.drawImage(img, 0, 0, canvas.width, canvas.height);
      }
    }
    const live = this.live;
    if (this.layers.has("live") && live && live.complete && live.naturalWidth) {
      ctx.drawImage(live, 0, 0, canvas.width, canvas.height);
    }
    ctx.imageSmoothingEnabled = true;
    if (this.layers.has("live") && this.ugv && this.ugv.live) this.drawMovers(this.ugv.live.movers);
    if (this.plan && this.layers.has("arrows")) this.drawArrows();
    if (this.plan && this.layers.has("path")) this.drawTrack(this.plan.path, COLOURS.path, 2);
    if (this.layers.has("truth")) this.drawTrack(this.truth, COLOURS.truth, 2);
    if (this.layers.has("estimate")) this.drawTrack(this.estimate, COLOURS.estimate, 2);
    if (this.replay) this.drawReplay();
    const selected = this.fleet.find((f) => f.status.id === this.selectedId);
    const others = this.fleet.filter((f) => f !== selected);
    // The others' paths and trails under every UGV's marks; the selected one's on top.
    for (const { status, colour } of others) {
      if (this.layers.has("path")) this.drawTrack(this.paths.get(status.id), colour, 1.5, [6, 4]);
      if (this.layers.has("estimate")) this.drawTrack(this.trails.get(status.id), colour, 1.5);
    }
    const selectedColour = selected ? selected.colour : COLOURS.goal;
    const goal = (this.ugv && this.ugv.goal) || (this.plan && this.plan.goal);
    if (goal) this.drawGoal(goal, selectedColour, true);
    for (const { status, colour } of others) {
      if (status.goal) this.drawGoal(status.goal, colour, false);
    }
    if (this.ugv && this.ugv.pose && this.layers.has("reference") && this.ugv.reference) {
      this.drawReference();
    }
    for (const { status, colour } of others) {
      if (status.pose) this.drawUgv(status.pose, colour, false, status);
    }
    if (this.ugv && this.ugv.pose) this.drawUgv(this.ugv.pose, selectedColour, true, this.ugv);
    // Over the bodies: a UGV waits at its yield point, and that must still show.
    for (const f of this.fleet) this.drawYieldPoint(f.status, f.colour, f === selected);
  }

  drawTrack(points, colour, width, dash = []) {
    if (!points || points.length < 2) return;
    const { ctx } = this;
    ctx.strokeStyle = colour;
    ctx.lineWidth = width;
    ctx.lineJoin = "round";
    ctx.setLineDash(dash);
    ctx.beginPath();
    points.forEach(([x, y], i) => {
      const [cx, cy] = this.toCanvas(x, y);
      if (i) ctx.lineTo(cx, cy);
      else ctx.moveTo(cx, cy);
    });
    ctx.stroke();
    ctx.setLineDash([]);
  }

  drawArrows() {
    const { ctx } = this;
    const len = 9;
    ctx.strokeStyle = COLOURS.arrows;
    ctx.lineWidth = 1.2;
    ctx.beginPath();
    for (const [x, y, dx, dy] of this.plan.arrows) {
      const [cx, cy] = this.toCanvas(x, y);
      arrow(ctx, cx, cy, cx + dx * len, cy - dy * len, 3.5);
    }
    ctx.stroke();
  }

  /** Each tracked mover: a circle of its radius and an arrow of where its velocity takes
   * it in one second. */
  drawMovers(movers) {
    if (!movers || !movers.length) return;
    const { ctx } = this;
    const px = SCALE / this.workspace.resolution_m; // canvas pixels per meter
    ctx.strokeStyle = COLOURS.mover;
    ctx.lineWidth = 2;
    for (const m of movers) {
      const [cx, cy] = this.toCanvas(m.x, m.y);
      ctx.beginPath();
      ctx.arc(cx, cy, Math.max(3, m.radius_m * px), 0, 2 * Math.PI);
      ctx.stroke();
      const ex = cx + m.vx * px;
      const ey = cy - m.vy * px;
      if (Math.hypot(ex - cx, ey - cy) < 3) continue; // still: no arrow
      ctx.beginPath();
      arrow(ctx, cx, cy, ex, ey, 7);
      ctx.stroke();
    }
  }

  /** A cross at the goal, in the UGV's colour (the selected one's larger, ringed). */
  drawGoal(goal, colour = COLOURS.goal, emphasised = true) {
    const { ctx } = this;
    const [cx, cy] = this.toCanvas(goal.x, goal.y);
    const h = emphasised ? 8 : 6;
    ctx.strokeStyle = colour;
    ctx.lineWidth = emphasised ? 3 : 2;
    ctx.beginPath();
    ctx.moveTo(cx - h, cy - h);
    ctx.lineTo(cx + h, cy + h);
    ctx.moveTo(cx + h, cy - h);
    ctx.lineTo(cx - h, cy + h);
    if (emphasised) {
      ctx.moveTo(cx + h + 3, cy);
      ctx.arc(cx, cy, h + 3, 0, 2 * Math.PI);
    }
    ctx.stroke();
  }

  /** Where a yielding UGV gets out of the way: a hollow circle in its colour, and a
   * dashed line to it while it is still on its way there. */
  drawYieldPoint(status, colour, emphasised) {
    const yp = status.live && status.live.yield_point;
    if (!yp) return;
    const { ctx } = this;
    const [cx, cy] = this.toCanvas(yp[0], yp[1]);
    if (status.pose) {
      const [px, py] = this.toCanvas(status.pose.x, status.pose.y);
      if (Math.hypot(px - cx, py - cy) > 8) {
        ctx.strokeStyle = colour;
        ctx.lineWidth = 1.2;
        ctx.setLineDash([3, 3]);
        ctx.beginPath();
        ctx.moveTo(px, py);
        ctx.lineTo(cx, cy);
        ctx.stroke();
        ctx.setLineDash([]);
      }
    }
    ctx.strokeStyle = colour;
    ctx.lineWidth = emphasised ? 3 : 2;
    ctx.beginPath();
    ctx.arc(cx, cy, emphasised ? 8 : 6, 0, 2 * Math.PI);
    ctx.stroke();
  }

  drawReference() {
    const { ctx } = this;
    const ref = this.ugv.reference;
    const [px, py] = this.toCanvas(this.ugv.pose.x, this.ugv.pose.y);
    const [rx, ry] = this.toCanvas(ref.x, ref.y);
    ctx.strokeStyle = COLOURS.reference;
    ctx.setLineDash([4, 3]);
    ctx.lineWidth = 1.5;
    ctx.beginPath();
    ctx.moveTo(px, py);
    ctx.lineTo(rx, ry);
    ctx.stroke();
    ctx.setLineDash([]);
    ctx.fillStyle = COLOURS.reference;
    ctx.beginPath();
    ctx.arc(rx, ry, 4, 0, 2 * Math.PI);
    ctx.fill();
    ctx.font = this.font(LABEL_PX);
    ctx.fillText(`δL=${ref.steps} (${ref.lookahead_m.toFixed(2)} m)`, rx + 7, ry - 7);
  }

  /** The UGV: a ring of its size, a heading arrow and a dot at its centre in `colour`
   * (the selected one thicker, over a dark halo), and, given its status, a label. */
  drawUgv(pose, colour = "#ffffff", emphasised = true, status = null) {
    const { ctx } = this;
    const [cx, cy] = this.toCanvas(pose.x, pose.y);
    const r = (0.1 / this.workspace.resolution_m) * SCALE;
    const hx = cx + r * 1.4 * Math.cos(pose.theta);
    const hy = cy - r * 1.4 * Math.sin(pose.theta);
    const body = () => {
      ctx.beginPath();
      ctx.arc(cx, cy, r, 0, 2 * Math.PI);
      ctx.moveTo(cx, cy);
      arrow(ctx, cx, cy, hx, hy, emphasised ? 9 : 7);
      ctx.stroke();
    };
    ctx.lineJoin = "round";
    ctx.lineCap = "round";
    if (emphasised) {
      ctx.strokeStyle = "rgba(0, 0, 0, 0.7)";
      ctx.lineWidth = 6;
      body();
    }
    ctx.strokeStyle = colour;
    ctx.lineWidth = emphasised ? 3.5 : 2;
    body();
    ctx.lineCap = "butt";
    ctx.fillStyle = colour;
    ctx.beginPath();
    ctx.arc(cx, cy, emphasised ? 5 : 4, 0, 2 * Math.PI);
    ctx.fill();
    if (status) this.drawLabel(`${status.id} · ${status.state}`, cx, cy, r, colour, emphasised);
  }

  /** `text` beside a UGV of radius `r` at canvas (cx, cy), kept inside the canvas. */
  drawLabel(text, cx, cy, r, colour, emphasised) {
    const { ctx, canvas } = this;
    ctx.font = this.font(LABEL_PX, emphasised ? "bold" : "");
    const w = ctx.measureText(text).width;
    const h = parseInt(ctx.font.match(/(\d+)px/)[1], 10);
    let x = cx + r * 0.8;
    let y = cy - r * 0.8 - 4;
    if (x + w > canvas.width - 2) x = cx - r * 0.8 - w;
    if (y < h + 2) y = cy + r * 0.8 + h;
    ctx.lineJoin = "round";
    ctx.strokeStyle = "rgba(0, 0, 0, 0.75)";
    ctx.lineWidth = 3;
    ctx.strokeText(text, x, y);
    ctx.fillStyle = colour;
    ctx.fillText(text, x, y);
  }

  drawReplay() {
    const { samples, index } = this.replay;
    const upto = samples.slice(0, index + 1);
    const est = upto.filter((s) => s.est_x !== null).map((s) => [s.est_x, s.est_y]);
    const tru = upto.filter((s) => s.true_x !== null).map((s) => [s.true_x, s.true_y]);
    this.drawTrack(tru, COLOURS.truth, 2);
    this.drawTrack(est, COLOURS.replay, 2.5);
    const s = samples[index];
    if (s && s.est_x !== null) {
      this.drawUgv({ x: s.est_x, y: s.est_y, theta: s.est_theta || 0 });
    }
  }
}

/** Add an arrow from (x0, y0) to (x1, y1) to the current path: the shaft, and a head of
 * two strokes ``head`` canvas pixels back from the tip. */
function arrow(ctx, x0, y0, x1, y1, head) {
  ctx.moveTo(x0, y0);
  ctx.lineTo(x1, y1);
  const a = Math.atan2(y1 - y0, x1 - x0);
  for (const s of [-1, 1]) {
    ctx.moveTo(x1, y1);
    ctx.lineTo(x1 - head * Math.cos(a + s * 0.5), y1 - head * Math.sin(a + s * 0.5));
  }
}
