// The missions panel: queued, running and recent missions, one row per mission, rebuilt
// only when a mission changed (a `mission` event or `GET /api/missions`).

import { missionIsRunning, missionIsTerminal } from './store.js';

/** Ended missions listed, newest first. */
const RECENT_SHOWN = 20;

/** `waypoint k of n, round r` (or how an ended mission ended). */
export function missionProgress(m) {
  const n = Array.isArray(m.waypoints) ? m.waypoints.length : 0;
  const rounds = m.repeat === 'forever' ? '∞' : Number.isFinite(m.repeat) ? String(m.repeat) : '1';
  if (m.state === 'queued') return `${n} waypoint${n === 1 ? '' : 's'}`;
  if (m.state === 'succeeded') return `${n} of ${n} · ${m.reached} reached`;
  const k = Math.min(m.current_waypoint + 1, n);
  return `waypoint ${k} of ${n} · round ${m.round} of ${rounds}`;
}

/** `active`, `paused (estop)`, `aborted: timeout`, … */
export function missionStateText(m) {
  if (!m.reason) return m.state;
  return m.state === 'paused' ? `paused (${m.reason})` : `${m.state}: ${m.reason}`;
}

/** Display order: running first, then queued, then ended (newest first). */
function rank(m) {
  return missionIsRunning(m) ? 0 : m.state === 'queued' ? 1 : 2;
}

export class MissionsPanel {
  /**
   * @param {HTMLTableElement} table
   * @param {HTMLElement} empty shown while there is no mission
   * @param {HTMLElement} counts
   * @param {import('./store.js').Store} store
   */
  constructor(table, empty, counts, store) {
    this.tbody = table.tBodies[0];
    this.empty = empty;
    this.counts = counts;
    this.store = store;
    this.version = -1;
    this.selectedId = undefined;
  }

  update() {
    const store = this.store;
    if (this.version === store.missionsVersion && this.selectedId === store.selectedId) return;
    this.version = store.missionsVersion;
    this.selectedId = store.selectedId;
    const all = [...store.missions.values()];
    const open = all.filter((m) => !missionIsTerminal(m));
    const ended = all.filter(missionIsTerminal)
      .sort((a, b) => b.updated_ms - a.updated_ms || b.mission_id - a.mission_id)
      .slice(0, RECENT_SHOWN);
    open.sort((a, b) => rank(a) - rank(b) || a.mission_id - b.mission_id);
    const rows = [...open, ...ended].map((m) => this.row(m));
    this.tbody.replaceChildren(...rows);
    this.empty.hidden = rows.length > 0;
    const running = open.filter(missionIsRunning).length;
    const queued = open.length - running;
    this.counts.textContent = all.length
      ? `${running} running · ${queued} queued · ${all.length - open.length} ended`
      : '';
  }

  row(m) {
    const tr = document.createElement('tr');
    tr.dataset.missionId = String(m.mission_id);
    tr.classList.toggle('selected', m.robot_id !== null && m.robot_id === this.store.selectedId);
    const cells = [
      ['m-id', `#${m.mission_id}`],
      ['m-robot', m.robot_id ?? '—'],
      ['m-state', missionStateText(m)],
      ['m-progress', missionProgress(m)],
    ];
    for (const [cls, text] of cells) {
      const td = document.createElement('td');
      td.className = cls;
      td.textContent = text;
      tr.appendChild(td);
    }
    tr.querySelector('.m-state').classList.add(m.state);
    if (m.robot_id) {
      tr.addEventListener('click', () => this.store.select(m.robot_id));
    }
    return tr;
  }
}
