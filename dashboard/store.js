// The state store. WebSocket/REST handlers only write here; the render loop reads.
//
// Everything that grows with time is a fixed-size ring buffer, so memory stays flat.

/** Trail points kept per robot (floor-frame x, y). */
export const TRAIL_CAP = 300;
/** A new trail point is recorded once the robot moved this far from the last one, m. */
export const TRAIL_STEP_M = 0.01;
/** Plot window, ms. */
export const HISTORY_WINDOW_MS = 30_000;
/** Plot samples kept per robot: 30 s at 40 Hz plus margin. */
export const HISTORY_CAP = 1500;
/** Minimum spacing of plot samples, ms (poses arrive every ~25 ms). */
const HISTORY_MIN_DT_MS = 20;

export const DEFAULT_CENTER_TO_WHEEL_M = 0.2;
export const DEFAULT_WHEEL_DIAMETER_M = 0.1016;
/** The default robot's footprint radius, m (the coordinator's default too). */
export const DEFAULT_FOOTPRINT_RADIUS_M = 0.23;
/** How long a contact flashes on the map, ms. */
export const FLASH_MS = 1000;
/** Contact flashes kept (a ring buffer: the oldest is overwritten). */
export const FLASH_CAP = 16;
/** The two robots of a contact both report it: a report this close in time (ms) and space
 * (m) to the other robot's is the same contact, and flashes once. */
const PAIR_WINDOW_MS = 500;
const PAIR_DISTANCE_M = 0.1;

const TERMINAL_GOAL_STATES = new Set(['succeeded', 'aborted', 'canceled', 'preempted']);

/** Order of a goal's life cycle: accepted, active, then one of the terminal states. */
function goalStage(state) {
  return state === 'accepted' ? 0 : state === 'active' ? 1 : 2;
}

/** Mission states that still drive (or may resume driving) their robot. */
const RUNNING_MISSION_STATES = new Set(['accepted', 'active', 'paused']);
const TERMINAL_MISSION_STATES = new Set(['succeeded', 'aborted', 'canceled', 'preempted']);
/** Missions kept: the coordinator lists the last 256 ended ones plus the open ones. */
export const MISSION_CAP = 400;

export function missionIsRunning(m) {
  return !!m && RUNNING_MISSION_STATES.has(m.state);
}

export function missionIsTerminal(m) {
  return !!m && TERMINAL_MISSION_STATES.has(m.state);
}

export function goalIsActive(goal) {
  return !!goal && !TERMINAL_GOAL_STATES.has(goal.state);
}

/** Wraps an angle into (−π, π]. */
export function wrapAngle(a) {
  const twoPi = 2 * Math.PI;
  let r = a % twoPi;
  if (r <= -Math.PI) r += twoPi;
  else if (r > Math.PI) r -= twoPi;
  return r;
}

/** Natural order for robot ids: r2 before r10. */
export const compareIds = (a, b) => a.localeCompare(b, 'en', { numeric: true });

export class RobotEntry {
  constructor(id) {
    this.id = id;
    this.state = 'online';
    this.lastSeenMs = null; // coordinator clock
    this.pose = null;
    this.truth = null;
    this.status = null;
    this.goal = null;
    this.goalReceivedAt = 0; // performance.now() of the last goal message
    this.poseReceivedAt = 0; // performance.now() of the last pose
    /** Footprint radius from the coordinator's view (until the robot's status says), m. */
    this.viewFootprintM = NaN;
    /** Collision avoidance is holding the robot back. */
    this.heldBack = false;
    /** Contacts the robot reported since the coordinator started. */
    this.contacts = 0;
    /** The latest contact: {with ('robot', 'wall' or 'obstacle'), other (a robot id),
     * obstacle (its name), cell (it was an occupied cell of the map), speed, at
     * (performance.now())}, or null. */
    this.lastContact = null;
    /** The planned route ahead of the robot, ending at its target: a flat Float64Array of
     * x, y pairs (floor frame, m), or null when it drives straight or is idle. */
    this.route = null;

    this.trail = new Float32Array(TRAIL_CAP * 2);
    this.trailHead = 0; // next write index
    this.trailLen = 0;

    this.histT = new Float64Array(HISTORY_CAP); // performance.now() ms
    this.histSpeed = new Float32Array(HISTORY_CAP); // m/s
    this.histHeadingErr = new Float32Array(HISTORY_CAP); // rad, NaN without an active goal
    this.histOdomErr = new Float32Array(HISTORY_CAP); // m, NaN without truth
    this.histHead = 0;
    this.histLen = 0;
  }

  centerToWheel() {
    const r = this.status?.config?.center_to_wheel_m;
    return Number.isFinite(r) && r > 0 ? r : DEFAULT_CENTER_TO_WHEEL_M;
  }

  /** Footprint radius, m: the robot's own (its status config), else the coordinator's
   * view, else the default robot's. */
  footprint() {
    const f = this.status?.config?.footprint_radius_m;
    if (Number.isFinite(f) && f > 0) return f;
    return Number.isFinite(this.viewFootprintM) && this.viewFootprintM > 0 ? this.viewFootprintM : DEFAULT_FOOTPRINT_RADIUS_M;
  }

  wheelDiameter() {
    const d = this.status?.config?.wheel_diameter_m;
    return Number.isFinite(d) && d > 0 ? d : DEFAULT_WHEEL_DIAMETER_M;
  }

  speed() {
    return this.pose ? Math.hypot(this.pose.vx_m_per_s, this.pose.vy_m_per_s) : NaN;
  }

  /** |pose − truth| in m, NaN if either is missing. */
  odomError() {
    if (!this.pose || !this.truth) return NaN;
    return Math.hypot(this.pose.x_m - this.truth.x_m, this.pose.y_m - this.truth.y_m);
  }

  /**
   * Heading error target − current, wrapped, rad; NaN without an active goal. The goal's
   * own `heading_error_rad` is used when it is at least as recent as the latest pose;
   * otherwise (the usual case: poses arrive at loop rate, goal updates less often) it is
   * computed from the latest pose, so the plot does not step.
   */
  headingError() {
    const g = this.goal;
    if (!goalIsActive(g)) return NaN;
    const own = Number.isFinite(g.heading_error_rad);
    if (own && (!this.pose || this.goalReceivedAt >= this.poseReceivedAt)) return g.heading_error_rad;
    if (!this.pose || !g.goal || !Number.isFinite(g.goal.heading_rad)) return own ? g.heading_error_rad : NaN;
    return wrapAngle(g.goal.heading_rad - this.pose.heading_rad);
  }

  pushTrail(x, y) {
    if (this.trailLen > 0) {
      const last = ((this.trailHead - 1 + TRAIL_CAP) % TRAIL_CAP) * 2;
      if (Math.hypot(x - this.trail[last], y - this.trail[last + 1]) < TRAIL_STEP_M) return;
    }
    this.trail[this.trailHead * 2] = x;
    this.trail[this.trailHead * 2 + 1] = y;
    this.trailHead = (this.trailHead + 1) % TRAIL_CAP;
    if (this.trailLen < TRAIL_CAP) this.trailLen++;
  }

  sampleHistory(now) {
    if (this.histLen > 0) {
      const last = (this.histHead - 1 + HISTORY_CAP) % HISTORY_CAP;
      if (now - this.histT[last] < HISTORY_MIN_DT_MS) return;
    }
    const i = this.histHead;
    this.histT[i] = now;
    this.histSpeed[i] = this.speed();
    this.histHeadingErr[i] = this.headingError();
    this.histOdomErr[i] = this.odomError();
    this.histHead = (i + 1) % HISTORY_CAP;
    if (this.histLen < HISTORY_CAP) this.histLen++;
  }
}

/**
 * A route as the coordinator sends it (`[[x, y], …]`), as a flat Float64Array of x, y
 * pairs; null when absent, empty or not a list of finite points.
 */
export function parseRoute(route) {
  if (!Array.isArray(route) || route.length === 0) return null;
  const flat = new Float64Array(route.length * 2);
  for (let i = 0; i < route.length; i++) {
    const p = route[i];
    if (!Array.isArray(p) || !Number.isFinite(p[0]) || !Number.isFinite(p[1])) return null;
    flat[2 * i] = p[0];
    flat[2 * i + 1] = p[1];
  }
  return flat;
}

function sameRoute(a, b) {
  if (a === b) return true;
  if (!a || !b || a.length !== b.length) return false;
  for (let i = 0; i < a.length; i++) if (a[i] !== b[i]) return false;
  return true;
}

/** A polygon of the site (`[[x, y], …]`, three vertices or more, all finite), or null. */
function parsePolygon(points) {
  if (!Array.isArray(points) || points.length < 3) return null;
  const flat = parseRoute(points);
  return flat && flat.length >= 6 ? flat : null;
}

/**
 * `GET /api/site`'s `SiteView` checked and made ready to draw: each obstacle and zone as
 * `{name, points (flat Float64Array), minX, minY, maxX, maxY}` (speed zones with `limit`,
 * m/s), and the grid decoded from its runs into one Int8Array, row 0 at y = 0 (`null`
 * without one, or when its runs do not add up). Null when the view is not a site.
 */
export function parseSite(view) {
  if (!view || typeof view !== 'object' || !(view.width_m > 0) || !(view.height_m > 0)) return null;
  const areas = (list, withLimit) => {
    const out = [];
    for (const a of Array.isArray(list) ? list : []) {
      const points = a && parsePolygon(a.polygon);
      if (!points || typeof a.name !== 'string') continue;
      let minX = Infinity;
      let minY = Infinity;
      let maxX = -Infinity;
      let maxY = -Infinity;
      for (let i = 0; i < points.length; i += 2) {
        minX = Math.min(minX, points[i]);
        maxX = Math.max(maxX, points[i]);
        minY = Math.min(minY, points[i + 1]);
        maxY = Math.max(maxY, points[i + 1]);
      }
      const area = { name: a.name, points, minX, minY, maxX, maxY };
      if (withLimit) {
        if (!Number.isFinite(a.max_speed_m_per_s)) continue;
        area.limit = a.max_speed_m_per_s;
      }
      out.push(area);
    }
    return out;
  };
  let grid = null;
  const g = view.grid;
  if (g && g.width > 0 && g.height > 0 && g.resolution_m > 0 && Array.isArray(g.runs)
      && Array.isArray(g.origin_m) && Number.isFinite(g.origin_m[0]) && Number.isFinite(g.origin_m[1])) {
    const total = g.width * g.height;
    const cells = new Int8Array(total);
    let at = 0;
    let ok = true;
    for (const run of g.runs) {
      const [value, count] = Array.isArray(run) ? run : [];
      if (!Number.isInteger(value) || !Number.isInteger(count) || count < 0 || at + count > total) {
        ok = false;
        break;
      }
      cells.fill(value, at, at + count);
      at += count;
    }
    if (ok && at === total) {
      grid = { width: g.width, height: g.height, resolution_m: g.resolution_m, origin_m: [g.origin_m[0], g.origin_m[1]], cells };
    } else {
      console.warn(`the site's grid (${g.width} × ${g.height}) does not decode: its runs do not add up`);
    }
  }
  return {
    name: typeof view.name === 'string' ? view.name : '',
    width_m: view.width_m,
    height_m: view.height_m,
    obstacles: areas(view.obstacles, false),
    keepout: areas(view.keepout, false),
    speedZones: areas(view.speed_zones, true),
    grid,
  };
}

/** Whether the floor point lies inside the flat polygon `points` (crossing number). */
export function insidePolygon(points, x, y) {
  let inside = false;
  const n = points.length;
  for (let i = 0, j = n - 2; i < n; j = i, i += 2) {
    const xi = points[i];
    const yi = points[i + 1];
    const xj = points[j];
    const yj = points[j + 1];
    if ((yi > y) !== (yj > y) && x < xi + ((y - yi) / (yj - yi)) * (xj - xi)) inside = !inside;
  }
  return inside;
}

/** The distance from the floor point to the flat polygon's outline, m. */
export function polygonEdgeDistance(points, x, y) {
  let best = Infinity;
  const n = points.length;
  for (let i = 0, j = n - 2; i < n; j = i, i += 2) {
    const ax = points[j];
    const ay = points[j + 1];
    const dx = points[i] - ax;
    const dy = points[i + 1] - ay;
    const len2 = dx * dx + dy * dy;
    const t = len2 > 0 ? Math.max(0, Math.min(1, ((x - ax) * dx + (y - ay) * dy) / len2)) : 0;
    best = Math.min(best, Math.hypot(x - ax - t * dx, y - ay - t * dy));
  }
  return best;
}

/** Tiny event emitter for the few things the DOM reacts to immediately. */
class Emitter {
  constructor() { this.handlers = new Map(); }
  on(name, fn) {
    if (!this.handlers.has(name)) this.handlers.set(name, []);
    this.handlers.get(name).push(fn);
  }
  emit(name, ...args) {
    for (const fn of this.handlers.get(name) ?? []) fn(...args);
  }
}

/**
 * The recent contacts, for the map's flashes: a fixed ring buffer of FLASH_CAP entries in
 * typed arrays (plus two id arrays), so a burst of contacts never grows memory. Times are
 * this page's performance.now() at arrival: a robot's own stamp is another host's clock.
 */
export class ContactFlashes {
  constructor() {
    this.at = new Float64Array(FLASH_CAP).fill(-Infinity);
    this.x = new Float64Array(FLASH_CAP);
    this.y = new Float64Array(FLASH_CAP);
    this.wall = new Uint8Array(FLASH_CAP);
    this.robot = new Array(FLASH_CAP).fill(null);
    this.other = new Array(FLASH_CAP).fill(null);
    this.head = 0; // next write index
    /** performance.now() until which some flash is still showing. */
    this.activeUntil = -Infinity;
    /** Flashes recorded since the page loaded (pair reports counted once). */
    this.total = 0;
  }

  /** Records a contact at `now`; false when it is the other robot's report of one already
   * recorded. */
  push(now, x, y, robot, other) {
    if (other !== null) {
      for (let i = 0; i < FLASH_CAP; i++) {
        if (now - this.at[i] <= PAIR_WINDOW_MS && this.robot[i] === other && this.other[i] === robot
            && Math.hypot(this.x[i] - x, this.y[i] - y) <= PAIR_DISTANCE_M) {
          return false;
        }
      }
    }
    const i = this.head;
    this.at[i] = now;
    this.x[i] = x;
    this.y[i] = y;
    this.wall[i] = other === null ? 1 : 0;
    this.robot[i] = robot;
    this.other[i] = other;
    this.head = (i + 1) % FLASH_CAP;
    this.activeUntil = now + FLASH_MS;
    this.total++;
    return true;
  }
}

export class Store extends Emitter {
  constructor() {
    super();
    /** @type {Map<string, RobotEntry>} */
    this.robots = new Map();
    /** Robot ids in display order. */
    this.order = [];
    /** The field's bounds: the site's (`GET /api/site`) once it is known, else the
     * snapshot's `field` (a coordinator without the site endpoint). */
    this.field = { width_m: 3.66, height_m: 3.66 };
    /** The site (parseSite of `GET /api/site`), or null before it is known. */
    this.site = null;
    this.siteKey = '';
    this.estopEngaged = null; // null = not known yet
    this.loopPeriodS = 0.025;
    this.clockOffsetMs = 0; // coordinator clock − local clock
    this.haveSnapshot = false;
    this.connection = 'connecting';
    this.selectedId = null;
    /** Ids of the robots collision avoidance holds back. */
    this.heldBack = new Set();
    /** Recent contacts, for the map's flashes. */
    this.flashes = new ContactFlashes();
    /** Missions by id (`MissionStatus` from `GET /api/missions` and `mission` events). */
    this.missions = new Map();
    /** Bumped when a mission changes (the missions panel re-renders). */
    this.missionsVersion = 0;
    /** Bumped on every data change (the map redraws when it moves). */
    this.version = 0;
    /** Bumped when robots are added or removed (the table re-orders rows). */
    this.structureVersion = 0;
  }

  serverNow() {
    return Date.now() + this.clockOffsetMs;
  }

  ensureRobot(id) {
    let r = this.robots.get(id);
    if (!r) {
      r = new RobotEntry(id);
      this.robots.set(id, r);
      this.order.push(id);
      this.order.sort(compareIds);
      this.structureVersion++;
    }
    return r;
  }

  applySnapshot(fleet) {
    if (!fleet || !Array.isArray(fleet.robots)) return;
    const now = performance.now();
    if (!this.site && fleet.field && fleet.field.width_m > 0 && fleet.field.height_m > 0) {
      this.setField(fleet.field.width_m, fleet.field.height_m);
    }
    if (Number.isFinite(fleet.server_time_ms)) this.clockOffsetMs = fleet.server_time_ms - Date.now();
    if (Number.isFinite(fleet.loop_period_s) && fleet.loop_period_s > 0) this.loopPeriodS = fleet.loop_period_s;

    const seen = new Set();
    for (const view of fleet.robots) {
      if (!view || typeof view.robot_id !== 'string') continue;
      seen.add(view.robot_id);
      // Histories of robots that remain are kept: a resync replaces state, not the past.
      const r = this.ensureRobot(view.robot_id);
      r.state = view.state ?? 'online';
      r.lastSeenMs = view.last_seen_ms ?? null;
      r.pose = view.pose ?? null;
      r.truth = view.truth ?? null;
      r.status = view.status ?? null;
      r.goal = view.goal ?? null;
      r.viewFootprintM = Number.isFinite(view.footprint_radius_m) ? view.footprint_radius_m : NaN;
      r.route = parseRoute(view.route);
      this.setHeldBack(r, view.held_back === true);
      if (Number.isFinite(view.contacts) && view.contacts >= 0) r.contacts = view.contacts;
      r.goalReceivedAt = now;
      r.poseReceivedAt = now;
      if (r.pose) {
        r.pushTrail(r.pose.x_m, r.pose.y_m);
        r.sampleHistory(now);
      }
    }
    for (const id of [...this.robots.keys()]) {
      if (!seen.has(id)) {
        this.robots.delete(id);
        this.heldBack.delete(id);
      }
    }
    if (this.order.length !== this.robots.size) {
      this.order = [...this.robots.keys()].sort(compareIds);
      this.structureVersion++;
    }
    if (this.selectedId !== null && !this.robots.has(this.selectedId)) this.select(null);
    this.haveSnapshot = true;
    this.version++;
    this.setEstop(!!fleet.estop_engaged);
    this.emit('snapshot');
  }

  setField(width_m, height_m) {
    if (width_m === this.field.width_m && height_m === this.field.height_m) return;
    this.field = { width_m, height_m };
    this.version++;
    this.emit('field');
  }

  /**
   * The site (`GET /api/site`'s `SiteView`): its bounds become the field's, and the map
   * draws its grid, obstacles and zones. The same site again (a reconnect) changes nothing.
   * Returns false when `view` is not a site.
   */
  applySite(view) {
    const key = JSON.stringify(view);
    if (key === this.siteKey) return true;
    const site = parseSite(view);
    if (!site) return false;
    this.siteKey = key;
    this.site = site;
    this.setField(site.width_m, site.height_m);
    this.version++;
    this.emit('site', site);
    return true;
  }

  /** The robot's planned route changed (`route` event; an empty list: no route). */
  applyRoute(id, route) {
    if (typeof id !== 'string') return;
    const r = this.ensureRobot(id);
    const next = parseRoute(route);
    if (sameRoute(next, r.route)) return;
    r.route = next;
    this.version++;
  }

  applyPoses(poses, truths) {
    const now = performance.now();
    const seenAt = this.serverNow();
    const touched = [];
    if (Array.isArray(poses)) {
      for (const p of poses) {
        if (!p || typeof p.robot_id !== 'string') continue;
        const r = this.ensureRobot(p.robot_id);
        r.pose = p;
        r.poseReceivedAt = now;
        r.lastSeenMs = seenAt;
        r.pushTrail(p.x_m, p.y_m);
        touched.push(r);
      }
    }
    if (Array.isArray(truths)) {
      for (const t of truths) {
        if (!t || typeof t.robot_id !== 'string') continue;
        const r = this.ensureRobot(t.robot_id);
        r.truth = t;
        if (!r.pose) touched.push(r);
      }
    }
    for (const r of touched) if (r.pose) r.sampleHistory(now);
    this.version++;
  }

  applyStatus(status) {
    if (!status || typeof status.robot_id !== 'string') return;
    const r = this.ensureRobot(status.robot_id);
    const prev = r.status;
    r.status = status;
    r.lastSeenMs = this.serverNow();
    // The map shows only the slip flag and the geometry of a status: redraw for those.
    if (!prev || prev.slip_detected !== status.slip_detected
        || prev.config?.center_to_wheel_m !== status.config?.center_to_wheel_m
        || prev.config?.wheel_diameter_m !== status.config?.wheel_diameter_m
        || prev.config?.footprint_radius_m !== status.config?.footprint_radius_m) {
      this.version++;
    }
  }

  applyRobotState(id, state, lastSeenMs) {
    if (typeof id !== 'string') return;
    const r = this.ensureRobot(id);
    r.state = state;
    if (lastSeenMs !== undefined) r.lastSeenMs = lastSeenMs;
    this.version++;
    this.emit('robot_state', id);
  }

  applyGoal(goal) {
    if (!goal || typeof goal.robot_id !== 'string') return;
    const r = this.ensureRobot(goal.robot_id);
    // An update of an older goal (e.g. the preempted one) must not hide the newer goal.
    if (r.goal && Number.isFinite(r.goal.goal_id) && goal.goal_id < r.goal.goal_id) return;
    // Nor may a late copy of the same goal move it back: the POST reply ("accepted") can
    // land after the WebSocket already said "active", and no event follows until it ends.
    if (r.goal && goal.goal_id === r.goal.goal_id && goalStage(goal.state) < goalStage(r.goal.state)) return;
    r.goal = goal;
    r.goalReceivedAt = performance.now();
    this.version++;
    this.emit('goal', goal);
  }

  /**
   * A contact a robot reported: counted for it (as the coordinator counts it) and, unless
   * its pair's report is already there, flashed at the contact point.
   */
  applyContact(contact) {
    if (!contact || typeof contact.robot_id !== 'string') return;
    const now = performance.now();
    const r = this.ensureRobot(contact.robot_id);
    r.contacts++;
    const other = contact.with === 'robot' && typeof contact.other_robot_id === 'string' ? contact.other_robot_id : null;
    const withObstacle = other === null && contact.with === 'obstacle';
    const obstacle = withObstacle && typeof contact.obstacle === 'string' ? contact.obstacle : null;
    const speed = Number.isFinite(contact.relative_speed_m_per_s) ? contact.relative_speed_m_per_s : NaN;
    // The occupancy grid's cells are named `grid` (unless a polygon of the site is).
    const cell = obstacle === 'grid' && !!this.site?.grid && !this.site.obstacles.some((a) => a.name === 'grid');
    r.lastContact = { with: other !== null ? 'robot' : withObstacle ? 'obstacle' : 'wall', other, obstacle, cell, speed, at: now };
    if (Number.isFinite(contact.x_m) && Number.isFinite(contact.y_m)) {
      this.flashes.push(now, contact.x_m, contact.y_m, r.id, other);
    }
    this.version++;
    this.emit('contact', r.id);
  }

  /** Collision avoidance started (`held` true) or stopped holding a robot back. */
  applyHeldBack(id, held) {
    if (typeof id !== 'string') return;
    const r = this.ensureRobot(id);
    if (this.setHeldBack(r, held === true)) this.version++;
  }

  setHeldBack(r, held) {
    if (r.heldBack === held) return false;
    r.heldBack = held;
    if (held) this.heldBack.add(r.id);
    else this.heldBack.delete(r.id);
    this.emit('held_back', r.id);
    return true;
  }

  /** An offline robot was removed from the fleet (`DELETE /api/robots/{id}`). */
  removeRobot(id) {
    if (typeof id !== 'string' || !this.robots.has(id)) return;
    this.robots.delete(id);
    this.heldBack.delete(id);
    this.order = this.order.filter((other) => other !== id);
    this.structureVersion++;
    this.version++;
    if (this.selectedId === id) this.select(null);
    this.emit('robot_removed', id);
  }

  setEstop(engaged) {
    if (this.estopEngaged === engaged) return;
    this.estopEngaged = engaged;
    this.version++;
    this.emit('estop', engaged);
  }

  setConnection(state) {
    if (this.connection === state) return;
    this.connection = state;
    this.emit('connection', state);
  }

  select(id) {
    const next = id !== null && this.robots.has(id) ? id : null;
    if (next === this.selectedId) return;
    const prev = this.selectedId;
    this.selectedId = next;
    this.version++;
    this.emit('select', next, prev);
  }

  selected() {
    return this.selectedId === null ? null : this.robots.get(this.selectedId) ?? null;
  }

  /** One mission's status (a `mission` event or a REST reply). An older copy (by
   * `updated_ms`, then `mission_update_id`) than the one kept is ignored. */
  applyMission(m) {
    if (!m || typeof m.mission_id !== 'number') return;
    const old = this.missions.get(m.mission_id);
    if (old && (old.updated_ms > m.updated_ms
        || (old.updated_ms === m.updated_ms && old.mission_update_id > m.mission_update_id)
        || (missionIsTerminal(old) && !missionIsTerminal(m)))) return;
    this.missions.set(m.mission_id, m);
    this.trimMissions();
    this.missionsVersion++;
    this.version++;
    this.emit('mission', m);
  }

  /** The whole list (`GET /api/missions`): replaces what is kept, but keeps a newer copy
   * that an event brought while the request was in flight. */
  applyMissions(list) {
    if (!Array.isArray(list)) return;
    const next = new Map();
    for (const m of list) {
      if (!m || typeof m.mission_id !== 'number') continue;
      const old = this.missions.get(m.mission_id);
      next.set(m.mission_id, old && old.updated_ms > m.updated_ms ? old : m);
    }
    this.missions = next;
    this.trimMissions();
    this.missionsVersion++;
    this.version++;
    this.emit('mission', null);
  }

  trimMissions() {
    if (this.missions.size <= MISSION_CAP) return;
    const ended = [...this.missions.values()].filter(missionIsTerminal)
      .sort((a, b) => a.updated_ms - b.updated_ms);
    for (const m of ended) {
      if (this.missions.size <= MISSION_CAP) break;
      this.missions.delete(m.mission_id);
    }
  }

  /** The robot's current mission, else its last one (the highest id), or null. */
  missionOf(robotId) {
    let running = null;
    let last = null;
    for (const m of this.missions.values()) {
      if (m.robot_id !== robotId) continue;
      if (missionIsRunning(m) && (!running || m.mission_id > running.mission_id)) running = m;
      if (!last || m.mission_id > last.mission_id) last = m;
    }
    return running ?? last;
  }
}
