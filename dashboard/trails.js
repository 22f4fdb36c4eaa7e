// Trail drawing, shared by the map (main thread, the fallback) and trails_worker.js (the
// background layer drawn off the main thread). Both get the same packed snapshot of the
// store's ring buffers, so the two paths draw the same picture.

/** Colours of a robot's look by presence state: chassis stroke and fill, trail RGB. */
export const STATE_COLORS = {
  online: { stroke: '#3ecf8e', fill: 'rgba(62, 207, 142, 0.16)', trail: '62, 207, 142' },
  stale: { stroke: '#f0b429', fill: 'rgba(240, 180, 41, 0.14)', trail: '240, 180, 41' },
  offline: { stroke: '#5c6773', fill: 'rgba(92, 103, 115, 0.10)', trail: '92, 103, 115' },
};

/** Each trail is drawn in this many runs, older ones fainter. */
export const TRAIL_CHUNKS = 6;
/** Within a run, a point closer than this to the last one drawn is skipped, CSS px. */
const MIN_SEGMENT_PX = 3;
/** Drawing order: the selected robot's trail on top. */
const STATES = ['offline', 'stale', 'online', 'selected'];

/**
 * Copies the robots' trails, oldest point first, into one buffer.
 * @param {Iterable<{trail: Float32Array, trailHead: number, trailLen: number, state: string}>} robots
 * @param {object | null} selected
 * @param {number} cap the ring buffers' capacity, points
 * @returns {{points: Float32Array, runs: {state: string, offset: number, n: number}[]}}
 */
export function packTrails(robots, selected, cap) {
  const picked = [];
  const runs = [];
  let total = 0;
  for (const r of robots) {
    if (r.trailLen < 2) continue;
    const state = r === selected ? 'selected' : STATE_COLORS[r.state] ? r.state : 'offline';
    picked.push(r);
    runs.push({ state, offset: total, n: r.trailLen });
    total += r.trailLen;
  }
  const points = new Float32Array(total * 2);
  picked.forEach((r, k) => {
    const { offset, n } = runs[k];
    const start = (r.trailHead - n + cap) % cap;
    const firstPart = Math.min(n, cap - start);
    points.set(r.trail.subarray(start * 2, (start + firstPart) * 2), offset * 2);
    if (firstPart < n) points.set(r.trail.subarray(0, (n - firstPart) * 2), (offset + firstPart) * 2);
  });
  return { points, runs };
}

/**
 * Strokes packed trails with the view's transform (`ctx` already scaled by the device
 * pixel ratio): per state, one path per age chunk, so overlapping trails never double up.
 * @param {CanvasRenderingContext2D | OffscreenCanvasRenderingContext2D} ctx
 * @param {{ox: number, oy: number, scale: number}} view
 * @param {{points: Float32Array, runs: {state: string, offset: number, n: number}[]}} packed
 */
export function strokeTrails(ctx, view, packed) {
  const { ox, oy, scale } = view;
  const { points, runs } = packed;
  const minSq = MIN_SEGMENT_PX * MIN_SEGMENT_PX;
  ctx.lineWidth = 1.5;
  ctx.lineJoin = 'bevel';
  ctx.lineCap = 'butt';
  for (const state of STATES) {
    const chunks = [];
    for (let k = 0; k < TRAIL_CHUNKS; k++) chunks.push(new Path2D());
    let any = false;
    for (const run of runs) {
      if (run.state !== state) continue;
      any = true;
      for (let k = 0; k < TRAIL_CHUNKS; k++) {
        const a = Math.floor((k * (run.n - 1)) / TRAIL_CHUNKS);
        const b = Math.floor(((k + 1) * (run.n - 1)) / TRAIL_CHUNKS);
        if (b <= a) continue;
        const path = chunks[k];
        let lx = 0;
        let ly = 0;
        for (let i = a; i <= b; i++) {
          const j = (run.offset + i) * 2;
          const sx = ox + points[j] * scale;
          const sy = oy - points[j + 1] * scale;
          if (i === a) {
            path.moveTo(sx, sy);
          } else if (i === b || (sx - lx) * (sx - lx) + (sy - ly) * (sy - ly) >= minSq) {
            path.lineTo(sx, sy);
          } else {
            continue;
          }
          lx = sx;
          ly = sy;
        }
      }
    }
    if (!any) continue;
    const rgb = state === 'selected' ? '88, 166, 255' : STATE_COLORS[state].trail;
    const boost = state === 'selected' ? 1.5 : 1;
    for (let k = 0; k < TRAIL_CHUNKS; k++) {
      const alpha = Math.min(1, (0.04 + (0.5 * (k + 1)) / TRAIL_CHUNKS) * boost);
      ctx.strokeStyle = `rgba(${rgb}, ${alpha.toFixed(3)})`;
      ctx.stroke(chunks[k]);
    }
  }
}
