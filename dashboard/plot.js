// The live plot of the selected robot: three stacked strips over the last 30 s, read from
// the robot's ring buffers (see store.js).

import { HISTORY_CAP, HISTORY_WINDOW_MS } from './store.js';

const FONT = '"Inter", "Segoe UI", system-ui, -apple-system, sans-serif';
const MONO = '"JetBrains Mono", "SFMono-Regular", ui-monospace, Menlo, Consolas, monospace';

const SERIES = [
  {
    key: 'histSpeed', label: 'speed', unit: 'm/s', color: '#3ecf8e', scale: 1, digits: 2,
    range: (lo, hi) => [0, niceCeil(Math.max(0.25, hi * 1.1), [0.25, 0.5, 0.75, 1, 1.5, 2, 3, 5])],
  },
  {
    key: 'histHeadingErr', label: 'heading error to goal', unit: '°', color: '#c084fc', scale: 180 / Math.PI, digits: 1,
    range: (lo, hi) => {
      const m = Math.min(180, niceCeil(Math.max(Math.abs(lo), Math.abs(hi)) * 1.1, [5, 10, 20, 45, 90, 180]));
      return [-m, m];
    },
    empty: 'no active goal',
  },
  {
    key: 'histOdomErr', label: 'odometry error vs truth', unit: 'cm', color: '#7dd3fc', scale: 100, digits: 1,
    range: (lo, hi) => [0, niceCeil(hi * 1.15, [1, 2, 5, 10, 20, 50, 100, 200, 500])],
    empty: 'no ground truth (not simulated)',
  },
];

export class LivePlot {
  constructor(canvas, store) {
    this.canvas = canvas;
    this.ctx = canvas.getContext('2d');
    this.store = store;
    this.w = 0;
    this.h = 0;
    this.dpr = 1;
    this.resize();
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
  }

  resize() {
    const rect = this.canvas.getBoundingClientRect();
    const w = Math.max(1, Math.floor(rect.width));
    const h = Math.max(1, Math.floor(rect.height));
    const dpr = window.devicePixelRatio || 1;
    if (w === this.w && h === this.h && dpr === this.dpr) return;
    this.w = w;
    this.h = h;
    this.dpr = dpr;
    this.canvas.width = Math.round(w * dpr);
    this.canvas.height = Math.round(h * dpr);
  }

  draw(now) {
    const { ctx, w, h, dpr } = this;
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const robot = this.store.selected();
    if (!robot) {
      ctx.fillStyle = '#6b7785';
      ctx.font = `13px ${FONT}`;
      ctx.textAlign = 'center';
      ctx.textBaseline = 'middle';
      ctx.fillText('Select a robot to plot its speed, heading error and odometry error.', w / 2, h / 2);
      return;
    }
    const left = 44;
    const right = 10;
    const top = 4;
    const bottom = 18;
    const gap = 8;
    const stripH = (h - top - bottom - gap * (SERIES.length - 1)) / SERIES.length;
    const plotW = w - left - right;
    const t0 = now - HISTORY_WINDOW_MS;
    const xOf = (t) => left + ((t - t0) / HISTORY_WINDOW_MS) * plotW;

    const n = robot.histLen;
    const start = (robot.histHead - n + HISTORY_CAP) % HISTORY_CAP;

    SERIES.forEach((s, k) => {
      const y0 = top + k * (stripH + gap);
      const buf = robot[s.key];
      // Range over the visible window.
      let lo = Infinity;
      let hi = -Infinity;
      let latest = NaN;
      for (let i = 0; i < n; i++) {
        const j = (start + i) % HISTORY_CAP;
        if (robot.histT[j] < t0) continue;
        const v = buf[j] * s.scale;
        if (!Number.isFinite(v)) continue;
        if (v < lo) lo = v;
        if (v > hi) hi = v;
      }
      if (n > 0) latest = buf[(robot.histHead - 1 + HISTORY_CAP) % HISTORY_CAP] * s.scale;
      const has = lo <= hi;
      const [ymin, ymax] = has ? s.range(lo, hi) : s.range(0, 0);
      const yOf = (v) => y0 + stripH - ((v - ymin) / (ymax - ymin)) * stripH;

      // Frame and grid.
      ctx.fillStyle = 'rgba(255, 255, 255, 0.025)';
      ctx.fillRect(left, y0, plotW, stripH);
      ctx.strokeStyle = 'rgba(140, 160, 185, 0.12)';
      ctx.lineWidth = 1;
      ctx.beginPath();
      for (let sec = 0; sec <= 30; sec += 5) {
        const x = Math.round(left + (sec / 30) * plotW) + 0.5;
        ctx.moveTo(x, y0);
        ctx.lineTo(x, y0 + stripH);
      }
      if (ymin < 0 && ymax > 0) {
        const yz = Math.round(yOf(0)) + 0.5;
        ctx.moveTo(left, yz);
        ctx.lineTo(left + plotW, yz);
      }
      ctx.stroke();

      // Y labels.
      ctx.fillStyle = '#7d8895';
      ctx.font = `10px ${MONO}`;
      ctx.textAlign = 'right';
      ctx.textBaseline = 'top';
      ctx.fillText(fmtAxis(ymax), left - 5, y0);
      ctx.textBaseline = 'bottom';
      ctx.fillText(fmtAxis(ymin), left - 5, y0 + stripH);

      // Title and current value.
      ctx.textAlign = 'left';
      ctx.textBaseline = 'top';
      ctx.font = `600 11px ${FONT}`;
      ctx.fillStyle = s.color;
      ctx.fillText(s.label, left + 6, y0 + 4);
      if (Number.isFinite(latest)) {
        ctx.textAlign = 'right';
        ctx.font = `600 11px ${MONO}`;
        ctx.fillText(`${latest.toFixed(s.digits)} ${s.unit}`, left + plotW - 6, y0 + 4);
      } else if (s.empty) {
        ctx.textAlign = 'right';
        ctx.font = `11px ${FONT}`;
        ctx.fillStyle = '#6b7785';
        ctx.fillText(s.empty, left + plotW - 6, y0 + 4);
      }

      // The line, broken at gaps (NaN) and at pauses in the data.
      if (!has) return;
      ctx.save();
      ctx.beginPath();
      ctx.rect(left, y0, plotW, stripH);
      ctx.clip();
      ctx.beginPath();
      let pen = false;
      let lastT = 0;
      for (let i = 0; i < n; i++) {
        const j = (start + i) % HISTORY_CAP;
        const t = robot.histT[j];
        if (t < t0 - 1000) continue;
        const v = buf[j] * s.scale;
        if (!Number.isFinite(v)) {
          pen = false;
          continue;
        }
        const x = xOf(t);
        const y = yOf(v);
        if (!pen || t - lastT > 1000) ctx.moveTo(x, y);
        else ctx.lineTo(x, y);
        pen = true;
        lastT = t;
      }
      ctx.strokeStyle = s.color;
      ctx.lineWidth = 1.5;
      ctx.lineJoin = 'round';
      ctx.stroke();
      ctx.restore();
    });

    // Time axis.
    ctx.fillStyle = '#7d8895';
    ctx.font = `10px ${MONO}`;
    ctx.textBaseline = 'top';
    for (let sec = 0; sec <= 30; sec += 10) {
      const x = left + (sec / 30) * plotW;
      ctx.textAlign = sec === 0 ? 'left' : sec === 30 ? 'right' : 'center';
      ctx.fillText(sec === 30 ? 'now' : `−${30 - sec} s`, x, h - bottom + 4);
    }
  }
}

/** The first step ≥ v (the last one if v is beyond them all). */
function niceCeil(v, steps) {
  for (const s of steps) if (v <= s) return s;
  return steps[steps.length - 1] < v ? Math.ceil(v) : steps[steps.length - 1];
}

function fmtAxis(v) {
  if (Math.abs(v) >= 10) return v.toFixed(0);
  if (Math.abs(v) >= 1) return v.toFixed(1);
  return v.toFixed(2);
}
