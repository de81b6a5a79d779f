// The workspace as the controller sees it: the camera frame and toggleable overlays.
//
// World frame (DESIGN.md): meters, origin bottom-left, x right, y up. A workspace of
// W x H pixels of side `res` is drawn at `scale` canvas pixels per image pixel, so
// canvas (cx, cy) = (x / res, H - y / res) * scale.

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

  toCanvas(x, y) {
    const res = this.workspace.resolution_m;
    return [(x / res) * SCALE, (this.workspace.height_px - y / res) * SCALE];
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
    const goal = (this.ugv && this.ugv.goal) || (this.plan && this.plan.goal);
    if (goal) this.drawGoal(goal);
    if (this.ugv && this.ugv.pose) {
      if (this.layers.has("reference") && this.ugv.reference) this.drawReference();
      this.drawUgv(this.ugv.pose);
    }
  }

  drawTrack(points, colour, width) {
    if (!points || points.length < 2) return;
    const { ctx } = this;
    ctx.strokeStyle = colour;
    ctx.lineWidth = width;
    ctx.lineJoin = "round";
    ctx.beginPath();
    points.forEach(([x, y], i) => {
      const [cx, cy] = this.toCanvas(x, y);
      if (i) ctx.lineTo(cx, cy);
      else ctx.moveTo(cx, cy);
    });
    ctx.stroke();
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

  drawGoal(goal) {
    const { ctx } = this;
    const [cx, cy] = this.toCanvas(goal.x, goal.y);
    ctx.strokeStyle = COLOURS.goal;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(cx - 7, cy - 7);
    ctx.lineTo(cx + 7, cy + 7);
    ctx.moveTo(cx + 7, cy - 7);
    ctx.lineTo(cx - 7, cy + 7);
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
    ctx.font = "12px system-ui, sans-serif";
    ctx.fillText(`δL=${ref.steps} (${ref.lookahead_m.toFixed(2)} m)`, rx + 7, ry - 7);
  }

  drawUgv(pose) {
    const { ctx } = this;
    const [cx, cy] = this.toCanvas(pose.x, pose.y);
    const r = (0.1 / this.workspace.resolution_m) * SCALE;
    ctx.strokeStyle = "#ffffff";
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(cx, cy, r, 0, 2 * Math.PI);
    ctx.moveTo(cx, cy);
    ctx.lineTo(cx + r * 1.4 * Math.cos(pose.theta), cy - r * 1.4 * Math.sin(pose.theta));
    ctx.stroke();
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
