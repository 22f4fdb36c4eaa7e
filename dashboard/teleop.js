// Keyboard teleop of the selected robot, robot frame: W/↑ front (+Y), S/↓ back, A/← left
// (−X), D/→ right (+X), Q counter-clockwise (+ω), E clockwise. While keys are held a
// `velocity` message goes over the WebSocket every 100 ms; when they are released (or the
// window loses focus) one zero-velocity message is sent and sending stops.
//
// The coordinator passes teleop through collision avoidance like a goal: a command that
// would drive the robot into another one (or the wall) is cut, and the robot's `held_back`
// (a WebSocket event) says so; the page shows it beside the keys (`#teleop-state`).
// `robotId` is the robot being driven, null when no key is held.

const PERIOD_MS = 100;
const TTL_MS = 250;
const SPEED_M_PER_S = 0.3;
const OMEGA_RAD_PER_S = 1.5;

const KEY_ACTIONS = {
  KeyW: 'fwd', ArrowUp: 'fwd', w: 'fwd',
  KeyS: 'back', ArrowDown: 'back', s: 'back',
  KeyA: 'left', ArrowLeft: 'left', a: 'left',
  KeyD: 'right', ArrowRight: 'right', d: 'right',
  KeyQ: 'ccw', q: 'ccw',
  KeyE: 'cw', e: 'cw',
};

function isTyping(target) {
  if (!target || !(target instanceof Element)) return false;
  if (target.isContentEditable) return true;
  const tag = target.tagName;
  return tag === 'INPUT' || tag === 'TEXTAREA' || tag === 'SELECT' || !!target.closest('dialog[open]');
}

export class Teleop {
  /**
   * @param {import('./store.js').Store} store
   * @param {{send: (obj: object) => boolean}} socket
   * @param {{onInfo: (text: string) => void, onChange: (active: Set<string>) => void}} hooks
   */
  constructor(store, socket, hooks) {
    this.store = store;
    this.socket = socket;
    this.hooks = hooks;
    this.held = new Map(); // key code -> action
    this.timer = 0;
    this.robotId = null; // robot being driven
    this.warned = false;

    window.addEventListener('keydown', (ev) => this.onKeyDown(ev));
    window.addEventListener('keyup', (ev) => this.onKeyUp(ev));
    window.addEventListener('blur', () => this.stop());
    document.addEventListener('visibilitychange', () => {
      if (document.visibilityState !== 'visible') this.stop();
    });
    store.on('select', () => this.stop());
  }

  actionOf(ev) {
    return KEY_ACTIONS[ev.code] ?? KEY_ACTIONS[ev.key] ?? KEY_ACTIONS[ev.key?.toLowerCase?.()] ?? null;
  }

  onKeyDown(ev) {
    if (ev.ctrlKey || ev.metaKey || ev.altKey || isTyping(ev.target)) return;
    const action = this.actionOf(ev);
    if (!action) return;
    const robot = this.store.selected();
    if (!robot) return;
    ev.preventDefault(); // arrows would scroll the page
    const id = ev.code || ev.key;
    if (this.held.has(id)) return; // auto-repeat
    this.held.set(id, action);
    if (!this.timer) {
      this.robotId = robot.id;
      this.warned = false;
      this.tick();
      this.timer = setInterval(() => this.tick(), PERIOD_MS);
    }
    this.hooks.onChange(this.actions());
  }

  onKeyUp(ev) {
    const id = ev.code || ev.key;
    if (!this.held.delete(id)) {
      // A key pressed as 'a' and released with another code: match by action.
      const action = this.actionOf(ev);
      for (const [k, a] of this.held) if (a === action) this.held.delete(k);
    }
    this.hooks.onChange(this.actions());
    if (this.held.size === 0) this.stop();
    else this.tick();
  }

  actions() {
    return new Set(this.held.values());
  }

  command() {
    const a = this.actions();
    let vx = (a.has('right') ? 1 : 0) - (a.has('left') ? 1 : 0);
    let vy = (a.has('fwd') ? 1 : 0) - (a.has('back') ? 1 : 0);
    const w = (a.has('ccw') ? 1 : 0) - (a.has('cw') ? 1 : 0);
    const cfg = this.store.robots.get(this.robotId)?.status?.config;
    const vmax = Math.min(SPEED_M_PER_S, cfg?.max_speed_m_per_s ?? Infinity);
    const wmax = Math.min(OMEGA_RAD_PER_S, cfg?.max_omega_rad_per_s ?? Infinity);
    const norm = Math.hypot(vx, vy);
    if (norm > 0) {
      vx = (vx / norm) * vmax;
      vy = (vy / norm) * vmax;
    }
    return { vx, vy, omega: w * wmax };
  }

  message(vx, vy, omega) {
    return {
      type: 'velocity',
      robot_id: this.robotId,
      frame: 'robot',
      vx_m_per_s: vx,
      vy_m_per_s: vy,
      omega_rad_per_s: omega,
      ttl_ms: TTL_MS,
    };
  }

  tick() {
    if (this.robotId === null) return;
    const { vx, vy, omega } = this.command();
    if (!this.socket.send(this.message(vx, vy, omega)) && !this.warned) {
      this.warned = true;
      this.hooks.onInfo('Teleop needs the live connection, which is down; the robot is not being driven.');
    }
  }

  /** Releases everything: one zero-velocity message, then silence. */
  stop() {
    const wasActive = this.timer !== 0;
    clearInterval(this.timer);
    this.timer = 0;
    this.held.clear();
    if (wasActive && this.robotId !== null) this.socket.send(this.message(0, 0, 0));
    this.robotId = null;
    this.hooks.onChange(this.actions());
  }
}
