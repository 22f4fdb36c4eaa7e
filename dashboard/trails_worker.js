// The map's background layer, drawn off the main thread: the static picture (grid, field,
// axes, scale bar; an ImageBitmap from the map) and the fading trails. The map owns the
// data and posts a snapshot at most every 100 ms, and only when this worker said `drawn`,
// so stroking thousands of trail segments never costs the page a frame.
//
// Messages in: {type: 'init', canvas: OffscreenCanvas}
//              {type: 'draw', width, height, dpr, view: {ox, oy, scale}, trails, background}
//   (`background` is an ImageBitmap when the static picture changed, else null; `trails`
//   is packTrails()'s snapshot, or null with the trails layer off.)
// Messages out: {type: 'drawn'} after each draw.

import { strokeTrails } from './trails.js';

let canvas = null;
let ctx = null;
let background = null;

self.onmessage = (ev) => {
  const msg = ev.data;
  if (msg.type === 'init') {
    canvas = msg.canvas;
    ctx = canvas.getContext('2d');
    return;
  }
  if (msg.type !== 'draw' || !ctx) return;
  if (msg.background) {
    if (background) background.close();
    background = msg.background;
  }
  if (canvas.width !== msg.width || canvas.height !== msg.height) {
    canvas.width = msg.width;
    canvas.height = msg.height;
  }
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (background) ctx.drawImage(background, 0, 0);
  ctx.setTransform(msg.dpr, 0, 0, msg.dpr, 0, 0);
  if (msg.trails) strokeTrails(ctx, msg.view, msg.trails);
  self.postMessage({ type: 'drawn' });
};
