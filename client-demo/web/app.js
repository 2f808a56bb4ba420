// The trainer page: one fluorod session streamed over its WebSocket (docs/PROTOCOL.md).
// - The pedal gates the stream, and the last image stays on screen (last-image hold).
// - C-arm controls send pose messages, coalesced to one per animation frame.
// - A lost connection or session is recovered by itself: the page reattaches, or recreates the
//   session with its settings, and says so in plain words.
import { api, ApiError, decodeFrame, token } from './protocol.js';

const $ = (id) => document.getElementById(id);
const canvas = $('image');
const ctx = canvas.getContext('2d');
const STORE = 'fluoro.session';
const FPS = 15;

// What the trainee has set; a recreated session starts from it.
const saved = JSON.parse(localStorage.getItem(STORE) || 'null');
const state = saved?.state ?? {
  pose: { primary_deg: 0, secondary_deg: 0, sid_mm: 1100, sod_mm: 750, table_mm: [0, 0, 0] },
  detector: { width_mm: 400, height_mm: 400, cols: 512, rows: 512 },
  volume: 'phantom',
};
// Settings added after a saved state was written take their defaults.
state.beam ??= { kvp: 80, ma: 10, abc: false, polychromatic: false };
state.effects ??= { noise: false, scatter_spr: 0, collimation: [0, 0, 0, 0] };
state.subtraction ??= 'off';
let sessionId = saved?.id ?? null;
let ws = null;
let seq = 0;
let pedal = false;
let posePending = false;
const sentAt = new Map();          // seq -> performance.now() of a pose sent
let lastReflected = 0;
const arrivals = [];               // frame arrival times (ms), for the delivered rate
const latencies = [];              // pose-to-frame samples (ms)
let frames = 0, lastFrame = null, fluoroS = 0, kermaMgy = 0, dapGyCm2 = 0, decoding = false, queued = null;
let tube = { kvp: 80, ma: 10 };    // as the server last reported it (the ABC moves it)
let explained = false;             // a closing event already said why the socket ends

function persist() { localStorage.setItem(STORE, JSON.stringify({ id: sessionId, state })); }

function say(text, kind = 'error') {
  const m = $('message');
  m.textContent = text;
  m.className = kind;
}

function overlay() {
  const o = $('overlay');
  o.className = pedal ? 'live' : '';
  o.textContent = pedal ? 'FLUORO' : frames ? 'last image hold' : 'hold the pedal (space) for fluoroscopy';
}

function median(a) {
  if (!a.length) return NaN;
  const s = [...a].sort((x, y) => x - y);
  return s[Math.floor(s.length / 2)];
}

function stats() {
  const now = performance.now();
  while (arrivals.length && arrivals[0] < now - 2000) arrivals.shift();
  const fps = arrivals.length > 1 && pedal ? (arrivals.length - 1) / ((arrivals.at(-1) - arrivals[0]) / 1000) : 0;
  return { sessionId, frames, fps, latencyMs: median(latencies), fluoroS, kermaMgy, pedal, pose: { ...state.pose },
           connected: ws?.readyState === WebSocket.OPEN, lastFrame, tube: { ...tube }, subtraction: state.subtraction };
}
window.fluoro = { stats };   // read by the browser test

function showStatus() {
  const s = stats();
  const lat = Number.isFinite(s.latencyMs) ? `${s.latencyMs.toFixed(0)} ms` : '–';
  $('status').textContent = `session ${sessionId ?? '–'} · ${s.fps.toFixed(1)} fps · pose→frame ${lat}` +
    ` · ${tube.kvp.toFixed(0)} kVp ${tube.ma.toFixed(1)} mA` +
    ` · fluoro ${fluoroS.toFixed(1)} s · Ka,r ${kermaMgy.toFixed(2)} mGy · DAP ${dapGyCm2.toFixed(3)} Gy·cm²`;
}
setInterval(showStatus, 250);

function send(type, fields) {
  if (ws?.readyState !== WebSocket.OPEN) return null;
  const s = ++seq;
  ws.send(JSON.stringify({ type, seq: s, ...fields }));
  return s;
}

function sendPose() {
  const s = send('pose', state.pose);
  if (s !== null) sentAt.set(s, performance.now());
  persist();
}

function schedulePose() {
  if (posePending) return;
  posePending = true;
  requestAnimationFrame(() => { posePending = false; sendPose(); });
}

async function draw(payload) {
  // One decode at a time; a frame that arrives meanwhile replaces the one waiting.
  if (decoding) { queued = payload; return; }
  decoding = true;
  try {
    const bitmap = await createImageBitmap(new Blob([payload], { type: 'image/jpeg' }));
    ctx.drawImage(bitmap, 0, 0, canvas.width, canvas.height);
    bitmap.close();
  } catch (e) {
    say(`A frame could not be decoded: ${e.message}`);
  } finally {
    decoding = false;
    if (queued) { const next = queued; queued = null; draw(next); }
  }
}

function onFrame(data) {
  const { header, payload } = decodeFrame(data);
  const now = performance.now();
  frames++;
  arrivals.push(now);
  lastFrame = header.frame;
  if (header.lastSeq > lastReflected) {
    lastReflected = header.lastSeq;
    if (sentAt.has(header.lastSeq)) {
      latencies.push(now - sentAt.get(header.lastSeq));
      if (latencies.length > 30) latencies.shift();
    }
    for (const k of sentAt.keys()) if (k <= header.lastSeq) sentAt.delete(k);
  }
  overlay();
  draw(payload.slice());
}

function onEvent(e) {
  if (e.type === 'error') {
    say(`The server refused that${e.field ? ` (${e.field})` : ''}: ${e.message}`);
  } else if (e.type === 'injection') {
    say(`Injected ${e.rate_ml_s} ml/s for ${e.duration_s} s into vessel ${e.label}` +
        (e.rendered ? '.' : ' (accepted; this server does not render contrast).'), 'info');
  } else if (e.type === 'closing') {
    explained = true;
    say(`The server ended the session: ${e.message}. Reconnecting…`);
  } else if (e.type === 'state') {
    fluoroS = e.session.fluoro_time_s;
  }
}

function openSocket() {
  // Browsers cannot set a WebSocket's headers: the token goes in the query.
  const auth = token() ? `?token=${encodeURIComponent(token())}` : '';
  const url = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/v1/sessions/${sessionId}/ws${auth}`;
  ws = new WebSocket(url);
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => {
    sendPose();
    if (pedal) send('pedal', { on: true });
  };
  ws.onmessage = (m) => {
    if (typeof m.data === 'string') onEvent(JSON.parse(m.data));
    else {
      try { onFrame(m.data); } catch (e) { say(`A bad frame arrived: ${e.message}`); }
    }
  };
  ws.onclose = (c) => {
    if (!explained) say(`The connection to the server was lost${c.reason ? ` (${c.reason})` : ''}. Reconnecting…`);
    explained = false;
    setTimeout(connect, 1000);
  };
}

async function createSession() {
  const s = await api('POST', '/v1/sessions', {
    volume: state.volume, pose: state.pose, detector: state.detector, fps: FPS,
    stream: 'pedal', pedal: false, format: 'jpeg',
    beam: state.beam, effects: state.effects, subtraction: state.subtraction,
  });
  sessionId = s.id;
  persist();
  return s;
}

// Reattach to the session if the server still has it, else create it again with our settings.
async function connect() {
  try {
    let s = null, note = '';
    if (sessionId) {
      try {
        s = await api('GET', `/v1/sessions/${sessionId}`);
      } catch (e) {
        if (!(e instanceof ApiError && e.status === 404)) throw e;
        const old = sessionId;
        s = await createSession();
        note = `Session ${old} no longer exists on the server; started session ${s.id} with your settings.`;
      }
    } else {
      s = await createSession();
    }
    await loadLabels(s.volume);
    openSocket();
    say(note, 'info');   // clears the loss message, or says what was recreated
  } catch (e) {
    if (e instanceof ApiError && e.status === 401) {
      // No retry: a token will not appear by itself.
      say(`This server needs a token: open the page as ${location.origin}/#token=YOUR_TOKEN (${e.message}).`);
      return;
    }
    say(e instanceof ApiError ? `The server refused the session: ${e.message}. Retrying…`
                              : 'The server cannot be reached. Retrying every second…');
    setTimeout(connect, 1000);
  }
}

async function loadLabels(volume) {
  const v = await api('GET', `/v1/volumes/${volume}`);
  const sel = $('label');
  sel.replaceChildren(...v.labels.map((l) => new Option(`label ${l}`, l)));
  $('inject').disabled = v.labels.length === 0;
}

setInterval(async () => {   // fluoroscopy time, as the console shows it
  if (!sessionId || ws?.readyState !== WebSocket.OPEN) return;
  try {
    const s = await api('GET', `/v1/sessions/${sessionId}`);
    fluoroS = s.fluoro_time_s;
    kermaMgy = s.air_kerma_mgy;
    dapGyCm2 = s.dap_gy_cm2;
    tube = { kvp: s.beam.kvp, ma: s.beam.ma };
  } catch { /* the socket reports losses */ }
}, 1000);

// --- controls -------------------------------------------------------------------------------
function angleText(v, pos, neg) { return v === 0 ? (pos === 'LAO' ? 'AP' : '0°') : `${pos === 'LAO' ? (v > 0 ? 'LAO' : 'RAO') : (v > 0 ? 'CRA' : 'CAU')} ${Math.abs(v)}°`; }

function syncInputs() {
  const p = state.pose;
  $('primary').value = p.primary_deg; $('primary-out').textContent = angleText(p.primary_deg, 'LAO');
  $('secondary').value = p.secondary_deg; $('secondary-out').textContent = angleText(p.secondary_deg, 'CRA');
  $('sid').value = p.sid_mm; $('sid-out').textContent = `${p.sid_mm} mm`;
  $('table-x').value = p.table_mm[0]; $('table-x-out').textContent = `${p.table_mm[0]} mm`;
  $('table-z').value = p.table_mm[2]; $('table-z-out').textContent = `${p.table_mm[2]} mm`;
  $('zoom').value = String(state.detector.width_mm);
  const c = state.effects.collimation[0];
  $('collimation').value = Math.round(c * 100); $('collimation-out').textContent = c ? `${Math.round(c * 100)} %` : 'open';
  $('kvp').value = state.beam.kvp; $('ma').value = state.beam.ma;
  $('abc').checked = state.beam.abc; $('polychromatic').checked = state.beam.polychromatic;
  $('noise').checked = state.effects.noise; $('scatter').checked = state.effects.scatter_spr > 0;
  $('subtraction').value = state.subtraction;
}

function setPose(change) {
  Object.assign(state.pose, change);
  const p = state.pose;
  p.primary_deg = Math.round(Math.max(-120, Math.min(120, p.primary_deg)));
  p.secondary_deg = Math.round(Math.max(-45, Math.min(45, p.secondary_deg)));
  syncInputs();
  schedulePose();
}

$('primary').addEventListener('input', (e) => setPose({ primary_deg: Number(e.target.value) }));
$('secondary').addEventListener('input', (e) => setPose({ secondary_deg: Number(e.target.value) }));
$('sid').addEventListener('input', (e) => setPose({ sid_mm: Number(e.target.value) }));
$('table-x').addEventListener('input', (e) => setPose({ table_mm: [Number(e.target.value), 0, state.pose.table_mm[2]] }));
$('table-z').addEventListener('input', (e) => setPose({ table_mm: [state.pose.table_mm[0], 0, Number(e.target.value)] }));
$('zoom').addEventListener('change', (e) => {
  state.detector.width_mm = state.detector.height_mm = Number(e.target.value);
  send('detector', { width_mm: state.detector.width_mm, height_mm: state.detector.height_mm });
  persist();
});
// Collimation: the server's shutters close in from every edge (the field, the dose and the
// scatter shrink with them).
$('collimation').addEventListener('input', (e) => {
  const v = Number(e.target.value) / 100;
  $('collimation-out').textContent = v ? `${Math.round(v * 100)} %` : 'open';
  setEffects({ collimation: [v, v, v, v] });
});

function setEffects(change) {
  Object.assign(state.effects, change);
  send('effects', change);
  persist();
}
function setBeam(change) {
  Object.assign(state.beam, change);
  send('beam', change);
  persist();
}
$('kvp').addEventListener('change', (e) => setBeam({ kvp: Number(e.target.value) }));
$('ma').addEventListener('change', (e) => setBeam({ ma: Number(e.target.value) }));
$('abc').addEventListener('change', (e) => setBeam({ abc: e.target.checked }));
$('polychromatic').addEventListener('change', (e) => setBeam({ polychromatic: e.target.checked }));
$('noise').addEventListener('change', (e) => setEffects({ noise: e.target.checked }));
$('scatter').addEventListener('change', (e) => setEffects({ scatter_spr: e.target.checked ? 1 : 0 }));
$('subtraction').addEventListener('change', (e) => {
  state.subtraction = e.target.value;
  send('subtraction', { mode: state.subtraction });
  persist();
});
$('mask').addEventListener('click', () => send('mask', {}));

// Drag: rotate (LAO/RAO horizontally, CRA/CAU vertically); shift-drag: pan the table.
let drag = null;
$('monitor').addEventListener('pointerdown', (e) => {
  drag = { x: e.clientX, y: e.clientY, pose: structuredClone(state.pose), shift: e.shiftKey };
  $('monitor').classList.add('dragging');
  $('monitor').setPointerCapture(e.pointerId);
});
$('monitor').addEventListener('pointermove', (e) => {
  if (!drag) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  if (drag.shift) {
    const mmPerPx = state.detector.width_mm / 512 * (state.pose.sod_mm / state.pose.sid_mm);
    setPose({ table_mm: [Math.round(drag.pose.table_mm[0] - dx * mmPerPx), 0, Math.round(drag.pose.table_mm[2] - dy * mmPerPx)] });
  } else {
    setPose({ primary_deg: drag.pose.primary_deg + dx * 0.3, secondary_deg: drag.pose.secondary_deg - dy * 0.3 });
  }
});
for (const end of ['pointerup', 'pointercancel']) {
  $('monitor').addEventListener(end, () => { drag = null; $('monitor').classList.remove('dragging'); });
}

// The pedal: frames only while it is held.
function setPedal(on) {
  if (on === pedal) return;
  pedal = on;
  $('pedal').setAttribute('aria-pressed', String(on));
  send('pedal', { on });
  if (on) arrivals.length = 0;
  overlay();
}
$('pedal').addEventListener('pointerdown', () => setPedal(true));
for (const end of ['pointerup', 'pointerleave', 'pointercancel']) $('pedal').addEventListener(end, () => setPedal(false));
addEventListener('keydown', (e) => {
  if (e.target.tagName === 'INPUT' && e.target.type === 'number') return;
  const step = e.shiftKey ? 10 : 2;
  if (e.code === 'Space') { e.preventDefault(); if (!e.repeat) setPedal(true); }
  else if (e.code === 'ArrowLeft') setPose({ primary_deg: state.pose.primary_deg - step });
  else if (e.code === 'ArrowRight') setPose({ primary_deg: state.pose.primary_deg + step });
  else if (e.code === 'ArrowUp') setPose({ secondary_deg: state.pose.secondary_deg + step });
  else if (e.code === 'ArrowDown') setPose({ secondary_deg: state.pose.secondary_deg - step });
  else return;
  if (e.code.startsWith('Arrow')) e.preventDefault();
});
addEventListener('keyup', (e) => { if (e.code === 'Space') setPedal(false); });
addEventListener('blur', () => setPedal(false));   // a pedal never sticks down

$('inject').addEventListener('click', () => {
  const s = send('inject', { label: Number($('label').value), rate_ml_s: Number($('rate').value),
                             duration_s: Number($('duration').value) });
  if (s === null) say('Not connected: the injection was not sent.');
});

syncInputs();
overlay();
connect();
