// The robot table: one <tr data-robot-id> per robot, keyed by id, cells updated in place
// (textContent only when it changed). Called at most ~10 Hz by the app loop.
// Cells hold compact texts of bounded length, so that the fixed columns fit a laptop's
// side panel (1400 px wide window) without clipping or scrolling; the long forms (goal
// reasons, state with its age in words, which e-stops) are in the cells' tooltips.

import { goalIsActive, wrapAngle } from './store.js';

const COLUMNS = ['id', 'x', 'y', 'heading', 'speed', 'state', 'goal', 'avoid', 'contacts', 'slip', 'watchdog', 'estop', 'odom'];

const DASH = '—';

export function fmtNum(v, digits) {
  return Number.isFinite(v) ? v.toFixed(digits) : DASH;
}

export function fmtDeg(rad) {
  if (!Number.isFinite(rad)) return DASH;
  let d = (wrapAngle(rad) * 180) / Math.PI;
  if (Math.abs(d) < 0.05) d = 0;
  return d.toFixed(1);
}

export function fmtAge(ms) {
  if (!Number.isFinite(ms)) return 'never';
  const s = Math.max(0, ms / 1000);
  if (s < 1) return 'just now';
  if (s < 60) return `${Math.floor(s)} s ago`;
  if (s < 3600) return `${Math.floor(s / 60)} min ago`;
  if (s < 86400) return `${Math.floor(s / 3600)} h ago`;
  return `${Math.floor(s / 86400)} d ago`;
}

/** Compact age for a table cell: `3s`, `12m`, `5h`, `2d`. */
export function fmtAgeShort(ms) {
  if (!Number.isFinite(ms)) return '';
  const s = Math.max(0, ms / 1000);
  if (s < 60) return `${Math.floor(s)}s`;
  if (s < 3600) return `${Math.floor(s / 60)}m`;
  if (s < 86400) return `${Math.floor(s / 3600)}h`;
  return `${Math.floor(s / 86400)}d`;
}

/** The state cell: `online`, or `stale 3s` / `offline 12m` (since last seen). */
export function stateShort(r, serverNow) {
  if (r.state === 'online') return 'online';
  const age = r.lastSeenMs === null ? NaN : serverNow - r.lastSeenMs;
  const short = fmtAgeShort(age);
  return short ? `${r.state} ${short}` : r.state;
}

export function stateText(r, serverNow) {
  if (r.state === 'online') return 'online';
  const age = r.lastSeenMs === null ? NaN : serverNow - r.lastSeenMs;
  return `${r.state} · ${fmtAge(age)}`;
}

/** Goal state and reason ("aborted: timeout"); with the distance when `withDistance`. */
export function goalText(goal, withDistance = false) {
  if (!goal) return DASH;
  let text = goal.state;
  if (withDistance && goalIsActive(goal) && Number.isFinite(goal.distance_m)) text += ` · ${goal.distance_m.toFixed(2)} m`;
  if (goal.reason) text += `: ${goal.reason}`;
  return text;
}

/** What a contact (RobotEntry.lastContact) was with, and how fast: `obstacle shelf-A1 at
 * 0.12 m/s`, `the map` (an occupied cell), `the wall`, `r2 at 0.30 m/s`. */
export function contactWhat(c) {
  const what = c.with === 'wall' ? 'the wall'
    : c.with === 'obstacle' ? (c.cell ? 'the map' : c.obstacle ? `obstacle ${c.obstacle}` : 'an obstacle')
    : c.other ?? 'a robot';
  const speed = Number.isFinite(c.speed) ? ` at ${c.speed.toFixed(2)} m/s` : '';
  return `${what}${speed}`;
}

/** The avoidance cell: `held back` while collision avoidance holds the robot back. */
export function avoidText(r) {
  return r.heldBack ? 'held back' : 'clear';
}

/** The e-stop cell: `off`, `fleet`, `robot` or `both` (see estopText). */
export function estopShort(status) {
  const text = estopText(status);
  return text === 'fleet+robot' ? 'both' : text;
}

/** The odometry error cell, cm: one decimal below 100 cm, whole centimetres above. */
export function fmtOdomCm(errM) {
  if (!Number.isFinite(errM)) return DASH;
  const cm = errM * 100;
  return cm < 99.95 ? cm.toFixed(1) : cm.toFixed(0);
}

export function estopText(status) {
  if (!status || !status.estop) return DASH;
  const { fleet, robot } = status.estop;
  if (fleet && robot) return 'fleet+robot';
  if (fleet) return 'fleet';
  if (robot) return 'robot';
  return 'off';
}

export class RobotTable {
  /**
   * @param {HTMLTableElement} table
   * @param {import('./store.js').Store} store
   */
  constructor(table, store) {
    this.table = table;
    this.tbody = table.tBodies[0];
    this.store = store;
    this.rows = new Map(); // id -> {tr, cells, values, cls}
    this.structureVersion = -1;
    this.selectedId = null;
    this.empty = null;
    this.cursor = 0; // round-robin position for rows outside the viewport
    this.dirty = new Set(); // rows to refresh on the next update wherever they are

    this.tbody.addEventListener('click', (ev) => {
      const tr = ev.target.closest('tr[data-robot-id]');
      if (tr) store.select(tr.getAttribute('data-robot-id'));
    });
    store.on('select', (id) => this.markSelected(id));
    store.on('goal', (goal) => this.dirty.add(goal.robot_id));
    store.on('robot_state', (id) => this.dirty.add(id));
    store.on('held_back', (id) => this.dirty.add(id));
    store.on('contact', (id) => this.dirty.add(id));
  }

  makeRow(id) {
    const tr = document.createElement('tr');
    tr.setAttribute('data-robot-id', id);
    const cells = {};
    for (const col of COLUMNS) {
      const td = document.createElement('td');
      td.className = `c-${col}`;
      tr.appendChild(td);
      cells[col] = td;
    }
    const row = { tr, cells, values: {}, classes: {}, titles: {}, rowClass: '' };
    this.rows.set(id, row);
    return row;
  }

  syncStructure() {
    const store = this.store;
    if (this.structureVersion === store.structureVersion) return;
    this.structureVersion = store.structureVersion;
    for (const [id, row] of this.rows) {
      if (!store.robots.has(id)) {
        row.tr.remove();
        this.rows.delete(id);
      }
    }
    // Re-append in display order; existing rows move, nothing is recreated.
    const frag = document.createDocumentFragment();
    for (const id of store.order) frag.appendChild((this.rows.get(id) ?? this.makeRow(id)).tr);
    this.tbody.appendChild(frag);
    this.markSelected(store.selectedId);
    const none = store.order.length === 0;
    if (none && !this.empty) {
      this.empty = document.createElement('div');
      this.empty.className = 'table-empty';
      this.empty.textContent = store.haveSnapshot ? 'No robots have been seen yet.' : 'Waiting for the coordinator…';
      this.table.after(this.empty);
    } else if (!none && this.empty) {
      this.empty.remove();
      this.empty = null;
    } else if (none && this.empty) {
      this.empty.textContent = store.haveSnapshot ? 'No robots have been seen yet.' : 'Waiting for the coordinator…';
    }
  }

  markSelected(id) {
    if (this.selectedId !== null) this.rows.get(this.selectedId)?.tr.classList.remove('selected');
    this.selectedId = id;
    if (id !== null) {
      const row = this.rows.get(id);
      if (row) {
        row.tr.classList.add('selected');
        const wrap = this.table.parentElement;
        const top = row.tr.offsetTop;
        const bottom = top + row.tr.offsetHeight;
        const headH = this.table.tHead ? this.table.tHead.offsetHeight : 0;
        if (top - headH < wrap.scrollTop || bottom > wrap.scrollTop + wrap.clientHeight) {
          wrap.scrollTop = Math.max(0, top - headH - wrap.clientHeight / 3);
        }
      }
    }
  }

  set(row, col, text, cls, title) {
    if (row.values[col] !== text) {
      row.values[col] = text;
      row.cells[col].textContent = text;
    }
    if (cls !== undefined && row.classes[col] !== cls) {
      row.classes[col] = cls;
      row.cells[col].className = `c-${col}${cls ? ` ${cls}` : ''}`;
    }
    if (title !== undefined && row.titles[col] !== title) {
      row.titles[col] = title;
      row.cells[col].title = title;
    }
  }

  /**
   * Refreshes the rows in (or near) the viewport, plus a rotating slice of the others, so
   * every row is at most ~1 s old while a 100-row table costs little more than a 10-row one.
   */
  update() {
    this.syncStructure();
    const store = this.store;
    const serverNow = store.serverNow();
    const order = store.order;
    const n = order.length;
    if (n === 0) return;
    const wrap = this.table.parentElement;
    const first = this.rows.get(order[0]);
    const rowH = first && first.tr.offsetHeight > 0 ? first.tr.offsetHeight : 24;
    const headH = this.table.tHead ? this.table.tHead.offsetHeight : 0;
    const lo = Math.max(0, Math.floor((wrap.scrollTop - headH) / rowH) - 3);
    const hi = Math.min(n - 1, Math.ceil((wrap.scrollTop + wrap.clientHeight) / rowH) + 3);
    for (let i = lo; i <= hi; i++) this.updateRow(order[i], serverNow);
    for (const id of this.dirty) this.updateRow(id, serverNow);
    this.dirty.clear();
    const others = n - (hi - lo + 1);
    let budget = Math.min(others, Math.max(10, Math.ceil(others / 10)));
    while (budget > 0) {
      this.cursor = (this.cursor + 1) % n;
      if (this.cursor < lo || this.cursor > hi) {
        this.updateRow(order[this.cursor], serverNow);
        budget--;
      }
    }
  }

  updateRow(id, serverNow) {
    const row = this.rows.get(id);
    const r = this.store.robots.get(id);
    if (!row || !r) return;
    const p = r.pose;
    const st = r.status;
    const rowClass = `state-${r.state}${r.heldBack ? ' held-back' : ''}`;
    if (row.rowClass !== rowClass) {
      if (row.rowClass) row.tr.classList.remove(...row.rowClass.split(' '));
      row.tr.classList.add(...rowClass.split(' '));
      row.rowClass = rowClass;
    }
    this.set(row, 'id', id, undefined, id);
    this.set(row, 'x', p ? fmtNum(p.x_m, 2) : DASH);
    this.set(row, 'y', p ? fmtNum(p.y_m, 2) : DASH);
    this.set(row, 'heading', p ? fmtDeg(p.heading_rad) : DASH);
    this.set(row, 'speed', fmtNum(r.speed(), 2));
    this.set(row, 'state', stateShort(r, serverNow), `pill s-${r.state}`, stateText(r, serverNow));
    const goal = r.goal;
    // The state only; with its reason in the tooltip.
    this.set(row, 'goal', goal ? goal.state : DASH, goal ? `g-${goal.state}` : '', goal ? goalText(goal) : '');
    this.set(row, 'avoid', avoidText(r), r.heldBack ? 'held' : '');
    // The last contact (with which robot, the wall or which obstacle) in the tooltip.
    const last = r.lastContact ? `last contact with ${contactWhat(r.lastContact)}` : '';
    this.set(row, 'contacts', String(r.contacts), r.contacts > 0 ? 'hit' : '', last);
    this.set(row, 'slip', st ? (st.slip_detected ? 'slip' : 'ok') : DASH, st && st.slip_detected ? 'bad' : '');
    // A hardware fault (a serial motor controller silent, its link down, its e-stop input)
    // keeps the motors off whatever the watchdog says: it shows here, with its text.
    const fault = st ? st.hardware_fault : null;
    if (fault) this.set(row, 'watchdog', 'fault', 'bad', `hardware fault: ${fault}`);
    else this.set(row, 'watchdog', st ? st.watchdog : DASH, st ? `wd-${st.watchdog}` : '', '');
    const es = estopText(st);
    this.set(row, 'estop', estopShort(st), es !== 'off' && es !== DASH ? 'bad' : '', es === 'fleet+robot' ? 'fleet and robot e-stops latched' : '');
    this.set(row, 'odom', fmtOdomCm(r.odomError()));
  }
}
