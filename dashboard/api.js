// REST calls, the bearer token, and the auto-reconnecting WebSocket.

const TOKEN_KEY = 'fleet.token';

export function getToken() {
  try {
    return sessionStorage.getItem(TOKEN_KEY) || memoryToken;
  } catch {
    return memoryToken;
  }
}

let memoryToken = null; // fallback when sessionStorage is unavailable

export function setToken(token) {
  const changed = token !== getToken();
  memoryToken = token || null;
  try {
    if (token) sessionStorage.setItem(TOKEN_KEY, token);
    else sessionStorage.removeItem(TOKEN_KEY);
  } catch {
    // sessionStorage unavailable (privacy mode): keep it in memory for this page.
  }
  if (changed && token) window.dispatchEvent(new CustomEvent('fleet-token'));
}

/** Takes `?token=` (or `#token=`) from the page URL once, stores it and hides it from the address bar. */
export function adoptTokenFromUrl() {
  const url = new URL(window.location.href);
  const hash = new URLSearchParams(url.hash.replace(/^#/, ''));
  const token = url.searchParams.get('token') || hash.get('token');
  if (!token) return;
  setToken(token);
  url.searchParams.delete('token');
  hash.delete('token');
  url.hash = hash.toString();
  history.replaceState(null, '', url.pathname + url.search + (url.hash ? url.hash : ''));
}

/** An API failure, with a message fit for a person. */
export class ApiError extends Error {
  constructor(status, kind, detail, context) {
    super(formatError(context, status, kind, detail));
    this.status = status;
    this.kind = kind;
    this.detail = detail;
  }
}

export function formatDetail(detail) {
  if (detail === null || detail === undefined || detail === '') return '';
  if (typeof detail === 'string') return detail;
  try {
    return JSON.stringify(detail);
  } catch {
    return String(detail);
  }
}

export function formatError(context, status, kind, detail) {
  const head = context ? `${context} failed` : 'Request failed';
  const code = status ? ` (${status}${kind ? ` ${kind}` : ''})` : kind ? ` (${kind})` : '';
  const d = formatDetail(detail);
  return `${head}${code}${d ? `: ${d}` : ''}`;
}

// ---- token prompt -------------------------------------------------------------------

let tokenPrompt = null; // the pending prompt, shared by concurrent 401s

/** Asks the user for the token (once at a time). Resolves to the token or null. */
export function promptForToken(reason) {
  if (tokenPrompt) return tokenPrompt;
  tokenPrompt = new Promise((resolve) => {
    const dialog = document.getElementById('token-dialog');
    const input = document.getElementById('token-input');
    const note = document.getElementById('token-reason');
    if (!dialog || typeof dialog.showModal !== 'function') {
      resolve(window.prompt('This fleet needs an access token:') || null);
      return;
    }
    if (note) note.textContent = reason || 'The coordinator requires an access token.';
    input.value = '';
    const onClose = () => {
      dialog.removeEventListener('close', onClose);
      const token = dialog.returnValue === 'ok' ? input.value.trim() : '';
      resolve(token || null);
    };
    dialog.addEventListener('close', onClose);
    dialog.returnValue = '';
    dialog.showModal();
    input.focus();
  }).then((token) => {
    tokenPrompt = null;
    if (token) setToken(token);
    return token;
  });
  return tokenPrompt;
}

// ---- REST ---------------------------------------------------------------------------

async function send(method, path, body) {
  const headers = { Accept: 'application/json' };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  const init = { method, headers, cache: 'no-store' };
  // Every write says JSON, with a body or without (the coordinator checks it).
  if (method !== 'GET') headers['Content-Type'] = 'application/json';
  if (body !== undefined) init.body = JSON.stringify(body);
  return fetch(path, init);
}

async function parseBody(res) {
  const text = await res.text();
  if (!text) return null;
  try {
    return JSON.parse(text);
  } catch {
    return text;
  }
}

/**
 * Calls the API. Resolves to the parsed JSON reply; rejects with an ApiError whose message
 * is readable. A 401 prompts for the token once and retries once.
 */
export async function api(method, path, body, context) {
  let res;
  for (let attempt = 0; ; attempt++) {
    try {
      res = await send(method, path, body);
    } catch (e) {
      throw new ApiError(0, 'network error', 'the coordinator is not reachable', context);
    }
    if (res.status !== 401 || attempt > 0) break;
    const hadToken = !!getToken();
    const token = await promptForToken(
      hadToken ? 'The stored access token was rejected. Enter the coordinator token:'
               : 'The coordinator requires an access token.',
    );
    if (!token) {
      const reply = await parseBody(res);
      throw new ApiError(401, 'unauthorized', reply?.detail ?? 'an access token is required', context);
    }
  }
  const reply = await parseBody(res);
  if (!res.ok) {
    if (res.status === 401) setToken(null); // rejected twice: forget it, ask again next time
    if (reply && typeof reply === 'object' && 'error' in reply) {
      throw new ApiError(res.status, reply.error, reply.detail, context);
    }
    throw new ApiError(res.status, res.statusText, typeof reply === 'string' ? reply.slice(0, 200) : '', context);
  }
  return reply;
}

const robotPath = (id) => `/api/robots/${encodeURIComponent(id)}`;

export const Api = {
  fleet: () => api('GET', '/api/fleet', undefined, 'Loading the fleet'),
  site: () => api('GET', '/api/site', undefined, 'Loading the site'),
  sendGoal: (id, goal) => api('POST', `${robotPath(id)}/goal`, goal, `Goal for ${id}`),
  cancelGoal: (id) => api('DELETE', `${robotPath(id)}/goal`, undefined, `Cancel goal of ${id}`),
  velocity: (id, teleop) => api('POST', `${robotPath(id)}/velocity`, teleop, `Velocity for ${id}`),
  missions: () => api('GET', '/api/missions', undefined, 'Loading the missions'),
  startMission: (id, waypoints) =>
    api('POST', `${robotPath(id)}/mission`, { waypoints }, `Mission for ${id}`),
  appendWaypoints: (id, missionUpdateId, waypoints) =>
    api('POST', `${robotPath(id)}/mission/waypoints`, { mission_update_id: missionUpdateId, waypoints },
      `Waypoint for ${id}`),
  pauseMission: (id) => api('POST', `${robotPath(id)}/mission/pause`, undefined, `Pause mission of ${id}`),
  resumeMission: (id) => api('POST', `${robotPath(id)}/mission/resume`, undefined, `Resume mission of ${id}`),
  cancelMission: (id) => api('DELETE', `${robotPath(id)}/mission`, undefined, `Cancel mission of ${id}`),
  setPose: (id, pose) => api('PUT', `${robotPath(id)}/pose`, pose, `Set pose of ${id}`),
  engageEstop: () => api('POST', '/api/estop', { reason: 'dashboard E-STOP button' }, 'E-stop'),
  releaseEstop: () => api('DELETE', '/api/estop', { reason: 'dashboard release button' }, 'E-stop release'),
};

// ---- WebSocket ----------------------------------------------------------------------

const BACKOFF_MIN_MS = 250;
const BACKOFF_MAX_MS = 5000;
/** If the snapshot does not come this soon after connecting, ask for it. */
const SNAPSHOT_WAIT_MS = 1500;
/** After this many handshakes in a row fail, check whether a token is the problem. */
const AUTH_PROBE_AFTER_FAILURES = 3;
/** An open socket silent this long is asked for a snapshot (poses normally arrive every
 * loop); silent twice as long, it is dead and replaced. */
const SILENCE_PROBE_MS = 2000;
const SILENCE_CHECK_MS = 250;

export class FleetSocket {
  /**
   * @param {(msg: object) => void} onMessage
   * @param {(state: 'connected'|'connecting'|'disconnected') => void} onState
   */
  constructor(onMessage, onState) {
    this.onMessage = onMessage;
    this.onState = onState;
    this.ws = null;
    this.backoff = BACKOFF_MIN_MS;
    this.timer = 0;
    this.snapshotTimer = 0;
    this.silenceTimer = 0;
    this.lastMessageAt = 0;
    this.failures = 0;
    this.probed = false;
    this.everOpened = false;
    this.pendingReconnect = false;
    /** Set by the app once a REST call got an answer: the server is up, so a failing
     * handshake may mean a missing token. */
    this.httpReachable = false;
    this.stopped = false;
  }

  url() {
    const proto = window.location.protocol === 'https:' ? 'wss:' : 'ws:';
    const token = getToken();
    return `${proto}//${window.location.host}/api/ws${token ? `?token=${encodeURIComponent(token)}` : ''}`;
  }

  connect() {
    clearTimeout(this.timer);
    this.timer = 0;
    if (this.stopped) return;
    this.onState('connecting');
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch {
      this.scheduleReconnect();
      return;
    }
    this.ws = ws;
    let opened = false;
    ws.onopen = () => {
      if (this.pendingReconnect) {
        this.pendingReconnect = false;
        if (ws.url !== new URL(this.url()).href) {
          // Opened with an outdated token: replace it.
          this.ws = null;
          ws.onclose = null;
          ws.close();
          this.connect();
          return;
        }
      }
      opened = true;
      this.everOpened = true;
      this.failures = 0;
      this.probed = false;
      this.backoff = BACKOFF_MIN_MS;
      this.onState('connected');
      // The coordinator sends a snapshot first; ask explicitly if it does not arrive.
      clearTimeout(this.snapshotTimer);
      this.snapshotTimer = setTimeout(() => this.send({ type: 'resync' }), SNAPSHOT_WAIT_MS);
      this.watchSilence(ws);
    };
    ws.onmessage = (ev) => {
      this.lastMessageAt = performance.now();
      if (typeof ev.data !== 'string') return;
      let msg;
      try {
        msg = JSON.parse(ev.data);
      } catch {
        return;
      }
      if (msg && msg.type === 'snapshot') clearTimeout(this.snapshotTimer);
      this.onMessage(msg);
    };
    // Errors are expected while the coordinator is down: onclose follows, it reconnects.
    ws.onerror = () => {};
    ws.onclose = () => {
      if (this.ws !== ws) return;
      this.ws = null;
      clearTimeout(this.snapshotTimer);
      clearInterval(this.silenceTimer);
      if (!opened) this.failures++;
      this.onState('disconnected');
      if (this.pendingReconnect) {
        this.pendingReconnect = false;
        this.backoff = BACKOFF_MIN_MS;
        clearTimeout(this.timer);
        this.timer = 0;
      }
      this.scheduleReconnect();
      if (!opened && !this.everOpened && this.httpReachable && !this.probed
          && this.failures >= AUTH_PROBE_AFTER_FAILURES) {
        this.probed = true;
        this.probeAuth();
      }
    };
  }

  /**
   * Watches an open socket for silence. A silent socket is an idle fleet (a `resync` gets
   * a snapshot back) or a dead connection: half-open after a network drop, or left open by
   * a coordinator that stopped without closing it. The browser reports neither, so the page
   * would say "connected" forever: after twice the probe time without an answer, drop the
   * socket and reconnect.
   */
  watchSilence(ws) {
    clearInterval(this.silenceTimer);
    this.lastMessageAt = performance.now();
    let probed = false;
    const timer = setInterval(() => {
      if (this.ws !== ws) {
        clearInterval(timer);
        return;
      }
      const silentMs = performance.now() - this.lastMessageAt;
      if (silentMs < SILENCE_PROBE_MS) {
        probed = false;
      } else if (!probed) {
        probed = true;
        this.send({ type: 'resync' });
      } else if (silentMs >= 2 * SILENCE_PROBE_MS) {
        // Run the close handler now (it reconnects): the socket's own close event comes
        // only when the closing handshake times out, and then finds itself replaced.
        ws.close();
        ws.onclose();
      }
    }, SILENCE_CHECK_MS);
    this.silenceTimer = timer;
  }

  scheduleReconnect() {
    if (this.stopped || this.timer) return;
    const delay = this.backoff;
    this.backoff = Math.min(this.backoff * 2, BACKOFF_MAX_MS);
    this.timer = setTimeout(() => {
      this.timer = 0;
      this.connect();
    }, delay);
  }

  /** The handshake keeps failing: if the HTTP side answers 401 for the socket, ask for a token. */
  async probeAuth() {
    let res;
    try {
      const token = getToken();
      res = await fetch(`/api/ws${token ? `?token=${encodeURIComponent(token)}` : ''}`, { cache: 'no-store' });
    } catch {
      return; // coordinator down: keep retrying quietly
    }
    if (res.status !== 401) return;
    setToken(null);
    const token = await promptForToken('The live connection needs an access token.');
    if (token) this.reconnectNow();
  }

  /** Reconnects at once (e.g. with a new token). A handshake in flight is not aborted
   * (that logs a browser warning): it is replaced as soon as it opens or fails. */
  reconnectNow() {
    this.backoff = BACKOFF_MIN_MS;
    const ws = this.ws;
    if (ws && ws.readyState === WebSocket.CONNECTING) {
      this.pendingReconnect = true;
      return;
    }
    if (ws) {
      this.ws = null;
      ws.onclose = null;
      ws.close();
    }
    this.connect();
  }

  isOpen() {
    return !!this.ws && this.ws.readyState === WebSocket.OPEN;
  }

  /** Sends one JSON message; false if the socket is not open. */
  send(obj) {
    if (!this.isOpen()) return false;
    this.ws.send(JSON.stringify(obj));
    return true;
  }
}
