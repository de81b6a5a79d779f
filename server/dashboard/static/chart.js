// A rolling line chart on a canvas: the last `windowS` seconds of a few series.
// Small enough to keep here rather than vendor a charting library.

export class RollingChart {
  constructor(canvas, { title, unit, series, windowS = 60, min = 0 }) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.title = title;
    this.unit = unit;
    this.series = series; // [{ label, color }]
    this.windowS = windowS;
    this.min = min;
    this.points = series.map(() => []); // per series: [t, value]
  }

  push(t, values) {
    values.forEach((v, i) => {
      if (v === null || v === undefined || !Number.isFinite(v)) return;
      this.points[i].push([t, v]);
    });
    const oldest = t - this.windowS;
    for (const pts of this.points) {
      while (pts.length && pts[0][0] < oldest) pts.shift();
    }
  }

  clear() {
    this.points = this.series.map(() => []);
  }

  draw(now) {
    const { ctx, canvas } = this;
    const w = canvas.width;
    const h = canvas.height;
    const left = 38;
    const top = 16;
    const bottom = h - 14;
    ctx.clearRect(0, 0, w, h);
    let max = this.min;
    for (const pts of this.points) for (const [, v] of pts) max = Math.max(max, v);
    max = niceCeil(max);
    ctx.font = "11px system-ui, sans-serif";
    ctx.fillStyle = "#98a2ae";
    ctx.fillText(`${this.title} (${this.unit})`, left, 11);
    ctx.strokeStyle = "#323944";
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (const frac of [0, 0.5, 1]) {
      const y = bottom - frac * (bottom - top);
      ctx.moveTo(left, y);
      ctx.lineTo(w, y);
      ctx.fillText(formatTick(frac * max), 2, y + 4);
    }
    ctx.stroke();
    ctx.fillText(`-${this.windowS}s`, left, h - 2);
    ctx.fillText("now", w - 22, h - 2);
    const x = (t) => left + ((t - (now - this.windowS)) / this.windowS) * (w - left);
    const y = (v) => bottom - (v / max) * (bottom - top);
    this.points.forEach((pts, i) => {
      if (!pts.length) return;
      ctx.strokeStyle = this.series[i].color;
      ctx.lineWidth = 1.5;
      ctx.beginPath();
      pts.forEach(([t, v], k) => (k ? ctx.lineTo(x(t), y(v)) : ctx.moveTo(x(t), y(v))));
      ctx.stroke();
    });
    let lx = w - 8;
    ctx.textAlign = "right";
    for (let i = this.series.length - 1; i >= 0; i--) {
      ctx.fillStyle = this.series[i].color;
      ctx.fillText(this.series[i].label, lx, 11);
      lx -= ctx.measureText(this.series[i].label).width + 10;
    }
    ctx.textAlign = "left";
  }
}

function niceCeil(v) {
  if (!(v > 0)) return 1;
  const p = 10 ** Math.floor(Math.log10(v));
  for (const m of [1, 2, 2.5, 5, 10]) if (v <= m * p) return m * p;
  return 10 * p;
}

function formatTick(v) {
  if (v === 0) return "0";
  if (v >= 10) return v.toFixed(0);
  if (v >= 1) return v.toFixed(1);
  return String(Number(v.toPrecision(2)));
}
