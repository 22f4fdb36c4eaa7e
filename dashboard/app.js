// Entry point: wires the store, the WebSocket, the map, the table, the plot and teleop.
//
// Data flow: WebSocket/REST replies → Store (plain objects + ring buffers) → one
// requestAnimationFrame loop draws the map every frame the data changed, the plot at
// ~20 Hz and the table/side panel at ~10 Hz. Messages never touch the DOM directly.

import { Api, ApiError, FleetSocket, adoptTokenFromUrl, formatDetail, formatError, getToken, promptForToken } from './api.js';
import { Store, goalIsActive, missionIsRunning } from './store.js';
import { MissionsPanel, missionProgress, missionStateText } from './missions.js';
import { MapView } from './map.js';
import { RobotTable, contactWhat, estopText, fmtAge, fmtDeg, fmtNum, goalText, stateText } from './table.js';
import { LivePlot } from './plot.js';
import { Teleop } from './teleop.js';

const $ = (id) => document.getElementById(id);

const store = new Store();

// ---- messages (toasts) ------------------------------------------------------------------

const MAX_TOASTS = 5;
const messagesEl = $('messages');

/** Shows a readable message. kind: 'error' | 'info' | 'ok'. */
function notify(text, kind = 'error') {
  for (const el of messagesEl.children) {
    if (el.dataset.text === text) {
      const n = Number(el.dataset.count || '1') + 1;
      el.dataset.count = String(n);
      el.querySelector('.toast-count').textContent = `×${n}`;
      armToast(el, kind);
      return;
    }
  }
  const el = document.createElement('div');
  el.className = `toast toast-${kind}`;
  el.setAttribute('role', kind === 'error' ? 'alert' : 'status');
  el.dataset.text = text;
  const body = document.createElement('span');
  body.className = 'toast-text';
  body.textContent = text;
  const count = document.createElement('span');
  count.className = 'toast-count';
  const close = document.createElement('button');
  close.className = 'toast-close';
  close.type = 'button';
  close.setAttribute('aria-label', 'Dismiss');
  close.textContent = '×';
  close.addEventListener('click', () => el.remove());
  el.append(body, count, close);
  messagesEl.appendChild(el);
  while (messagesEl.children.length > MAX_TOASTS) messagesEl.firstElementChild.remove();
  armToast(el, kind);
}

function armToast(el, kind) {
  clearTimeout(Number(el.dataset.timer || 0));
  const ms = kind === 'error' ? 9000 : kind === 'info' ? 6000 : 3000;
  el.dataset.timer = String(setTimeout(() => el.remove(), ms));
}

function reportError(e, context) {
  if (e instanceof ApiError) notify(e.message, 'error');
  else notify(`${context} failed: ${e && e.message ? e.message : String(e)}`, 'error');
}

window.addEventListener('unhandledrejection', (ev) => {
  // Never fail silently: an unexpected rejection is shown to the user.
  ev.preventDefault();
  reportError(ev.reason, 'An operation');
});

// ---- API actions ------------------------------------------------------------------------

async function sendGoal(id, x, y, heading) {
  const body = { x_m: round(x, 4), y_m: round(y, 4), heading_rad: round(heading, 5) };
  try {
    const status = await Api.sendGoal(id, body);
    markReachable();
    if (status && typeof status === 'object' && 'goal_id' in status) store.applyGoal(status);
    notify(`Goal sent to ${id}: (${body.x_m.toFixed(2)}, ${body.y_m.toFixed(2)}) m, ${fmtDeg(heading)}°`, 'ok');
  } catch (e) {
    if (e instanceof ApiError && e.status) markReachable();
    if (e instanceof ApiError && (e.status === 409 || e.status === 422)) {
      // Refused: a target conflict (another goal's target footprint is there) or a target
      // the robot's footprint would not fit (across the wall). The server's message says.
      notify(`Goal for ${id} refused (${e.status} ${e.kind}): ${formatDetail(e.detail)}${wallHint(id, x, y)}`, 'error');
    } else {
      reportError(e, `Goal for ${id}`);
    }
  }
}

/** Why a target inside the field can still be refused: the footprint would cross the wall. */
function wallHint(id, x, y) {
  const r = store.robots.get(id);
  if (!r) return '';
  const f = r.footprint();
  const { width_m: w, height_m: h } = store.field;
  const crosses = x < f || y < f || x > w - f || y > h - f;
  return crosses ? ` (${id}'s footprint, ${f.toFixed(2)} m in radius, would cross the wall there)` : '';
}

async function cancelGoal() {
  const id = store.selectedId;
  if (id === null) {
    notify('Select a robot first, then cancel its goal.', 'info');
    return;
  }
  try {
    const status = await Api.cancelGoal(id);
    markReachable();
    if (status && typeof status === 'object' && 'goal_id' in status) store.applyGoal(status);
    notify(`Goal of ${id} canceled.`, 'ok');
  } catch (e) {
    reportError(e, `Cancel goal of ${id}`);
  }
}

async function setEstop(engage) {
  try {
    const reply = engage ? await Api.engageEstop() : await Api.releaseEstop();
    markReachable();
    if (reply && typeof reply.engaged === 'boolean') store.setEstop(reply.engaged);
    else store.setEstop(engage);
  } catch (e) {
    reportError(e, engage ? 'E-stop' : 'E-stop release');
  }
}

// ---- missions and the pose reset -------------------------------------------------------

/** Shift-clicks are sent one after the other: each append needs the update id the
 * previous reply raised, and a second click must not start a second mission. */
let waypointChain = Promise.resolve();
function addWaypoint(id, x, y) {
  waypointChain = waypointChain.then(() => addWaypointNow(id, x, y));
}

async function addWaypointNow(id, x, y) {
  const waypoint = { x_m: round(x, 4), y_m: round(y, 4) };
  const current = store.missionOf(id);
  const where = `(${waypoint.x_m.toFixed(2)}, ${waypoint.y_m.toFixed(2)}) m`;
  try {
    let status;
    if (missionIsRunning(current)) {
      status = await Api.appendWaypoints(id, current.mission_update_id + 1, [waypoint]);
      notify(`Waypoint ${status.waypoints.length} added to ${id}'s mission: ${where}`, 'ok');
    } else {
      status = await Api.startMission(id, [waypoint]);
      notify(`Mission #${status.mission_id} started for ${id}: waypoint 1 at ${where}`, 'ok');
    }
    markReachable();
    store.applyMission(status);
  } catch (e) {
    if (e instanceof ApiError && e.status) markReachable();
    reportError(e, `Waypoint for ${id}`);
  }
}

async function missionAction(action) {
  const id = store.selectedId;
  if (id === null) {
    notify('Select a robot first.', 'info');
    return;
  }
  const call = { pause: Api.pauseMission, resume: Api.resumeMission, cancel: Api.cancelMission }[action];
  const done = { pause: 'paused', resume: 'resumed', cancel: 'canceled' }[action];
  try {
    const status = await call(id);
    markReachable();
    store.applyMission(status);
    notify(`Mission #${status.mission_id} of ${id} ${done}.`, 'ok');
  } catch (e) {
    if (e instanceof ApiError && e.status) markReachable();
    reportError(e, `${action[0].toUpperCase()}${action.slice(1)} mission of ${id}`);
  }
}

// The site (its bounds, grid, obstacles and zones) on load and on every (re)connect: a
// restarted coordinator may run another site. A coordinator without `GET /api/site` (404)
// leaves the field of its snapshots.
let siteLoading = false;
let siteError = '';
async function loadSite() {
  if (siteLoading) return;
  siteLoading = true;
  try {
    const view = await Api.site();
    markReachable();
    siteError = '';
    if (!store.applySite(view)) notify('The coordinator\'s site (GET /api/site) is not a site: the map shows only the field.', 'error');
  } catch (e) {
    if (e instanceof ApiError && e.status) {
      markReachable();
      // Said once per kind of failure, not on every reconnect.
      if (e.status !== 404 && e.message !== siteError) {
        siteError = e.message;
        reportError(e, 'Loading the site');
      }
    }
    // Network errors: the connection indicator already says "disconnected".
  } finally {
    siteLoading = false;
  }
}

let missionsLoading = false;
async function loadMissions() {
  if (missionsLoading) return;
  missionsLoading = true;
  try {
    store.applyMissions(await Api.missions());
    markReachable();
  } catch (e) {
    if (e instanceof ApiError && e.status) {
      markReachable();
      reportError(e, 'Loading the missions');
    }
    // Network errors: the connection indicator already says "disconnected".
  } finally {
    missionsLoading = false;
  }
}

async function setPose(ev) {
  ev.preventDefault();
  const id = store.selectedId;
  if (id === null) {
    notify('Select a robot first, then set its pose.', 'info');
    return;
  }
  const x = Number($('pose-x').value);
  const y = Number($('pose-y').value);
  const deg = Number($('pose-heading').value);
  if (![x, y, deg].every(Number.isFinite) || $('pose-x').value === '' || $('pose-y').value === '') {
    notify('Set pose: x, y (m) and heading (°) must be numbers.', 'error');
    return;
  }
  const body = { x_m: round(x, 4), y_m: round(y, 4), heading_rad: round((deg * Math.PI) / 180, 5) };
  try {
    await Api.setPose(id, body);
    markReachable();
    notify(`Pose of ${id} set to (${body.x_m.toFixed(2)}, ${body.y_m.toFixed(2)}) m, ${deg}°`, 'ok');
  } catch (e) {
    if (e instanceof ApiError && e.status) markReachable();
    reportError(e, `Set pose of ${id}`);
  }
}

function round(v, digits) {
  const k = 10 ** digits;
  return Math.round(v * k) / k;
}

// ---- WebSocket --------------------------------------------------------------------------

/** Runs `fn`; a throw is a bug: reported once per kind (console and toast), never fatal. */
const reportedBugs = new Set();
function guard(what, fn) {
  try {
    fn();
  } catch (e) {
    const key = `${what}: ${e && e.message}`;
    if (!reportedBugs.has(key)) {
      reportedBugs.add(key);
      console.error(`dashboard bug in ${what}`, e); // a genuine bug: worth a console error
      notify(`Internal error in ${what}: ${e && e.message ? e.message : e}`, 'error');
    }
  }
}

function onMessage(msg) {
  if (!msg || typeof msg.type !== 'string') return;
  guard(`the "${msg.type}" message handler`, () => handleMessage(msg));
}

function handleMessage(msg) {
  switch (msg.type) {
    case 'snapshot':
      store.applySnapshot(msg.fleet);
      break;
    case 'poses':
      store.applyPoses(msg.poses, msg.truths);
      break;
    case 'status':
      store.applyStatus(msg.status);
      break;
    case 'robot_state':
      store.applyRobotState(msg.robot_id, msg.state, msg.last_seen_ms ?? null);
      break;
    case 'goal':
      store.applyGoal(msg.goal);
      break;
    case 'mission':
      store.applyMission(msg.mission);
      break;
    case 'estop':
      store.setEstop(!!msg.engaged);
      break;
    case 'contact':
      store.applyContact(msg.contact);
      break;
    case 'route':
      store.applyRoute(msg.robot_id, msg.route);
      break;
    case 'held_back':
      store.applyHeldBack(msg.robot_id, msg.held_back);
      break;
    case 'robot_removed':
      store.removeRobot(msg.robot_id);
      break;
    case 'lagged':
      notify(`The live view fell behind (${msg.missed} events skipped) and is resyncing.`, 'info');
      break;
    case 'error': {
      const err = msg.error || {};
      notify(formatError('Live command', msg.status, err.error, err.detail), 'error');
      if (msg.status === 401) {
        promptForToken('The coordinator rejected a live command: an access token is required.');
      }
      break;
    }
    default:
      break; // newer coordinator, unknown event: ignore
  }
}

const socket = new FleetSocket(onMessage, (state) => store.setConnection(state));

function markReachable() {
  socket.httpReachable = true;
}

// A new token: reconnect so that the socket carries it too (a fresh snapshot follows).
window.addEventListener('fleet-token', () => socket.reconnectNow());

// ---- stream subscription ----------------------------------------------------------------
// The page asks for what it draws: up to FULL_RATE_FLEET robots, every pose; beyond, each
// robot at a rate that keeps its motion smooth on the map, and the selected robot (its
// trail, its plots) at full rate. Sent when it changes; the coordinator answers a
// `subscribe` with a fresh snapshot of what it now streams.
const FULL_RATE_FLEET = 50;
const LARGE_FLEET = 500;
let subscribed = '{}';

function wantedSubscription() {
  const n = store.robots.size;
  if (n <= FULL_RATE_FLEET) return {};
  return {
    rate_hz: n > LARGE_FLEET ? 10 : 20,
    full_rate_robots: store.selectedId === null ? [] : [store.selectedId],
  };
}

function updateSubscription() {
  const wanted = JSON.stringify(wantedSubscription());
  if (wanted === subscribed) return;
  if (socket.send({ type: 'subscribe', ...JSON.parse(wanted) })) subscribed = wanted;
}

store.on('connection', (state) => {
  // A new socket starts with the default subscription.
  if (state !== 'connected') subscribed = '{}';
});
store.on('snapshot', updateSubscription);
store.on('select', updateSubscription);

// ---- views ------------------------------------------------------------------------------

const map = new MapView($('map'), store, {
  onGoal: (id, x, y, heading) => sendGoal(id, x, y, heading),
  onWaypoint: (id, x, y) => addWaypoint(id, x, y),
  onInfo: (text) => notify(text, 'info'),
  readout: $('cursor-readout'),
  siteReadout: $('cursor-site'),
  scaleBar: $('map-scale'),
  footer: document.querySelector('.map-footer'),
  // Robot labels keep clear of these overlays.
  keepClear: { legend: $('map-legend'), scale: $('map-scale') },
});
const table = new RobotTable($('robot-table'), store);
const plot = new LivePlot($('plot'), store);
const missions = new MissionsPanel($('mission-table'), $('missions-empty'), $('mission-counts'), store);
const teleop = new Teleop(store, socket, {
  onInfo: (text) => notify(text, 'info'),
  onChange: (actions) => renderTeleop(actions),
});
store.on('held_back', (id) => {
  if (id === teleop.robotId) renderTeleopState();
});

// Header: connection and e-stop react immediately.
const connectionEl = $('connection');
store.on('connection', (state) => {
  connectionEl.textContent = state;
  connectionEl.className = `conn ${state}`;
  document.body.classList.toggle('ws-down', state !== 'connected');
});
store.on('snapshot', () => document.body.classList.add('has-data'));
store.on('connection', (state) => {
  if (state === 'connected') loadSite();
});
// The legend shows the kinds of area the site has.
store.on('site', (site) => {
  document.body.classList.toggle('site-obstacles', site.obstacles.length > 0);
  document.body.classList.toggle('site-grid', site.grid !== null);
  document.body.classList.toggle('site-keepout', site.keepout.length > 0);
  document.body.classList.toggle('site-speed', site.speedZones.length > 0);
});
// Every (re)connect: the missions may have changed while the socket was down.
store.on('snapshot', () => loadMissions());

const estopStateEl = $('estop-state');
function renderEstop(engaged) {
  const text = engaged === null ? 'unknown' : engaged ? 'engaged' : 'released';
  estopStateEl.textContent = text;
  estopStateEl.className = `estop-state ${text}`;
  document.body.classList.toggle('estop-engaged', engaged === true);
  $('estop-release').classList.toggle('quiet', engaged === false);
}
store.on('estop', renderEstop);
renderEstop(store.estopEngaged);

$('estop').addEventListener('click', () => setEstop(true));
$('estop-release').addEventListener('click', () => setEstop(false));
$('cancel-goal').addEventListener('click', cancelGoal);
$('mission-pause').addEventListener('click', () => missionAction('pause'));
$('mission-resume').addEventListener('click', () => missionAction('resume'));
$('mission-cancel').addEventListener('click', () => missionAction('cancel'));
$('pose-form').addEventListener('submit', setPose);
$('fit-view').addEventListener('click', () => map.fit());

// Selection.
const selectedEl = $('selected-robot');
const hintEl = $('map-hint');
function renderSelection(id) {
  selectedEl.textContent = id ?? 'none';
  selectedEl.classList.toggle('none', id === null);
  $('cancel-goal').classList.toggle('quiet', id === null);
  document.body.classList.toggle('has-selection', id !== null);
  hintEl.textContent = id === null
    ? 'Click a robot to select it · wheel to zoom · right-drag or shift-drag to pan'
    : `Click the field to send ${id} a goal (drag to set its heading) · shift-click adds a mission waypoint · WASD/arrows drive, Q/E turn · Esc deselects`;
  $('pose-submit').disabled = id === null;
  fillPoseForm();
  renderSelected();
}
store.on('select', renderSelection);

/** Prefills the pose form with the selected robot's pose (unless the user is typing in it). */
function fillPoseForm() {
  const form = $('pose-form');
  if (form.contains(document.activeElement)) return;
  const p = store.selected()?.pose;
  $('pose-x').value = p ? p.x_m.toFixed(3) : '';
  $('pose-y').value = p ? p.y_m.toFixed(3) : '';
  $('pose-heading').value = p ? ((p.heading_rad * 180) / Math.PI).toFixed(1) : '0';
}

function renderTeleop(actions) {
  for (const el of document.querySelectorAll('#teleop-keys [data-key]')) {
    el.classList.toggle('held', actions.has(el.dataset.key));
  }
  renderTeleopState();
}

// Teleop goes through collision avoidance: while avoidance holds the driven robot back
// (its `held_back`, from the WebSocket), the indicator says the command is limited.
const teleopStateEl = $('teleop-state');
let teleopState = 'idle';
function renderTeleopState() {
  const id = teleop.robotId;
  const r = id === null ? null : store.robots.get(id);
  const state = id === null ? 'idle' : r && r.heldBack ? 'limited' : 'driving';
  if (state === teleopState) return;
  teleopState = state;
  teleopStateEl.textContent = state === 'limited' ? 'limited by avoidance' : state;
  teleopStateEl.className = `teleop-state ${state}`;
  document.body.classList.toggle('teleop-limited', state === 'limited');
}

// Side panel details of the selected robot (10 Hz).
const detail = {
  pose: $('sel-pose'),
  vel: $('sel-vel'),
  state: $('sel-state'),
  goal: $('sel-goal'),
  avoid: $('sel-avoid'),
  contacts: $('sel-contacts'),
  health: $('sel-health'),
  counters: $('sel-counters'),
  reject: $('sel-reject'),
  odom: $('sel-odom'),
  mission: $('sel-mission'),
};
const missionButtons = { pause: $('mission-pause'), resume: $('mission-resume'), cancel: $('mission-cancel') };
const motorBars = [...document.querySelectorAll('#sel-motors .bar > i')];
const motorVals = [...document.querySelectorAll('#sel-motors .val')];
const lastText = new Map();
function setText(el, text) {
  if (lastText.get(el) !== text) {
    lastText.set(el, text);
    el.textContent = text;
  }
}

function renderSelected() {
  const r = store.selected();
  const p = r?.pose;
  const st = r?.status;
  setText(detail.pose, p ? `x ${fmtNum(p.x_m, 3)}  y ${fmtNum(p.y_m, 3)} m  θ ${fmtDeg(p.heading_rad)}°` : '—');
  setText(detail.vel, p ? `${fmtNum(r.speed(), 2)} m/s  ω ${fmtNum(p.omega_rad_per_s, 2)} rad/s` : '—');
  setText(detail.state, r ? stateText(r, store.serverNow()) : '—');
  let goal = r ? goalText(r.goal, true) : '—';
  if (r && goalIsActive(r.goal)) {
    const g = r.goal.goal;
    goal += `  → (${g.x_m.toFixed(2)}, ${g.y_m.toFixed(2)}) ${fmtDeg(g.heading_rad)}°`;
  }
  setText(detail.goal, goal);
  setText(detail.avoid, r ? (r.heldBack ? 'held back by avoidance' : 'clear') : '—');
  detail.avoid.classList.toggle('held', !!r && r.heldBack);
  setText(detail.contacts, r ? contactsText(r) : '—');
  detail.contacts.classList.toggle('hit', !!r && r.contacts > 0);
  setText(detail.health, st
    ? `watchdog ${st.watchdog} · e-stop ${estopText(st)} · ${st.slip_detected ? 'SLIP' : 'no slip'}`
    : '—');
  setText(detail.counters, st
    ? `${st.loops} loops · ${st.late_ticks} late · ${st.applied_goals} applied · ${st.rejected_goals} rejected`
    : '—');
  setText(detail.reject, st && st.last_reject_reason ? st.last_reject_reason : '—');
  const err = r ? r.odomError() : NaN;
  setText(detail.odom, Number.isFinite(err) ? `${(err * 100).toFixed(1)} cm` : r && !r.truth ? 'no ground truth' : '—');
  const m = r ? store.missionOf(r.id) : null;
  setText(detail.mission, m ? `#${m.mission_id} ${missionStateText(m)} · ${missionProgress(m)}` : '—');
  const running = missionIsRunning(m);
  const canPause = running && m.state !== 'paused';
  if (missionButtons.pause.disabled !== !canPause) missionButtons.pause.disabled = !canPause;
  const canResume = !!m && m.state === 'paused';
  if (missionButtons.resume.disabled !== !canResume) missionButtons.resume.disabled = !canResume;
  if (missionButtons.cancel.disabled !== !running) missionButtons.cancel.disabled = !running;
  const maxP = st?.config?.max_power || 127;
  for (let i = 0; i < 4; i++) {
    const v = st && Array.isArray(st.motor_powers) ? st.motor_powers[i] : NaN;
    const f = Number.isFinite(v) ? Math.max(-1, Math.min(1, v / maxP)) : 0;
    const t = `${(Math.abs(f) * 50).toFixed(1)}%`;
    const bar = motorBars[i];
    if (bar && lastText.get(bar) !== t + (f < 0)) {
      lastText.set(bar, t + (f < 0));
      bar.style.width = t;
      bar.parentElement.classList.toggle('neg', f < 0);
    }
    if (motorVals[i]) setText(motorVals[i], Number.isFinite(v) ? v.toFixed(0) : '—');
  }
}

function contactsText(r) {
  const c = r.lastContact;
  let text = `${r.contacts}`;
  if (c) text += ` · last with ${contactWhat(c)}, ${fmtAge(performance.now() - c.at)}`;
  return text;
}

// Header counts (10 Hz).
const countsEl = $('fleet-counts');
function renderCounts() {
  let online = 0;
  let stale = 0;
  let offline = 0;
  for (const r of store.robots.values()) {
    if (r.state === 'online') online++;
    else if (r.state === 'stale') stale++;
    else offline++;
  }
  const n = store.robots.size;
  const held = store.heldBack.size;
  setText(countsEl, store.haveSnapshot
    ? `${n} robot${n === 1 ? '' : 's'} · ${online} online · ${stale} stale · ${offline} offline${held ? ` · ${held} held back` : ''}`
    : 'waiting for fleet…');
}

// Keys not used by teleop.
window.addEventListener('keydown', (ev) => {
  if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
  const t = ev.target;
  if (t instanceof Element && (t.closest('input, textarea, select, dialog[open]') || t.isContentEditable)) return;
  if (ev.key === 'Escape') store.select(null);
  else if (ev.key === 'f' || ev.key === 'F') map.fit();
});

// Token dialog buttons.
$('token-cancel').addEventListener('click', () => $('token-dialog').close('cancel'));

// ---- render loop ------------------------------------------------------------------------

let lastPanel = -Infinity;
let lastPlot = -Infinity;
function loop(now) {
  requestAnimationFrame(loop);
  guard('the map', () => map.frame(now));
  if (now - lastPlot >= 50) {
    lastPlot = now;
    guard('the plot', () => plot.draw(performance.now()));
  }
  if (now - lastPanel >= 100) {
    lastPanel = now;
    guard('the table', () => table.update());
    guard('the missions panel', () => missions.update());
    guard('the side panel', () => {
      renderSelected();
      renderCounts();
      renderTeleopState();
    });
  }
}

// ---- start ------------------------------------------------------------------------------

adoptTokenFromUrl();
store.setConnection('connecting');
connectionEl.textContent = 'connecting';
connectionEl.className = 'conn connecting';
renderSelection(null);
requestAnimationFrame(loop);
socket.connect();

loadSite();

// A REST snapshot paints the page even before the socket is up (and surfaces a 401 early
// when the read routes are protected too).
Api.fleet()
  .then((fleet) => {
    markReachable();
    if (!store.haveSnapshot) store.applySnapshot(fleet);
  })
  .catch((e) => {
    if (e instanceof ApiError && e.status) {
      markReachable();
      reportError(e, 'Loading the fleet');
    }
    // Network errors: the connection indicator already says "disconnected".
  });

// Handy for debugging from the console; not used by the page itself.
window.fleetDashboard = { store, map, table, plot, missions, socket, teleop, getToken };
