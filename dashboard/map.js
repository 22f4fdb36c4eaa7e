// The field map in metres (floor frame F, +X right, +Y up), drawn from the store by the
// animation loop on two stacked canvases:
//   - background (`canvas.map-bg`): grid, field, the site (its occupancy grid as one
//     pre-rendered image, its speed zones, keepout zones and obstacles, one path and one
//     fill per kind, culled to the view), axes (cached offscreen, rebuilt when the view or
//     the site changes) and the fading trails, redrawn at most every TRAIL_REDRAW_MS,
//     by trails_worker.js where the browser can transfer a canvas (so the main thread only
//     copies the trail ring buffers), else here;
//   - foreground (`#map`, transparent, takes the input): goals (along their planned route
//     where they have one) and their target footprints, ground-truth ghosts, robots, the held-back rings, labels, contact flashes and the goal
//     being placed, redrawn whenever the store changed (and, while a contact flashes, at
//     most every FLASH_FRAME_MS).
// Every robot is drawn to scale as its footprint, the circle collision avoidance keeps
// clear, with the chassis, the wheels and the heading marker inside. Robots and ghosts are
// blitted from pre-rendered sprites, one per look, size and heading step, so a frame with
// 100 robots is ~200 plain image copies instead of ~1000 anti-aliased path fills (this
// matters on software-rendered canvases). The rings (held back, target footprints) are
// one path and one stroke per kind, whatever the number of robots.
// The scale bar is an element (`#map-scale`, beside the legend in the map's bottom row),
// sized here. Robot labels go through a collision pass each frame (drawLabels): a label is
// drawn only where its box overlaps no label drawn before it, no other robot, neither the
// legend nor the scale bar, and no tick label or origin mark of the axes; the selected
// robot's (then the hovered one's) come first and look for a free spot nearby, so they are
// always drawn. `labelLayout()` returns what the last frame drew, for the browser test.

import {
  FLASH_CAP, FLASH_MS, goalIsActive, insidePolygon, missionIsRunning, polygonEdgeDistance, TRAIL_CAP, wrapAngle,
} from './store.js';
import { packTrails, STATE_COLORS, strokeTrails } from './trails.js';

const SELECT_COLOR = '#58a6ff';
/** A goal: its line (along its planned route) and its target. */
export const GOAL_COLOR = '#c084fc';
const GHOST_COLOR = '#7dd3fc';
/** Ring around a robot that collision avoidance holds back. */
export const HELD_COLOR = '#fb923c';
/** A contact: the expanding ring at the contact point and the robots' outline. */
export const FLASH_COLOR = '#ff3d7f';
/** A target footprint that would cross the wall (the coordinator refuses it). */
const BAD_TARGET_COLOR = '#f87171';
/** The selected robot's mission: its path and numbered waypoints. */
export const MISSION_COLOR = '#34d399';
export const MISSION_CURRENT_COLOR = '#fde047';
const BG = '#0b0f14';
/** The floor inside the site's wall. */
export const FIELD_FILL = '#111821';
const FIELD_EDGE = '#3b4a5c';
/** The site's static obstacles: an opaque fill and a lighter outline. */
export const OBSTACLE_COLOR = '#4b5a6e';
const OBSTACLE_EDGE = '#8a9bb0';
/** Keepout zones: translucent red, hatched, with a red outline. */
export const KEEPOUT_COLOR = '#ef4444';
const KEEPOUT_FILL = 'rgba(239, 68, 68, 0.3)';
const KEEPOUT_HATCH = 'rgba(248, 113, 113, 0.55)';
/** Speed zones: translucent amber, a dashed outline, the limit as text. */
export const SPEED_ZONE_COLOR = '#fbbf24';
const SPEED_ZONE_FILL = 'rgba(251, 191, 36, 0.2)';
const SPEED_ZONE_EDGE = 'rgba(251, 191, 36, 0.75)';
/** Occupancy grid cells: occupied dark, unknown grey (free ones are not drawn). RGBA. */
export const GRID_OCCUPIED_RGBA = [4, 6, 9, 255];
export const GRID_UNKNOWN_RGBA = [74, 82, 94, 235];

const MIN_SCALE = 15; // px per m
const MAX_SCALE = 2500;
const DRAG_THRESHOLD_PX = 6;
const TRAIL_REDRAW_MS = 100;
/** While a contact flashes, the foreground is redrawn at least this often, ms. */
const FLASH_FRAME_MS = 30;
/** Sprites are pre-rotated in steps of 360° / HEADING_STEPS (3°). */
const HEADING_STEPS = 120;
/** Sprite cache budget, bytes; beyond it, sprites are drawn rotated instead of cached. */
const SPRITE_BUDGET_BYTES = 48 * 1024 * 1024;
/** New sprites made per frame at most (a zoom re-makes them all: spread the cost). */
const NEW_SPRITES_PER_FRAME = 48;
/** The scale bar's length is a round number of metres of at least this many px (so at
 * most 2.5 times as many: the width of `.map-scale-slot` in style.css). */
const SCALE_BAR_MIN_PX = 80;
/** A label search for the selected or hovered robot moves the label by this step, px, up
 * to LABEL_SEARCH_STEPS steps from its place. */
const LABEL_SEARCH_STEP_PX = 6;
const LABEL_SEARCH_STEPS = 16;
/** Height of a label bitmap, CSS px. */
const LABEL_H = 16;
const FONT = '"Inter", "Segoe UI", system-ui, -apple-system, sans-serif';
const MONO = '"JetBrains Mono", "SFMono-Regular", ui-monospace, Menlo, Consolas, monospace';
/** Robot labels: an id, the selected robot's id, an odometry error. */
const ID_FONT = `600 12px ${FONT}`;
const SELECTED_ID_FONT = `700 12px ${FONT}`;
const ERR_FONT = `11px ${MONO}`;

const SQRT1_2 = Math.SQRT1_2;
/** Wheel corners in units of R/√2, wheel order 0..3: front-right, front-left, back-left, back-right. */
const CORNERS = [1, 1, -1, 1, -1, -1, 1, -1];
/** Chassis outline: vertices as (x·half + x'·chamfer, y·half + y'·chamfer). */
const OCTAGON = [
  -1, 1, 1, 0, 1, -1, 1, 0, 1, 0, 1, -1, 1, 0, -1, 1,
  1, -1, -1, 0, -1, 1, -1, 0, -1, 0, -1, 1, -1, 0, 1, -1,
];

/** Floor-frame unit vector of a robot's front at heading θ: (−sin θ, cos θ). */
export function frontVector(theta) {
  return [-Math.sin(theta), Math.cos(theta)];
}

/** Heading whose front points along the floor-frame vector (dx, dy). */
export function headingFromVector(dx, dy) {
  return Math.atan2(-dx, dy);
}

/** The chassis outline in the robot frame: a square of half-size `half` with chamfered
 * corners, on which the wheels sit at 45°. */
function chassisPath(ctx, half) {
  const k = half * 0.32;
  for (let i = 0; i < OCTAGON.length; i += 4) {
    const x = OCTAGON[i] * half + OCTAGON[i + 1] * k;
    const y = OCTAGON[i + 2] * half + OCTAGON[i + 3] * k;
    if (i === 0) ctx.moveTo(x, y);
    else ctx.lineTo(x, y);
  }
  ctx.closePath();
}

/** Whether the box (x, y, w, h) and the box `b` share some area (touching edges do not). */
function overlaps(b, x, y, w, h) {
  return x < b.x + b.w && b.x < x + w && y < b.y + b.h && b.y < y + h;
}

function niceStep(target) {
  const pow = 10 ** Math.floor(Math.log10(target));
  for (const m of [1, 2, 5, 10]) if (m * pow >= target) return m * pow;
  return 10 * pow;
}

function fmtMetres(m) {
  if (m >= 1) return `${+m.toFixed(2)} m`;
  return `${Math.round(m * 100)} cm`;
}

export class MapView {
  /**
   * @param {HTMLCanvasElement} canvas
   * @param {import('./store.js').Store} store
   * @param {{onGoal: (id: string, x: number, y: number, heading: number) => void,
   *          onWaypoint?: (id: string, x: number, y: number) => void,
   *          onInfo: (text: string) => void, readout?: HTMLElement,
   *          scaleBar?: HTMLElement, footer?: HTMLElement,
   *          keepClear?: Record<string, HTMLElement>}} hooks
   *   `scaleBar`: the scale bar element (a label and a bar, sized here); `footer`: the
   *   overlay row at the bottom of the map (the fitted view keeps the field above it);
   *   `keepClear`: overlays that robot labels must not cover, by name.
   */
  constructor(canvas, store, hooks) {
    this.canvas = canvas;
    this.ctx = canvas.getContext('2d');
    this.store = store;
    this.hooks = hooks;
    this.dpr = 1;
    this.w = 0; // CSS px
    this.h = 0;
    this.scale = 100; // CSS px per m
    this.ox = 0; // CSS px of the floor origin
    this.oy = 0;
    this.userMoved = false;
    /** The least zoom, px per m: MIN_SCALE, or half the fitted view's on a large site. */
    this.minScale = MIN_SCALE;
    this.staticDirty = true;
    // The site's occupancy grid as an image of one pixel per cell (made once per site).
    this.gridCanvas = null;
    this.gridOf = null;
    this.siteReadoutText = '';
    this.routeAttr = null; // what the canvas's data-route-points says
    // The background layer: a second canvas under the foreground one. Where the browser can
    // hand a canvas to a worker, trails_worker.js draws it, so that stroking the trails
    // never costs the page a frame; else it is drawn here.
    this.bgCanvas = document.createElement('canvas');
    this.bgCanvas.className = 'map-bg';
    this.bgCanvas.setAttribute('aria-hidden', 'true');
    canvas.before(this.bgCanvas);
    this.bgWorker = this.startBackgroundWorker();
    this.bgCtx = this.bgWorker ? null : this.bgCanvas.getContext('2d');
    this.bgBusy = false; // a draw was posted to the worker and is not `drawn` yet
    this.bgStatic = null; // the static picture, as an ImageBitmap not yet sent to the worker
    // The static picture, cached: an OffscreenCanvas whose bitmap goes to the worker.
    this.staticCanvas = this.bgWorker ? new OffscreenCanvas(1, 1) : document.createElement('canvas');
    this.bgDirty = true;
    this.bgAt = -Infinity;
    this.bgVersion = -1;
    this.dirty = true;
    this.lastVersion = -1;
    this.lastDrawAt = -Infinity;
    this.flashDrawn = false; // the last frame drew a flash (so one more clears it)
    this.gesture = null; // {mode: 'pan'|'goal'|'maybe-pan'|'maybe-waypoint', ...}
    this.missionAttrsKey = null; // what the canvas's data-mission-* attributes say
    this.hoverId = null;
    this.cursor = '';
    this.sprites = new Map(); // robot/ghost bitmaps for the current zoom
    this.looks = new Map(); // robot id -> its sprite keys and painters (see lookOf)
    this.spriteBytes = 0;
    this.newSprites = 0;
    this.spriteScale = 0;
    this.spriteDpr = 0;
    this.labels = new Map(); // text bitmaps
    // The label collision pass (drawLabels): the boxes drawn this frame (reused objects),
    // and the boxes no label may cover, CSS px in the canvas: the overlays of
    // hooks.keepClear (measured when they may have moved), and the tick labels and origin
    // marks (with the static picture).
    this.labelBoxes = [];
    this.labelCount = 0;
    this.overlayRects = [];
    this.overlaysDirty = true;
    this.axisRects = [];
    this.labelFrames = 0;
    this.scaleBarPx = -1;
    this.scaleBarText = '';
    this.measureCtx = document.createElement('canvas').getContext('2d');
    /** Layers to draw (all on; handy for profiling from the console). */
    this.layers = { trails: true, goals: true, ghosts: true, robots: true, labels: true };

    this.resize();
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
    const overlays = new ResizeObserver(() => {
      this.overlaysDirty = true;
      this.dirty = true;
    });
    for (const el of Object.values(hooks.keepClear ?? {})) overlays.observe(el);
    if (hooks.footer) {
      let footerH = hooks.footer.offsetHeight;
      new ResizeObserver(() => {
        this.overlaysDirty = true;
        this.dirty = true;
        // The fitted view keeps the field clear of the row (it wraps on a narrow map).
        const h = hooks.footer.offsetHeight;
        if (h !== footerH) {
          footerH = h;
          if (!this.userMoved) this.fit();
        }
      }).observe(hooks.footer);
    }
    store.on('select', () => {
      this.bgDirty = true;
    });
    store.on('field', () => {
      if (!this.userMoved) this.fit();
      this.staticDirty = true;
    });
    store.on('site', () => {
      this.staticDirty = true;
    });
    this.bindInput();
  }

  // ---- view ---------------------------------------------------------------------------

  resize() {
    const rect = this.canvas.parentElement.getBoundingClientRect();
    const w = Math.max(1, Math.floor(rect.width));
    const h = Math.max(1, Math.floor(rect.height));
    const dpr = window.devicePixelRatio || 1;
    if (w === this.w && h === this.h && dpr === this.dpr) return;
    const center = this.w ? this.toWorld(this.w / 2, this.h / 2) : null;
    this.w = w;
    this.h = h;
    this.dpr = dpr;
    this.canvas.width = Math.round(w * dpr);
    this.canvas.height = Math.round(h * dpr);
    this.canvas.style.width = `${w}px`;
    this.canvas.style.height = `${h}px`;
    this.staticCanvas.width = this.canvas.width;
    this.staticCanvas.height = this.canvas.height;
    if (!this.bgWorker) {
      // The worker sizes its canvas itself (with each draw).
      this.bgCanvas.width = this.canvas.width;
      this.bgCanvas.height = this.canvas.height;
    }
    this.bgCanvas.style.width = `${w}px`;
    this.bgCanvas.style.height = `${h}px`;
    if (!this.userMoved || !center) {
      this.fit();
    } else {
      this.ox = w / 2 - center[0] * this.scale;
      this.oy = h / 2 + center[1] * this.scale;
    }
    this.staticDirty = true;
    this.overlaysDirty = true;
  }

  fit() {
    const { width_m: fw, height_m: fh } = this.store.field;
    // Room for the hint and the cursor readout (top), the tick labels (left, bottom) and
    // under them the bottom row of the legend and the scale bar (10 px from the bottom).
    const left = 44;
    const right = 24;
    const top = 60;
    const footerH = this.hooks.footer ? this.hooks.footer.offsetHeight : 26;
    const bottom = 32 + 10 + footerH;
    const aw = Math.max(1, this.w - left - right);
    const ah = Math.max(1, this.h - top - bottom);
    const s = Math.min(aw / fw, ah / fh);
    // A large site (a warehouse) still fits: the least zoom follows it.
    this.minScale = Math.min(MIN_SCALE, s / 2);
    this.scale = Math.min(MAX_SCALE, Math.max(this.minScale, s));
    this.ox = left + (aw - fw * this.scale) / 2;
    this.oy = top + (ah + fh * this.scale) / 2;
    this.userMoved = false;
    this.staticDirty = true;
  }

  toScreen(x, y) {
    return [this.ox + x * this.scale, this.oy - y * this.scale];
  }

  toWorld(sx, sy) {
    return [(sx - this.ox) / this.scale, (this.oy - sy) / this.scale];
  }

  zoomAt(sx, sy, factor) {
    const [wx, wy] = this.toWorld(sx, sy);
    this.scale = Math.min(MAX_SCALE, Math.max(this.minScale, this.scale * factor));
    this.ox = sx - wx * this.scale;
    this.oy = sy + wy * this.scale;
    this.userMoved = true;
    this.staticDirty = true;
  }

  inField(x, y) {
    const f = this.store.field;
    return x >= 0 && y >= 0 && x <= f.width_m && y <= f.height_m;
  }

  // ---- hit testing --------------------------------------------------------------------

  /** The robot whose footprint contains the floor point, nearest centre first. */
  robotAt(x, y) {
    let best = null;
    let bestD = Infinity;
    const minRadius = 9 / this.scale; // keep robots clickable when zoomed out
    for (const r of this.store.robots.values()) {
      const p = r.pose;
      if (!p) continue;
      const dx = x - p.x_m;
      const dy = y - p.y_m;
      const d = dx * dx + dy * dy;
      const radius = Math.max(r.footprint(), minRadius);
      if (d <= radius * radius && d < bestD) {
        bestD = d;
        best = r;
      }
    }
    return best;
  }

  /** What of the site is at the floor point, for the cursor readout: `obstacle NAME`,
   * `keepout NAME`, `NAME ≤ 0.3 m/s` (a speed zone), `occupied` or `unknown` (a cell of
   * the map), or ''. */
  siteAt(x, y) {
    const site = this.store.site;
    if (!site) return '';
    const hit = (a) => x >= a.minX && x <= a.maxX && y >= a.minY && y <= a.maxY && insidePolygon(a.points, x, y);
    for (const a of site.obstacles) if (hit(a)) return `obstacle ${a.name}`;
    for (const a of site.keepout) if (hit(a)) return `keepout ${a.name}`;
    const cell = this.gridCell(x, y);
    if (cell !== 0 && cell !== null) return cell < 0 ? 'unknown' : 'occupied';
    for (const a of site.speedZones) if (hit(a)) return `${a.name} ≤ ${a.limit} m/s`;
    return '';
  }

  /** The value of the site's grid cell at the floor point, or null off the grid. */
  gridCell(x, y) {
    const g = this.store.site?.grid;
    if (!g) return null;
    const col = Math.floor((x - g.origin_m[0]) / g.resolution_m);
    const row = Math.floor((y - g.origin_m[1]) / g.resolution_m);
    if (col < 0 || row < 0 || col >= g.width || row >= g.height) return null;
    return g.cells[row * g.width + col];
  }

  /** What keeps a footprint of radius `f` at the floor point from fitting (as the
   * coordinator refuses such a goal): `the wall`, `obstacle NAME`, `keepout zone NAME`, `the
   * map` (a blocked grid cell), or null when it fits. */
  footprintBlocker(x, y, f) {
    const field = this.store.field;
    if (x < f || y < f || x > field.width_m - f || y > field.height_m - f) return 'the wall';
    const site = this.store.site;
    if (!site) return null;
    const near = (a) => x >= a.minX - f && x <= a.maxX + f && y >= a.minY - f && y <= a.maxY + f
      && (insidePolygon(a.points, x, y) || polygonEdgeDistance(a.points, x, y) < f);
    for (const a of site.obstacles) if (near(a)) return `obstacle ${a.name}`;
    for (const a of site.keepout) if (near(a)) return `keepout zone ${a.name}`;
    const g = site.grid;
    if (g) {
      const res = g.resolution_m;
      const [gx, gy] = g.origin_m;
      const c0 = Math.max(0, Math.floor((x - f - gx) / res));
      const c1 = Math.min(g.width - 1, Math.floor((x + f - gx) / res));
      const r0 = Math.max(0, Math.floor((y - f - gy) / res));
      const r1 = Math.min(g.height - 1, Math.floor((y + f - gy) / res));
      for (let row = r0; row <= r1; row++) {
        for (let col = c0; col <= c1; col++) {
          if (g.cells[row * g.width + col] === 0) continue;
          const dx = Math.max(gx + col * res - x, x - (gx + (col + 1) * res), 0);
          const dy = Math.max(gy + row * res - y, y - (gy + (row + 1) * res), 0);
          if (dx * dx + dy * dy < f * f) return 'the map';
        }
      }
    }
    return null;
  }

  // ---- input --------------------------------------------------------------------------

  localPoint(ev) {
    const rect = this.canvas.getBoundingClientRect();
    return [ev.clientX - rect.left, ev.clientY - rect.top];
  }

  bindInput() {
    const c = this.canvas;
    c.addEventListener('contextmenu', (ev) => ev.preventDefault());
    c.addEventListener('wheel', (ev) => {
      ev.preventDefault();
      const [sx, sy] = this.localPoint(ev);
      const delta = ev.deltaMode === 1 ? ev.deltaY * 16 : ev.deltaY;
      this.zoomAt(sx, sy, Math.exp(-delta * 0.0015));
    }, { passive: false });

    c.addEventListener('pointerdown', (ev) => {
      const [sx, sy] = this.localPoint(ev);
      const [wx, wy] = this.toWorld(sx, sy);
      const panButton = ev.button === 1 || ev.button === 2;
      const modifier = ev.shiftKey || ev.altKey || ev.ctrlKey || ev.metaKey;
      if (ev.button !== 0 && !panButton) return;
      c.setPointerCapture(ev.pointerId);
      const onlyShift = ev.shiftKey && !ev.altKey && !ev.ctrlKey && !ev.metaKey;
      if (!panButton && onlyShift && this.store.selectedId !== null) {
        // Shift-click: a waypoint for the selected robot's mission; shift-drag still pans.
        this.gesture = { mode: 'maybe-waypoint', sx, sy, wx, wy, ox: this.ox, oy: this.oy, moved: false, id: ev.pointerId };
        return;
      }
      if (panButton || modifier) {
        ev.preventDefault();
        this.gesture = { mode: 'pan', sx, sy, ox: this.ox, oy: this.oy, id: ev.pointerId };
        this.setCursor('grabbing');
        return;
      }
      const hit = this.robotAt(wx, wy);
      if (hit) {
        this.store.select(hit.id);
        this.gesture = { mode: 'none', id: ev.pointerId };
        return;
      }
      if (this.store.selectedId !== null) {
        this.gesture = { mode: 'goal', sx, sy, wx, wy, ex: wx, ey: wy, dragging: false, id: ev.pointerId };
      } else {
        // Nothing selected: a drag pans, a click explains what to do.
        this.gesture = { mode: 'maybe-pan', sx, sy, ox: this.ox, oy: this.oy, moved: false, id: ev.pointerId };
      }
      this.dirty = true;
    });

    c.addEventListener('pointermove', (ev) => {
      const [sx, sy] = this.localPoint(ev);
      const [wx, wy] = this.toWorld(sx, sy);
      if (this.hooks.readout) {
        this.hooks.readout.textContent = `x ${wx.toFixed(2)}  y ${wy.toFixed(2)} m`;
      }
      this.setSiteReadout(this.siteAt(wx, wy));
      const g = this.gesture;
      if (g && g.id === ev.pointerId) {
        if (g.mode === 'pan' || g.mode === 'maybe-pan' || g.mode === 'maybe-waypoint') {
          if (g.mode !== 'pan' && !g.moved && Math.hypot(sx - g.sx, sy - g.sy) < DRAG_THRESHOLD_PX) return;
          g.moved = true;
          this.ox = g.ox + (sx - g.sx);
          this.oy = g.oy + (sy - g.sy);
          this.userMoved = true;
          this.staticDirty = true;
          this.setCursor('grabbing');
        } else if (g.mode === 'goal') {
          if (!g.dragging && Math.hypot(sx - g.sx, sy - g.sy) >= DRAG_THRESHOLD_PX) g.dragging = true;
          g.ex = wx;
          g.ey = wy;
          this.dirty = true;
        }
        return;
      }
      const hover = this.robotAt(wx, wy);
      const hoverId = hover ? hover.id : null;
      if (hoverId !== this.hoverId) {
        this.hoverId = hoverId;
        this.dirty = true;
      }
      this.setCursor(hover ? 'pointer' : this.store.selectedId !== null ? 'crosshair' : 'default');
    });

    const finish = (ev, cancelled) => {
      const g = this.gesture;
      if (!g || g.id !== ev.pointerId) return;
      this.gesture = null;
      this.dirty = true;
      this.setCursor(this.store.selectedId !== null ? 'crosshair' : 'default');
      if (cancelled) return;
      if (g.mode === 'maybe-pan' && !g.moved) {
        this.hooks.onInfo('Select a robot first (click it on the map or in the table), then click the field to send it a goal.');
      } else if (g.mode === 'maybe-waypoint' && !g.moved) {
        const robot = this.store.selected();
        if (!robot) return;
        if (!this.inField(g.wx, g.wy)) {
          this.hooks.onInfo(`(${g.wx.toFixed(2)}, ${g.wy.toFixed(2)}) m is outside the field; waypoints must lie inside it.`);
          return;
        }
        this.hooks.onWaypoint?.(robot.id, g.wx, g.wy);
      } else if (g.mode === 'goal') {
        const robot = this.store.selected();
        if (!robot) return;
        if (!this.inField(g.wx, g.wy)) {
          this.hooks.onInfo(`(${g.wx.toFixed(2)}, ${g.wy.toFixed(2)}) m is outside the field; goals must lie inside it.`);
          return;
        }
        let heading;
        if (g.dragging && Math.hypot(g.ex - g.wx, g.ey - g.wy) > 1e-6) {
          heading = headingFromVector(g.ex - g.wx, g.ey - g.wy);
        } else {
          // Keep the current heading (wrapped: the controller wraps the error anyway).
          heading = robot.pose ? wrapAngle(robot.pose.heading_rad) : 0;
        }
        this.hooks.onGoal(robot.id, g.wx, g.wy, heading);
      }
    };
    c.addEventListener('pointerup', (ev) => finish(ev, false));
    c.addEventListener('pointercancel', (ev) => finish(ev, true));
    c.addEventListener('pointerleave', () => {
      if (this.hooks.readout && !this.gesture) this.hooks.readout.textContent = '';
      if (!this.gesture) this.setSiteReadout('');
      if (this.hoverId !== null) {
        this.hoverId = null;
        this.dirty = true;
      }
    });
  }

  setSiteReadout(text) {
    const el = this.hooks.siteReadout;
    if (!el || text === this.siteReadoutText) return;
    this.siteReadoutText = text;
    el.textContent = text;
  }

  setCursor(cursor) {
    if (cursor !== this.cursor) {
      this.cursor = cursor;
      this.canvas.style.cursor = cursor;
    }
  }

  // ---- drawing ------------------------------------------------------------------------

  /** Draws what changed. Called from the animation loop. */
  frame(now = performance.now()) {
    if (this.spriteScale !== this.scale || this.spriteDpr !== this.dpr) {
      this.sprites.clear();
      this.spriteBytes = 0;
      if (this.spriteDpr !== this.dpr) this.labels.clear();
      this.spriteScale = this.scale;
      this.spriteDpr = this.dpr;
    }
    if (this.staticDirty) {
      this.drawStatic();
      if (this.bgWorker) {
        this.bgStatic?.close();
        this.bgStatic = this.staticCanvas.transferToImageBitmap();
      }
      this.staticDirty = false;
      this.bgDirty = true;
      this.dirty = true;
    }
    const version = this.store.version;
    const bgDue = this.bgDirty || (version !== this.bgVersion && now - this.bgAt >= TRAIL_REDRAW_MS);
    if (bgDue && !this.bgBusy) {
      this.drawBackground();
      this.bgDirty = false;
      this.bgAt = now;
      this.bgVersion = version;
    }
    if (this.overlaysDirty) {
      this.measureOverlays();
      this.overlaysDirty = false;
      this.dirty = true;
    }
    const flashing = (now < this.store.flashes.activeUntil || this.flashDrawn)
      && now - this.lastDrawAt >= FLASH_FRAME_MS;
    if (!this.dirty && this.lastVersion === version && !flashing) return;
    this.lastVersion = version;
    this.dirty = false;
    this.lastDrawAt = now;
    this.draw(now);
  }

  /** The boxes of the overlays robot labels keep clear of, CSS px in the canvas. */
  measureOverlays() {
    this.overlayRects.length = 0;
    const keep = this.hooks.keepClear;
    if (!keep) return;
    const c = this.canvas.getBoundingClientRect();
    for (const [what, el] of Object.entries(keep)) {
      const r = el.getBoundingClientRect();
      if (r.width <= 0 || r.height <= 0) continue;
      // Whole pixels, outward.
      const x = Math.floor(r.left - c.left);
      const y = Math.floor(r.top - c.top);
      this.overlayRects.push({ what, x, y, w: Math.ceil(r.right - c.left) - x, h: Math.ceil(r.bottom - c.top) - y });
    }
  }

  /** The scale bar element: a round length of at least SCALE_BAR_MIN_PX, and its label. */
  updateScaleBar() {
    const el = this.hooks.scaleBar;
    if (!el) return;
    const len = niceStep(SCALE_BAR_MIN_PX / this.scale);
    const px = Math.round(len * this.scale);
    if (px !== this.scaleBarPx) {
      this.scaleBarPx = px;
      el.style.setProperty('--bar', `${px}px`);
      el.dataset.metres = String(len);
    }
    const text = fmtMetres(len);
    if (text !== this.scaleBarText) {
      this.scaleBarText = text;
      el.firstElementChild.textContent = text;
    }
  }

  /** The worker that draws the background layer, or null where the browser has none. */
  startBackgroundWorker() {
    if (typeof this.bgCanvas.transferControlToOffscreen !== 'function' || typeof OffscreenCanvas !== 'function') {
      return null;
    }
    let worker;
    try {
      worker = new Worker(new URL('./trails_worker.js', import.meta.url), { type: 'module' });
    } catch (err) {
      console.warn('map: no background worker, drawing trails on the main thread:', err);
      return null;
    }
    const offscreen = this.bgCanvas.transferControlToOffscreen();
    worker.postMessage({ type: 'init', canvas: offscreen }, [offscreen]);
    worker.onmessage = () => {
      this.bgBusy = false;
    };
    worker.onerror = (ev) => console.error(`map: background worker failed: ${ev.message}`);
    return worker;
  }

  /** The static picture and a snapshot of the trails, drawn by the worker or here. */
  drawBackground() {
    const trails = this.layers.trails ? packTrails(this.store.robots.values(), this.store.selected(), TRAIL_CAP) : null;
    const view = { ox: this.ox, oy: this.oy, scale: this.scale };
    if (this.bgWorker) {
      const background = this.bgStatic;
      this.bgStatic = null;
      const transfer = [];
      if (background) transfer.push(background);
      if (trails) transfer.push(trails.points.buffer);
      const { width, height } = this.canvas;
      this.bgBusy = true;
      this.bgWorker.postMessage({ type: 'draw', width, height, dpr: this.dpr, view, trails, background }, transfer);
      return;
    }
    const ctx = this.bgCtx;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.drawImage(this.staticCanvas, 0, 0);
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    if (trails) strokeTrails(ctx, view, trails);
  }

  drawStatic() {
    const ctx = this.staticCanvas.getContext('2d');
    const { dpr, w, h, scale } = this;
    const f = this.store.field;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.fillStyle = BG;
    ctx.fillRect(0, 0, this.staticCanvas.width, this.staticCanvas.height);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);

    const [x0, y1] = this.toWorld(0, 0);
    const [x1, y0] = this.toWorld(w, h);
    let step = 0.5;
    while (step * scale < 14) step *= 2;

    const vline = (x) => { const sx = Math.round(this.ox + x * scale) + 0.5; ctx.moveTo(sx, 0); ctx.lineTo(sx, h); };
    const hline = (y) => { const sy = Math.round(this.oy - y * scale) + 0.5; ctx.moveTo(0, sy); ctx.lineTo(w, sy); };

    // Faint grid everywhere.
    ctx.beginPath();
    for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) vline(x);
    for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) hline(y);
    ctx.strokeStyle = 'rgba(120, 140, 160, 0.06)';
    ctx.lineWidth = 1;
    ctx.stroke();

    // The field, with a brighter grid inside.
    const [fx, fy] = this.toScreen(0, f.height_m);
    const fw = f.width_m * scale;
    const fh = f.height_m * scale;
    ctx.fillStyle = FIELD_FILL;
    ctx.fillRect(fx, fy, fw, fh);
    ctx.save();
    ctx.beginPath();
    ctx.rect(fx, fy, fw, fh);
    ctx.clip();
    for (const major of [false, true]) {
      ctx.beginPath();
      for (let x = Math.ceil(x0 / step) * step; x <= x1; x += step) {
        const isMajor = Math.abs(x - Math.round(x)) < 1e-9;
        if (isMajor === major) vline(x);
      }
      for (let y = Math.ceil(y0 / step) * step; y <= y1; y += step) {
        const isMajor = Math.abs(y - Math.round(y)) < 1e-9;
        if (isMajor === major) hline(y);
      }
      ctx.strokeStyle = major ? 'rgba(140, 160, 185, 0.22)' : 'rgba(140, 160, 185, 0.11)';
      ctx.stroke();
    }
    ctx.restore();
    this.drawSite(ctx);
    ctx.strokeStyle = FIELD_EDGE;
    ctx.lineWidth = 1.5;
    ctx.strokeRect(fx, fy, fw, fh);

    // Tick labels along the bottom and left edges of the field.
    let labelStep = step;
    while (labelStep * scale < 44) labelStep *= 2;
    ctx.fillStyle = 'rgba(160, 175, 195, 0.75)';
    ctx.font = `11px ${MONO}`;
    ctx.textAlign = 'center';
    ctx.textBaseline = 'top';
    const [, by] = this.toScreen(0, 0);
    // Their boxes (on screen) are kept clear of robot labels, as are the origin marks.
    const marks = [];
    const mark = (what, x0, y0, x1, y1) => {
      const x = Math.floor(x0);
      const y = Math.floor(y0);
      if (x1 > 0 && y1 > 0 && x0 < w && y0 < h) marks.push({ what, x, y, w: Math.ceil(x1) - x, h: Math.ceil(y1) - y });
    };
    for (let x = 0; x <= f.width_m + 1e-9; x += labelStep) {
      const text = x.toFixed(labelStep < 1 ? 1 : 0);
      const tx = this.ox + x * scale;
      ctx.fillText(text, tx, by + 6);
      const half = ctx.measureText(text).width / 2 + 1;
      mark(x === 0 ? 'origin-tick' : 'tick', tx - half, by + 5, tx + half, by + 19);
    }
    ctx.textAlign = 'right';
    ctx.textBaseline = 'middle';
    for (let y = labelStep; y <= f.height_m + 1e-9; y += labelStep) {
      const text = y.toFixed(labelStep < 1 ? 1 : 0);
      const ty = this.oy - y * scale;
      ctx.fillText(text, this.ox - 7, ty);
      mark('tick', this.ox - 8 - ctx.measureText(text).width, ty - 7, this.ox - 6, ty + 7);
    }

    // Floor-frame axes at the origin; their boxes are kept clear of robot labels.
    const axisLen = Math.max(0.3, 40 / scale);
    this.drawArrow(ctx, 0, 0, axisLen, 0, '#f87171', 'X');
    this.drawArrow(ctx, 0, 0, 0, axisLen, '#4ade80', 'Y');
    ctx.fillStyle = 'rgba(160, 175, 195, 0.9)';
    ctx.beginPath();
    const [osx, osy] = this.toScreen(0, 0);
    ctx.arc(osx, osy, 2.5, 0, Math.PI * 2);
    ctx.fill();
    // The arrows (2 px lines, heads 9 px long and ±3.5 px wide) and their labels (11 px,
    // centred 12 px beyond the tips); the origin dot is in both.
    const axisPx = axisLen * scale;
    ctx.font = `600 11px ${FONT}`;
    const xw = ctx.measureText('+X').width;
    const yhalf = Math.max(5, ctx.measureText('+Y').width / 2 + 1);
    mark('origin-x', osx - 4, osy - 7, osx + axisPx + 12 + xw / 2 + 1, osy + 7);
    mark('origin-y', osx - yhalf, osy - axisPx - 12 - 7, osx + yhalf, osy + 4);
    this.axisRects = marks;

    this.updateScaleBar();
  }

  /**
   * The site on the static picture: the occupancy grid (its image, see gridImage), speed
   * zones (translucent amber, dashed outline, the limit written in those big enough to hold
   * it), keepout zones (translucent red, hatched, outlined) and obstacles (filled,
   * outlined). One path per kind, of the areas whose box is in view.
   */
  drawSite(ctx) {
    const site = this.store.site;
    if (!site) return;
    const { ox, oy, scale, w, h } = this;
    const [vx0, vy1] = this.toWorld(0, 0);
    const [vx1, vy0] = this.toWorld(w, h);
    const inView = (a) => a.maxX >= vx0 && a.minX <= vx1 && a.maxY >= vy0 && a.minY <= vy1;
    const trace = (areas) => {
      ctx.beginPath();
      let any = false;
      for (const a of areas) {
        if (!inView(a)) continue;
        const p = a.points;
        ctx.moveTo(ox + p[0] * scale, oy - p[1] * scale);
        for (let i = 2; i < p.length; i += 2) ctx.lineTo(ox + p[i] * scale, oy - p[i + 1] * scale);
        ctx.closePath();
        any = true;
      }
      return any;
    };
    const g = site.grid;
    if (g) {
      const [gx, gy] = this.toScreen(g.origin_m[0], g.origin_m[1] + g.height * g.resolution_m);
      const cellPx = g.resolution_m * scale;
      ctx.save();
      // Crisp cells when zoomed in; averaged when a cell is smaller than a device pixel.
      ctx.imageSmoothingEnabled = cellPx * this.dpr < 1;
      ctx.drawImage(this.gridImage(g), gx, gy, g.width * cellPx, g.height * cellPx);
      ctx.restore();
    }
    if (trace(site.speedZones)) {
      ctx.fillStyle = SPEED_ZONE_FILL;
      ctx.fill();
      ctx.setLineDash([6, 4]);
      ctx.lineWidth = 1.25;
      ctx.strokeStyle = SPEED_ZONE_EDGE;
      ctx.stroke();
      ctx.setLineDash([]);
      ctx.font = `600 11px ${FONT}`;
      ctx.textAlign = 'center';
      ctx.textBaseline = 'middle';
      ctx.fillStyle = SPEED_ZONE_COLOR;
      for (const a of site.speedZones) {
        if (!inView(a)) continue;
        const text = `≤ ${a.limit} m/s`;
        if ((a.maxX - a.minX) * scale < ctx.measureText(text).width + 8 || (a.maxY - a.minY) * scale < 16) continue;
        ctx.fillText(text, ox + ((a.minX + a.maxX) / 2) * scale, oy - ((a.minY + a.maxY) / 2) * scale);
      }
    }
    if (trace(site.keepout)) {
      ctx.fillStyle = KEEPOUT_FILL;
      ctx.fill();
      ctx.save();
      ctx.clip();
      // Hatching: lines at 45°, 7 px apart, across the keepout zones' boxes in view.
      let bx0 = Infinity;
      let by0 = Infinity;
      let bx1 = -Infinity;
      let by1 = -Infinity;
      for (const a of site.keepout) {
        if (!inView(a)) continue;
        bx0 = Math.min(bx0, ox + a.minX * scale);
        bx1 = Math.max(bx1, ox + a.maxX * scale);
        by0 = Math.min(by0, oy - a.maxY * scale);
        by1 = Math.max(by1, oy - a.minY * scale);
      }
      bx0 = Math.max(bx0, 0);
      by0 = Math.max(by0, 0);
      bx1 = Math.min(bx1, w);
      by1 = Math.min(by1, h);
      const span = by1 - by0;
      const hatch = new Path2D();
      for (let x = bx0 - span; x < bx1; x += 7) {
        hatch.moveTo(x, by1);
        hatch.lineTo(x + span, by0);
      }
      ctx.lineWidth = 1;
      ctx.strokeStyle = KEEPOUT_HATCH;
      ctx.stroke(hatch);
      ctx.restore();
      ctx.lineWidth = 1.5;
      ctx.strokeStyle = KEEPOUT_COLOR;
      ctx.stroke();
    }
    if (trace(site.obstacles)) {
      ctx.fillStyle = OBSTACLE_COLOR;
      ctx.fill();
      ctx.lineWidth = 1;
      ctx.strokeStyle = OBSTACLE_EDGE;
      ctx.stroke();
    }
  }

  /** The site's grid as an image of one pixel per cell, row 0 (y = 0) at the bottom:
   * occupied cells dark, unknown ones grey, free ones clear. Made once per site. */
  gridImage(g) {
    if (this.gridOf === g && this.gridCanvas) return this.gridCanvas;
    const canvas = document.createElement('canvas');
    canvas.width = g.width;
    canvas.height = g.height;
    const c = canvas.getContext('2d');
    const image = c.createImageData(g.width, g.height);
    const data = image.data;
    for (let row = 0; row < g.height; row++) {
      const src = row * g.width;
      const dst = (g.height - 1 - row) * g.width;
      for (let col = 0; col < g.width; col++) {
        const v = g.cells[src + col];
        if (v === 0) continue;
        const rgba = v < 0 ? GRID_UNKNOWN_RGBA : GRID_OCCUPIED_RGBA;
        const k = (dst + col) * 4;
        data[k] = rgba[0];
        data[k + 1] = rgba[1];
        data[k + 2] = rgba[2];
        data[k + 3] = rgba[3];
      }
    }
    c.putImageData(image, 0, 0);
    this.gridCanvas = canvas;
    this.gridOf = g;
    return canvas;
  }

  drawArrow(ctx, x0, y0, x1, y1, color, label) {
    const [ax, ay] = this.toScreen(x0, y0);
    const [bx, by] = this.toScreen(x1, y1);
    const ang = Math.atan2(by - ay, bx - ax);
    ctx.strokeStyle = color;
    ctx.fillStyle = color;
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(ax, ay);
    ctx.lineTo(bx - 6 * Math.cos(ang), by - 6 * Math.sin(ang));
    ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(bx, by);
    ctx.lineTo(bx - 9 * Math.cos(ang - 0.4), by - 9 * Math.sin(ang - 0.4));
    ctx.lineTo(bx - 9 * Math.cos(ang + 0.4), by - 9 * Math.sin(ang + 0.4));
    ctx.closePath();
    ctx.fill();
    if (label) {
      ctx.font = `600 11px ${FONT}`;
      ctx.textAlign = 'center';
      ctx.textBaseline = 'middle';
      ctx.fillText(`+${label}`, bx + 12 * Math.cos(ang), by + 12 * Math.sin(ang));
    }
  }

  draw(now = performance.now()) {
    const ctx = this.ctx;
    const { dpr } = this;
    this.newSprites = 0;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, this.canvas.width, this.canvas.height);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);

    const robots = this.store.robots;
    const selectedId = this.store.selectedId;
    const selected = selectedId === null ? null : robots.get(selectedId) ?? null;

    if (this.layers.goals) {
      this.drawTargetFootprints(ctx, robots, selected);
      for (const r of robots.values()) {
        if (r !== selected && goalIsActive(r.goal)) this.drawGoal(ctx, r, false);
      }
      if (selected && goalIsActive(selected.goal)) this.drawGoal(ctx, selected, true);
      else this.setRouteAttr(0);
    }
    this.drawMission(ctx, selected);
    if (this.layers.ghosts) this.drawGhosts(ctx, robots);
    if (this.layers.robots) {
      this.drawRobots(ctx, robots, selected);
      this.drawHeldBack(ctx, robots);
    }
    if (this.layers.labels) this.drawLabels(ctx, robots, selectedId);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    this.flashDrawn = this.drawFlashes(ctx, robots, now);

    // The goal being placed, with the selected robot's footprint there (red where it would
    // cross the wall or overlap an obstacle or a keepout zone: the coordinator refuses such
    // a goal).
    const g = this.gesture;
    if (g && g.mode === 'goal') {
      const heading = g.dragging
        ? headingFromVector(g.ex - g.wx, g.ey - g.wy)
        : selected && selected.pose ? selected.pose.heading_rad : 0;
      if (selected) {
        const f = selected.footprint();
        const fits = this.footprintBlocker(g.wx, g.wy, f) === null;
        ctx.beginPath();
        ctx.arc(this.ox + g.wx * this.scale, this.oy - g.wy * this.scale, f * this.scale, 0, Math.PI * 2);
        ctx.setLineDash([6, 4]);
        ctx.lineWidth = 1.5;
        ctx.strokeStyle = fits ? 'rgba(255, 255, 255, 0.8)' : BAD_TARGET_COLOR;
        ctx.stroke();
        ctx.setLineDash([]);
      }
      this.drawTarget(ctx, g.wx, g.wy, heading, '#ffffff', true);
      if (g.dragging) {
        this.drawArrow(ctx, g.wx, g.wy, g.ex, g.ey, '#ffffff', null);
        const [sx, sy] = this.toScreen(g.ex, g.ey);
        let deg = (heading * 180) / Math.PI;
        if (deg <= -180) deg += 360;
        ctx.font = `12px ${MONO}`;
        ctx.textAlign = 'left';
        ctx.textBaseline = 'bottom';
        ctx.fillStyle = '#ffffff';
        ctx.fillText(`heading ${deg.toFixed(0)}°`, sx + 10, sy - 6);
      }
    }
  }

  /**
   * The selected robot's mission: a path from the robot through its waypoints, each a
   * numbered disc (reached ones dimmed, the current one highlighted). What is drawn is
   * mirrored in the canvas's `data-mission-*` attributes, for the browser test.
   */
  drawMission(ctx, selected) {
    const m = selected ? this.store.missionOf(selected.id) : null;
    const wps = m && Array.isArray(m.waypoints) ? m.waypoints : [];
    const running = missionIsRunning(m);
    const done = m && m.state === 'succeeded';
    this.setMissionAttrs(m && wps.length ? {
      mission: String(m.mission_id),
      missionState: m.state,
      missionPoints: String(wps.length),
      missionCurrent: running ? String(m.current_waypoint + 1) : '',
    } : null);
    if (!m || !wps.length) return;
    // An ended mission's path is shown faint, without a current waypoint.
    const k = running ? m.current_waypoint : done ? wps.length : 0;
    ctx.save();
    ctx.globalAlpha = running ? 1 : 0.4;
    ctx.lineWidth = 1.5;
    ctx.strokeStyle = MISSION_COLOR;
    // Reached stretch dimmed, the rest solid; from the robot to the current waypoint dashed.
    ctx.beginPath();
    for (let i = 0; i < wps.length; i++) {
      const [x, y] = this.toScreen(wps[i].x_m, wps[i].y_m);
      if (i === 0) ctx.moveTo(x, y);
      else ctx.lineTo(x, y);
    }
    ctx.stroke();
    if (running && selected.pose && k < wps.length) {
      const [ax, ay] = this.toScreen(selected.pose.x_m, selected.pose.y_m);
      const [bx, by] = this.toScreen(wps[k].x_m, wps[k].y_m);
      ctx.setLineDash([4, 4]);
      ctx.strokeStyle = MISSION_CURRENT_COLOR;
      ctx.beginPath();
      ctx.moveTo(ax, ay);
      ctx.lineTo(bx, by);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.font = `bold 11px ${FONT}`;
    ctx.textAlign = 'center';
    ctx.textBaseline = 'middle';
    for (let i = 0; i < wps.length; i++) {
      const [x, y] = this.toScreen(wps[i].x_m, wps[i].y_m);
      const reached = i < k;
      const current = running && i === k;
      const base = running ? 1 : 0.4;
      ctx.globalAlpha = reached ? 0.35 * base : base;
      ctx.beginPath();
      ctx.arc(x, y, current ? 10 : 8, 0, Math.PI * 2);
      ctx.fillStyle = current ? MISSION_CURRENT_COLOR : MISSION_COLOR;
      ctx.fill();
      if (current) {
        ctx.lineWidth = 2;
        ctx.strokeStyle = '#ffffff';
        ctx.stroke();
      }
      ctx.fillStyle = '#0b0f14';
      ctx.fillText(String(i + 1), x, y + 0.5);
    }
    ctx.restore();
  }

  setMissionAttrs(attrs) {
    const key = attrs ? `${attrs.mission}|${attrs.missionState}|${attrs.missionPoints}|${attrs.missionCurrent}` : '';
    if (key === this.missionAttrsKey) return;
    this.missionAttrsKey = key;
    const d = this.canvas.dataset;
    for (const name of ['mission', 'missionState', 'missionPoints', 'missionCurrent']) {
      if (attrs) d[name] = attrs[name];
      else delete d[name];
    }
  }

  /**
   * A goal: a dashed line from the robot to its target, along its planned route where it
   * has one (the coordinator's points ahead of the robot, ending at the target; the
   * selected robot's in full colour), and the target. The number of route points drawn
   * for the selected robot is mirrored in the canvas's `data-route-points`.
   */
  drawGoal(ctx, r, sel) {
    const g = r.goal.goal;
    ctx.globalAlpha = sel ? 1 : 0.5;
    const route = r.route;
    if (sel) this.setRouteAttr(r.pose && route ? route.length / 2 : 0);
    if (r.pose) {
      const { ox, oy, scale } = this;
      ctx.setLineDash([5, 5]);
      ctx.strokeStyle = GOAL_COLOR;
      ctx.lineWidth = route && sel ? 1.75 : 1.25;
      ctx.beginPath();
      ctx.moveTo(ox + r.pose.x_m * scale, oy - r.pose.y_m * scale);
      if (route) {
        for (let i = 0; i < route.length; i += 2) ctx.lineTo(ox + route[i] * scale, oy - route[i + 1] * scale);
        // It ends at the target; a route a step behind the goal still joins it.
        const n = route.length;
        if (Math.hypot(route[n - 2] - g.x_m, route[n - 1] - g.y_m) > 0.01) ctx.lineTo(ox + g.x_m * scale, oy - g.y_m * scale);
      } else {
        ctx.lineTo(ox + g.x_m * scale, oy - g.y_m * scale);
      }
      ctx.stroke();
      ctx.setLineDash([]);
    }
    this.drawTarget(ctx, g.x_m, g.y_m, g.heading_rad, GOAL_COLOR, sel);
    ctx.globalAlpha = 1;
  }

  setRouteAttr(points) {
    if (points === this.routeAttr) return;
    this.routeAttr = points;
    if (points > 0) this.canvas.dataset.routePoints = String(points);
    else delete this.canvas.dataset.routePoints;
  }

  /** The footprints of the active goals' targets: one faint path for all, the selected
   * robot's dashed on top. */
  drawTargetFootprints(ctx, robots, selected) {
    const { ox, oy, scale } = this;
    ctx.beginPath();
    let any = false;
    for (const r of robots.values()) {
      if (r === selected || !goalIsActive(r.goal) || !r.goal.goal) continue;
      const g = r.goal.goal;
      const sx = ox + g.x_m * scale;
      const sy = oy - g.y_m * scale;
      const rad = r.footprint() * scale;
      ctx.moveTo(sx + rad, sy);
      ctx.arc(sx, sy, rad, 0, Math.PI * 2);
      any = true;
    }
    if (any) {
      ctx.lineWidth = 1;
      ctx.strokeStyle = 'rgba(192, 132, 252, 0.35)';
      ctx.stroke();
    }
    if (selected && goalIsActive(selected.goal) && selected.goal.goal) {
      const g = selected.goal.goal;
      ctx.beginPath();
      ctx.arc(ox + g.x_m * scale, oy - g.y_m * scale, selected.footprint() * scale, 0, Math.PI * 2);
      ctx.setLineDash([6, 4]);
      ctx.lineWidth = 1.5;
      ctx.strokeStyle = GOAL_COLOR;
      ctx.stroke();
      ctx.setLineDash([]);
    }
  }

  /** An orange ring just outside the footprint of every robot avoidance holds back. */
  drawHeldBack(ctx, robots) {
    const held = this.store.heldBack;
    if (held.size === 0) return;
    const { ox, oy, scale } = this;
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    ctx.beginPath();
    for (const id of held) {
      const p = robots.get(id)?.pose;
      if (!p) continue;
      const sx = ox + p.x_m * scale;
      const sy = oy - p.y_m * scale;
      const rad = robots.get(id).footprint() * scale + 3.5;
      ctx.moveTo(sx + rad, sy);
      ctx.arc(sx, sy, rad, 0, Math.PI * 2);
    }
    ctx.lineWidth = 3;
    ctx.strokeStyle = HELD_COLOR;
    ctx.stroke();
  }

  /**
   * The contacts of the last FLASH_MS: a ring expanding from each contact point, and the
   * outline of the robots involved, fading out. Returns whether anything was drawn.
   */
  drawFlashes(ctx, robots, now) {
    const flashes = this.store.flashes;
    if (now >= flashes.activeUntil) return false;
    const { ox, oy, scale } = this;
    let drawn = false;
    ctx.strokeStyle = FLASH_COLOR;
    ctx.fillStyle = FLASH_COLOR;
    for (let i = 0; i < FLASH_CAP; i++) {
      const age = now - flashes.at[i];
      if (!(age >= 0 && age < FLASH_MS)) continue;
      drawn = true;
      const t = age / FLASH_MS;
      const fade = 1 - t;
      const sx = ox + flashes.x[i] * scale;
      const sy = oy - flashes.y[i] * scale;
      // The ring: from 5 cm to 40 cm (at least 6 → 36 px, so it shows when zoomed out).
      const ease = 1 - fade * fade;
      const rad = Math.max(6, 0.05 * scale) + ease * Math.max(30, 0.35 * scale);
      ctx.globalAlpha = fade;
      ctx.lineWidth = 3.5 - 2 * t;
      ctx.beginPath();
      ctx.arc(sx, sy, rad, 0, Math.PI * 2);
      ctx.stroke();
      if (t < 0.35) {
        ctx.beginPath();
        ctx.arc(sx, sy, Math.max(3, 0.025 * scale), 0, Math.PI * 2);
        ctx.fill();
      }
      // The robots' outlines, pulsing twice as they fade.
      ctx.globalAlpha = fade * (0.65 + 0.35 * Math.cos(t * 4 * Math.PI));
      ctx.lineWidth = 3;
      ctx.beginPath();
      for (let k = 0; k < 2; k++) {
        const id = k === 0 ? flashes.robot[i] : flashes.other[i];
        const r = id === null ? undefined : robots.get(id);
        if (!r || !r.pose) continue;
        const rx = ox + r.pose.x_m * scale;
        const ry = oy - r.pose.y_m * scale;
        const rr = r.footprint() * scale;
        ctx.moveTo(rx + rr, ry);
        ctx.arc(rx, ry, rr, 0, Math.PI * 2);
      }
      ctx.stroke();
    }
    ctx.globalAlpha = 1;
    return drawn;
  }

  // ---- sprites ------------------------------------------------------------------------

  /**
   * A bitmap of one look at one heading step, drawn in the robot frame (metres, +Y up) by
   * `paint(ctx, onePixelInMetres)`, cached per zoom level. Returns null when the cache
   * budget or this frame's quota of new sprites is used up (step 0 is always made).
   */
  sprite(key, step, extentM, paint) {
    const full = `${key}|${step}`;
    const cached = this.sprites.get(full);
    if (cached) return cached;
    const k = this.scale * this.dpr; // device px per m
    const size = Math.max(4, Math.ceil(2 * extentM * k) + 4);
    const bytes = size * size * 4;
    if (step !== 0 && (this.spriteBytes + bytes > SPRITE_BUDGET_BYTES || this.newSprites >= NEW_SPRITES_PER_FRAME)) {
      return null;
    }
    this.newSprites++;
    const canvas = document.createElement('canvas');
    canvas.width = size;
    canvas.height = size;
    const ctx = canvas.getContext('2d');
    const theta = (step * 2 * Math.PI) / HEADING_STEPS;
    const c = Math.cos(theta);
    const s = Math.sin(theta);
    // Robot frame at heading θ: sprite pixel = centre + k·(R(θ)·local), y flipped.
    ctx.setTransform(k * c, -k * s, -k * s, -k * c, size / 2, size / 2);
    paint(ctx, 1 / this.scale);
    const sp = { canvas, half: size / 2 };
    this.sprites.set(full, sp);
    this.spriteBytes += bytes;
    return sp;
  }

  /** Draws a look centred on a floor pose, from the sprite of the nearest heading step
   * (a plain copy), or else by rotating the step-0 sprite. */
  blit(ctx, key, extentM, paint, x, y, theta) {
    const turn = theta / (2 * Math.PI);
    const step = Math.round((turn - Math.floor(turn)) * HEADING_STEPS) % HEADING_STEPS;
    const dpr = this.dpr;
    const cx = dpr * (this.ox + x * this.scale);
    const cy = dpr * (this.oy - y * this.scale);
    const sp = this.sprite(key, step, extentM, paint);
    if (sp) {
      ctx.setTransform(1, 0, 0, 1, 0, 0);
      ctx.drawImage(sp.canvas, Math.round(cx - sp.half), Math.round(cy - sp.half));
      return;
    }
    const base = this.sprite(key, 0, extentM, paint);
    const c = Math.cos(theta);
    const s = Math.sin(theta);
    // Screen y points down, so a counter-clockwise turn by θ is rotate(−θ).
    ctx.setTransform(c, -s, s, c, cx, cy);
    ctx.drawImage(base.canvas, -base.half, -base.half);
  }

  /** A robot: its footprint (radius F, filled, in the look's colour), and inside it the
   * chassis (centre to wheel R), the wheels (diameter D) and the front marker. */
  paintRobot(look, R, D, F) {
    return (ctx, px) => {
      const half = R * SQRT1_2;
      const col = look === 'selected' ? null : STATE_COLORS[look] ?? STATE_COLORS.offline;
      const stroke = col ? col.stroke : SELECT_COLOR;
      const offline = look === 'offline';
      ctx.beginPath();
      ctx.arc(0, 0, F, 0, Math.PI * 2);
      ctx.fillStyle = col ? col.fill : 'rgba(88, 166, 255, 0.2)';
      ctx.fill();
      ctx.lineWidth = (col ? 1.5 : 2) * px;
      ctx.strokeStyle = stroke;
      ctx.stroke();
      ctx.beginPath();
      chassisPath(ctx, half);
      ctx.globalAlpha = 0.55;
      ctx.lineWidth = px;
      ctx.stroke();
      ctx.globalAlpha = 1;
      // Wheels: centred on the contact points R·(±1, ±1)/√2, rolling along the tangent e_i.
      const L = D / 2;
      const W = 0.018;
      ctx.beginPath();
      for (let q = 0; q < 4; q++) {
        const cx = CORNERS[q * 2] * half;
        const cy = CORNERS[q * 2 + 1] * half;
        const tx = -cy / R;
        const ty = cx / R;
        const nx = cx / R;
        const ny = cy / R;
        ctx.moveTo(cx + tx * L + nx * W, cy + ty * L + ny * W);
        ctx.lineTo(cx - tx * L + nx * W, cy - ty * L + ny * W);
        ctx.lineTo(cx - tx * L - nx * W, cy - ty * L - ny * W);
        ctx.lineTo(cx + tx * L - nx * W, cy + ty * L - ny * W);
        ctx.closePath();
      }
      ctx.fillStyle = offline ? '#2a3038' : '#1c232c';
      ctx.fill();
      ctx.lineWidth = px;
      ctx.strokeStyle = offline ? '#4a535e' : '#9aa7b6';
      ctx.stroke();
      // Front marker: +Y of the robot frame.
      ctx.beginPath();
      ctx.moveTo(0, half * 0.92);
      ctx.lineTo(-half * 0.34, half * 0.38);
      ctx.lineTo(half * 0.34, half * 0.38);
      ctx.closePath();
      ctx.fillStyle = stroke;
      ctx.fill();
    };
  }

  /** A ground-truth ghost: the footprint's outline and a line to the front. */
  paintGhost(faint, dashed, F) {
    return (ctx, px) => {
      ctx.beginPath();
      ctx.arc(0, 0, F, 0, Math.PI * 2);
      ctx.moveTo(0, 0);
      ctx.lineTo(0, F * 0.85);
      if (dashed) ctx.setLineDash([4 * px, 3 * px]);
      ctx.lineWidth = 1.25 * px;
      ctx.strokeStyle = GHOST_COLOR;
      ctx.globalAlpha = faint ? 0.25 : 0.65;
      ctx.stroke();
    };
  }

  /**
   * Robot `r`'s sprite keys, extents and painters for its look now, made again only when
   * the look or a size changed, so that a frame allocates nothing per robot.
   */
  lookOf(r, look, dashed) {
    const R = r.centerToWheel();
    const D = r.wheelDiameter();
    const F = r.footprint();
    const faint = r.state === 'offline';
    let c = this.looks.get(r.id);
    if (c && c.look === look && c.R === R && c.D === D && c.F === F && c.faint === faint && c.dashed === dashed) {
      return c;
    }
    if (!c && this.looks.size > 2 * this.store.robots.size + 16) this.looks.clear();
    c = {
      look, R, D, F, faint, dashed,
      key: `robot|${look}|${R}|${D}|${F}`,
      extent: Math.max(F, R + 0.03),
      paint: this.paintRobot(look, R, D, F),
      ghostKey: `ghost|${faint}|${dashed}|${F}`,
      ghostExtent: F + 0.01,
      ghostPaint: this.paintGhost(faint, dashed, F),
    };
    this.looks.set(r.id, c);
    return c;
  }

  /** The robot's look: its state's, or `selected`. */
  static lookName(r, selected) {
    return r === selected ? 'selected' : STATE_COLORS[r.state] ? r.state : 'offline';
  }

  drawGhosts(ctx, robots) {
    const dashed = this.scale * 0.23 >= 35; // dashes only read when the robot is big enough
    const selected = this.store.selected();
    for (const r of robots.values()) {
      const t = r.truth;
      if (!t) continue;
      const c = this.lookOf(r, MapView.lookName(r, selected), dashed);
      this.blit(ctx, c.ghostKey, c.ghostExtent, c.ghostPaint, t.x_m, t.y_m, t.heading_rad);
    }
  }

  drawRobots(ctx, robots, selected) {
    const s = this.scale;
    const hover = this.hoverId !== null ? robots.get(this.hoverId) : null;
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    // Halo of the hovered and the selected robot, under the bodies.
    for (let k = 0; k < 2; k++) {
      const isSel = k === 1;
      const r = isSel ? selected : hover;
      if (!r || !r.pose || (!isSel && r === selected)) continue;
      const X = this.ox + r.pose.x_m * s;
      const Y = this.oy - r.pose.y_m * s;
      ctx.beginPath();
      ctx.arc(X, Y, r.footprint() * s + 7, 0, Math.PI * 2);
      ctx.fillStyle = isSel ? 'rgba(88, 166, 255, 0.14)' : 'rgba(200, 215, 235, 0.07)';
      ctx.fill();
      ctx.lineWidth = isSel ? 2 : 1;
      ctx.strokeStyle = isSel ? SELECT_COLOR : 'rgba(200, 215, 235, 0.35)';
      ctx.stroke();
    }
    let slips = false;
    const dashed = this.scale * 0.23 >= 35;
    for (let pass = 0; pass < 2; pass++) {
      for (const r of robots.values()) {
        const p = r.pose;
        if (!p || (r === selected) !== (pass === 1)) continue; // the selected one on top
        const c = this.lookOf(r, MapView.lookName(r, selected), dashed);
        this.blit(ctx, c.key, c.extent, c.paint, p.x_m, p.y_m, p.heading_rad);
        if (r.status && r.status.slip_detected) slips = true;
      }
    }
    ctx.setTransform(this.dpr, 0, 0, this.dpr, 0, 0);
    if (slips) {
      // Slip: a red dot in the middle of the chassis.
      ctx.beginPath();
      for (const r of robots.values()) {
        if (!r.pose || !r.status || !r.status.slip_detected) continue;
        const X = this.ox + r.pose.x_m * s;
        const Y = this.oy - r.pose.y_m * s;
        const rad = Math.max(2.5, r.centerToWheel() * SQRT1_2 * 0.18 * s);
        ctx.moveTo(X + rad, Y);
        ctx.arc(X, Y, rad, 0, Math.PI * 2);
      }
      ctx.fillStyle = '#ef4444';
      ctx.fill();
    }
  }

  /** A text label, cached as a bitmap (device pixels). */
  label(text, font, color) {
    const key = `${text}|${font}|${color}`;
    let sp = this.labels.get(key);
    if (sp) return sp;
    if (this.labels.size > 4 * this.store.robots.size + 64) this.labels.clear();
    const dpr = this.dpr;
    const m = this.measureCtx;
    m.font = font;
    const w = Math.ceil(m.measureText(text).width) + 4;
    const h = LABEL_H;
    const canvas = document.createElement('canvas');
    canvas.width = Math.ceil(w * dpr);
    canvas.height = Math.ceil(h * dpr);
    const ctx = canvas.getContext('2d');
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.font = font;
    ctx.fillStyle = color;
    ctx.textAlign = 'center';
    ctx.textBaseline = 'middle';
    ctx.fillText(text, w / 2, h / 2 + 0.5);
    sp = { canvas, w: canvas.width, h: canvas.height };
    this.labels.set(key, sp);
    return sp;
  }

  /**
   * The robots' labels, through a collision pass: the id above each robot (else below it)
   * and the odometry error (Δ) below it (else above it), each drawn only where its box
   * overlaps no box drawn before it, no overlay of hooks.keepClear (legend, scale bar), no
   * tick label or origin mark of the axes and no other robot's body, and lies inside the
   * canvas. The selected robot's labels come first, then the hovered robot's: each looks
   * for the nearest free spot around its place, so they are drawn (unless the robot is
   * buried under an overlay). Then, in display order, every other robot's id, then (small
   * fleets zoomed in, see showErr) their Δ. Where the fleet is dense or zoomed out,
   * labels thin out instead of piling up. Allocates nothing per robot.
   */
  drawLabels(ctx, robots, selectedId) {
    // Error labels for everyone while they fit (the collision pass drops those that do not
    // have room); always for the selected and the hovered robot.
    const showErr = this.scale >= 55 && robots.size <= 24;
    const hoverId = this.hoverId !== selectedId ? this.hoverId : null;
    this.labelCount = 0;
    this.labelFrames++;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    for (const id of [selectedId, hoverId]) {
      const r = id === null ? undefined : robots.get(id);
      if (!r) continue;
      this.placeLabel(ctx, r, 'id', true);
      if (r.truth) this.placeLabel(ctx, r, 'err', true);
    }
    const order = this.store.order;
    for (let pass = 0; pass < (showErr ? 2 : 1); pass++) {
      const kind = pass === 0 ? 'id' : 'err';
      for (let i = 0; i < order.length; i++) {
        const id = order[i];
        if (id === selectedId || id === hoverId) continue;
        const r = robots.get(id);
        if (r && (pass === 0 || r.truth)) this.placeLabel(ctx, r, kind, false);
      }
    }
  }

  /**
   * Places and draws one label of robot `r`: its id (`kind` `id`) or its odometry error
   * (`err`); `search`: look around its place for a free spot (the selected and the hovered
   * robot). See drawLabels. Returns whether it drew.
   */
  placeLabel(ctx, r, kind, search) {
    const p = r.pose;
    if (!p) return false;
    const sx = this.ox + p.x_m * this.scale;
    const sy = this.oy - p.y_m * this.scale;
    if (sx < -50 || sy < -50 || sx > this.w + 50 || sy > this.h + 50) return false;
    let text;
    let font;
    let color;
    if (kind === 'err') {
      const err = r.odomError();
      if (!Number.isFinite(err)) return false;
      text = `Δ ${(err * 100).toFixed(1)} cm`;
      font = ERR_FONT;
      color = GHOST_COLOR;
    } else {
      text = r.id;
      const sel = r.id === this.store.selectedId;
      font = sel ? SELECTED_ID_FONT : ID_FONT;
      color = sel ? '#e6f0ff' : r.state === 'offline' ? '#7d8895' : '#cdd6e0';
    }
    // The bitmap's size (see label()); the bitmap is made only once the label has a place.
    const dpr = this.dpr;
    const m = this.measureCtx;
    m.font = font;
    const w = Math.ceil((Math.ceil(m.measureText(text).width) + 4) * dpr) / dpr;
    const h = Math.ceil(LABEL_H * dpr) / dpr;
    // Its own side (the id above, the Δ below) and the other, clear of the selection halo
    // (7 px outside the footprint); else, in a dense fleet, 7 px closer, against the
    // footprint; else beyond the other side (a Δ over the id).
    const f = r.footprint() * this.scale;
    const above = sy - f - 8 - h;
    const below = sy + f + 8;
    const own = kind === 'id' ? above : below;
    const other = kind === 'id' ? below : above;
    const closer = kind === 'id' ? 7 : -7; // toward the robot from its own side
    const beyond = kind === 'id' ? other + h + 1 : other - h - 1;
    const left = sx - w / 2;
    const steps = search ? LABEL_SEARCH_STEPS : 0;
    // The places: its own side, tight against it, the other side, tight against it, beyond
    // it (k = 0); then, when searching, the two sides moved by k steps up, right, left and
    // down, nearest first.
    for (let k = 0; k <= steps; k++) {
      const d = k * LABEL_SEARCH_STEP_PX;
      for (let c = 0; c < (k === 0 ? 5 : 8); c++) {
        let x = left;
        let y;
        if (k === 0) {
          y = c === 0 ? own : c === 1 ? own + closer : c === 2 ? other : c === 3 ? other - closer : beyond;
        } else {
          y = c % 2 === 0 ? own : other;
          const dir = c >> 1; // 0 up, 1 right, 2 left, 3 down
          if (dir === 0) y -= d;
          else if (dir === 1) x += d;
          else if (dir === 2) x -= d;
          else y += d;
        }
        // Whole device pixels: the box is exactly where the bitmap lands.
        const bx = Math.round(x * dpr) / dpr;
        const by = Math.round(y * dpr) / dpr;
        if (!this.labelFits(r, search, bx, by, w, h)) continue;
        ctx.drawImage(this.label(text, font, color).canvas, Math.round(bx * dpr), Math.round(by * dpr));
        this.recordLabel(r.id, kind, bx, by, w, h);
        return true;
      }
    }
    return false;
  }

  /** Whether a label box of robot `r` at (x, y), w × h CSS px, is free (see drawLabels);
   * `search`: the label of the selected or hovered robot. */
  labelFits(r, search, x, y, w, h) {
    if (x < 0 || y < 0 || x + w > this.w || y + h > this.h) return false;
    for (const b of this.overlayRects) if (overlaps(b, x, y, w, h)) return false;
    for (const b of this.axisRects) if (overlaps(b, x, y, w, h)) return false;
    const boxes = this.labelBoxes;
    for (let i = 0; i < this.labelCount; i++) if (overlaps(boxes[i], x, y, w, h)) return false;
    // Bodies (the square inside each footprint): a label keeps off the other robots, so
    // that it cannot be taken for theirs; one moved by the search (the selected or hovered
    // robot's, highlighted) keeps off its own robot instead.
    const { ox, oy, scale } = this;
    for (const o of this.store.robots.values()) {
      if (!o.pose || (o === r) !== search) continue;
      const half = o.footprint() * scale * SQRT1_2;
      const cx = ox + o.pose.x_m * scale;
      const cy = oy - o.pose.y_m * scale;
      if (x < cx + half && cx - half < x + w && y < cy + half && cy - half < y + h) return false;
    }
    return true;
  }

  recordLabel(id, kind, x, y, w, h) {
    let b = this.labelBoxes[this.labelCount];
    if (!b) {
      b = { id: '', kind: '', x: 0, y: 0, w: 0, h: 0 };
      this.labelBoxes.push(b);
    }
    b.id = id;
    b.kind = kind;
    b.x = x;
    b.y = y;
    b.w = w;
    b.h = h;
    this.labelCount++;
  }

  /**
   * What the last frame's labels look like, for the browser test: the label boxes drawn
   * (`id`, `kind` `id` or `err`, `x`, `y`, `w`, `h`, CSS px in the canvas), the boxes they
   * keep clear of (`keepClear`, by `what`: `legend` and `scale`, the overlays; `tick`,
   * `origin-tick`, `origin-x`, `origin-y`, the axes' marks on screen), and `frame`, the
   * number of label passes drawn so far.
   */
  labelLayout() {
    const copy = (b) => ({ ...b });
    return {
      frame: this.labelFrames,
      labels: this.labelBoxes.slice(0, this.labelCount).map(copy),
      keepClear: [...this.overlayRects.map(copy), ...this.axisRects.map(copy)],
    };
  }

  drawTarget(ctx, x, y, heading, color, strong) {
    const [sx, sy] = this.toScreen(x, y);
    const rad = Math.max(6, 0.07 * this.scale);
    ctx.strokeStyle = color;
    ctx.fillStyle = color;
    ctx.lineWidth = strong ? 2 : 1.5;
    ctx.beginPath();
    ctx.arc(sx, sy, rad, 0, Math.PI * 2);
    ctx.stroke();
    ctx.beginPath();
    ctx.moveTo(sx - rad * 0.5, sy);
    ctx.lineTo(sx + rad * 0.5, sy);
    ctx.moveTo(sx, sy - rad * 0.5);
    ctx.lineTo(sx, sy + rad * 0.5);
    ctx.lineWidth = 1;
    ctx.stroke();
    // Heading tick: the front direction (−sin θ, cos θ) in F; screen y points down.
    const [fx, fy] = frontVector(heading);
    const tick = rad + Math.max(8, 0.12 * this.scale);
    const ex = sx + fx * tick;
    const ey = sy - fy * tick;
    ctx.lineWidth = strong ? 2.5 : 2;
    ctx.beginPath();
    ctx.moveTo(sx + fx * rad, sy - fy * rad);
    ctx.lineTo(ex, ey);
    ctx.stroke();
    const ang = Math.atan2(ey - sy, ex - sx);
    ctx.beginPath();
    ctx.moveTo(ex + 3 * Math.cos(ang), ey + 3 * Math.sin(ang));
    ctx.lineTo(ex - 6 * Math.cos(ang - 0.5), ey - 6 * Math.sin(ang - 0.5));
    ctx.lineTo(ex - 6 * Math.cos(ang + 0.5), ey - 6 * Math.sin(ang + 0.5));
    ctx.closePath();
    ctx.fill();
  }
}
