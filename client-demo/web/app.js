// The trainer page: one fluorod session streamed over its WebSocket (docs/PROTOCOL.md).
// - The pedal gates the stream, and the last image stays on screen (last-image hold).
// - C-arm controls send pose messages, coalesced to one per animation frame.
// - A lost connection or session is recovered by itself: the page reattaches, or recreates the
//   session with its settings, and says so in plain words.
// - The case (a volume the server has) is chosen from a list; a new case is a new session.
// - With "record" on, each pedal press is a run, listed and downloadable as DICOM XA.
// - A guidewire (and a catheter following it) can be advanced and retracted along a path built
//   from the volume's vessel axes; the session's devices are listed with their tip pixels (the
//   `tips` event) and marked on the image.
// - Frames come as H.264, decoded with WebCodecs (VideoDecoder, optimizeForLatency), where the
//   browser has it: about a tenth of JPEG's bytes. Elsewhere, or with ?format=jpeg, JPEG.
import { api, ApiError, decodeFrame, token } from './protocol.js';
import { pathBetween, project, routes, vesselPath } from './vessels.js';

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
state.effects ??= { noise: false, scatter: false, collimation: [0, 0, 0, 0] };
state.subtraction ??= 'off';
state.record ??= false;
state.motion ??= { respiration: { on: false, hold: false }, cardiac: { on: false } };
let motionSignals = null;          // the last frame's "motion" event
let sessionId = saved?.id ?? null;
let recordId = saved?.record ?? sessionId;  // a recreated session continues this record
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
// The stream's format (chooseFormat) and its decoder. An h264 decoder needs every frame since
// the last IDR: after an error it waits for one and asks the server (`keyframe`).
const VIDEO_CODEC = 'avc1.64002a';  // High profile: what the server's libx264 writes
let streamFormat = 'jpeg';
const video = { decoder: null, needKey: true, decoded: 0, keys: 0, errors: 0, meta: new Map(),
                capture: false, picture: null };
let cases = [];                    // the volumes the server has (GET /v1/volumes)
let runs = [];                     // the session's recorded runs (GET .../runs)
let record = null;                 // the session's record (GET .../record)

// The devices panel: the path the wire follows, how far it is in, and what the session shows.
const WIRE_MIN_MM = 5;             // a shorter wire is taken out of the set
const CATHETER_LAG_MM = 30;        // the catheter's tip this far behind the wire's
const HOLD_MM_S = 25;              // advance or retract speed while a button is held
const dev = {
  routes: [], path: null, inserted: 0, follow: true,
  ids: '',                         // the ids of the set last sent, to tell a new set from a move
  current: [],                     // the devices last sent
  pending: false,                  // a send is scheduled for the next animation frame
  tipsEvent: null,                 // the tips event waiting for its frame
  tips: [], tipsFrame: null, projection: null, size: [512, 512],
};

function persist() { localStorage.setItem(STORE, JSON.stringify({ id: sessionId, record: recordId, state })); }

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
           connected: ws?.readyState === WebSocket.OPEN, lastFrame, tube: { ...tube }, subtraction: state.subtraction,
           caseId: state.volume, cases: cases.map((v) => v.id), record: state.record, runs: structuredClone(runs),
           sessionRecord: structuredClone(record),
           angles: clinicalAngles(state.pose), motion: structuredClone(state.motion),
           motionSignals: structuredClone(motionSignals) };
}
// The C-arm's angles as a radiologist writes them: "LAO 30 CRA 15".
function clinicalAngles(p) {
  const part = (v, pos, neg) => `${v < 0 ? neg : pos} ${Math.abs(Math.round(v))}`;
  return `${part(p.primary_deg, 'LAO', 'RAO')} ${part(p.secondary_deg, 'CRA', 'CAU')}`;
}
function caseName(id) {
  const v = cases.find((c) => c.id === id);
  return v ? (v.name || v.id) : id;
}
function devicesView() {
  return { routes: dev.routes.map((r) => r.name), route: $('device-path').value, inserted: dev.inserted,
           lengthMm: dev.path?.lengthMm ?? 0, stepMm: dev.path?.stepMm ?? 0, pathPoints: dev.path?.points ?? [],
           filletsMm: dev.path?.filletsMm ?? [], follow: dev.follow,
           current: structuredClone(dev.current), tips: structuredClone(dev.tips), tipsFrame: dev.tipsFrame,
           projection: dev.projection, size: dev.size };
}
function streamView() {
  return { format: streamFormat, decoded: video.decoded, keys: video.keys, errors: video.errors };
}
// The browser test's view of a decoded picture: the next one's grey levels (luma), cropped.
function capturePicture() {
  video.picture = null;
  video.capture = true;
}
window.fluoro = { stats, devices: devicesView, vesselPath, pathBetween, project, stream: streamView,
                  capturePicture, picture: () => video.picture };   // read by the browser test

function showStatus() {
  const s = stats();
  const lat = Number.isFinite(s.latencyMs) ? `${s.latencyMs.toFixed(0)} ms` : '–';
  $('status').textContent = `${caseName(state.volume)} · ${s.angles} · session ${sessionId ?? '–'} · ${s.fps.toFixed(1)} fps · pose→frame ${lat}` +
    ` · ${tube.kvp.toFixed(0)} kVp ${tube.ma.toFixed(1)} mA` +
    ` · fluoro ${fluoroS.toFixed(1)} s · Ka,r ${kermaMgy.toFixed(2)} mGy · DAP ${dapGyCm2.toFixed(3)} Gy·cm²` +
    motionText();
}
// The breathing (inspiration share) and the heart's phase of the last frame, when they move.
function motionText() {
  const m = motionSignals;
  if (!m) return '';
  let t = '';
  if (m.breathing) t += ` · breath ${Math.round(m.breathing.signal * 100)} %${m.breathing.hold ? ' (held)' : ''}`;
  if (m.cardiac) t += ` · ECG phase ${m.cardiac.phase.toFixed(2)}`;
  return t;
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

// A decoded picture (an ImageBitmap or a VideoFrame, its top-left width x height shown: an
// h264 picture is padded to even sizes), then a ring around each device's tip, where the
// server says it is in this frame.
function paint(picture, frame) {
  ctx.drawImage(picture, 0, 0, frame.width, frame.height, 0, 0, canvas.width, canvas.height);
  ctx.strokeStyle = '#ffd37a';
  ctx.lineWidth = 1.5;
  for (const t of frame.tips) {
    ctx.beginPath();
    ctx.arc((t.px[0] + 0.5) * canvas.width / frame.width, (t.px[1] + 0.5) * canvas.height / frame.height, 7, 0, 2 * Math.PI);
    ctx.stroke();
  }
}

// H.264 where WebCodecs decodes it (unless the address asks ?format=jpeg), else JPEG.
async function chooseFormat() {
  if (new URLSearchParams(location.search).get('format') === 'jpeg' || !('VideoDecoder' in window)) return 'jpeg';
  try {
    const { supported } = await VideoDecoder.isConfigSupported({ codec: VIDEO_CODEC, optimizeForLatency: true });
    return supported ? 'h264' : 'jpeg';
  } catch {
    return 'jpeg';
  }
}

function resetVideo() {
  if (video.decoder && video.decoder.state !== 'closed') video.decoder.close();
  video.decoder = null;
  video.needKey = true;
  video.meta.clear();
}

async function showVideoFrame(picture) {
  const frame = video.meta.get(picture.timestamp);
  for (const k of video.meta.keys()) if (k <= picture.timestamp) video.meta.delete(k);
  try {
    video.decoded++;
    if (!frame) return;
    paint(picture, frame);
    if (video.capture) {
      video.capture = false;
      const bytes = new Uint8Array(picture.allocationSize());
      const [luma] = await picture.copyTo(bytes);
      const grey = new Uint8Array(frame.width * frame.height);
      for (let y = 0; y < frame.height; y++)
        grey.set(bytes.subarray(luma.offset + y * luma.stride, luma.offset + y * luma.stride + frame.width), y * frame.width);
      video.picture = { frame: frame.number, width: frame.width, height: frame.height, format: picture.format, grey: Array.from(grey) };
    }
  } finally {
    picture.close();
  }
}

// An h264 frame into the decoder, in order; nothing before the first IDR (or after an error,
// until the next one, which the server is asked for).
function decodeVideo(frame) {
  if (video.needKey && !frame.key) return;
  if (!video.decoder) {
    video.decoder = new VideoDecoder({
      output: (picture) => { showVideoFrame(picture); },
      error: (e) => {
        video.errors++;
        say(`A video frame could not be decoded (${e.message}); waiting for a key frame.`);
        video.decoder = null;
        video.needKey = true;
        send('keyframe', {});
      },
    });
    video.decoder.configure({ codec: VIDEO_CODEC, optimizeForLatency: true });
  }
  if (frame.key) video.keys++;
  video.needKey = false;
  video.meta.set(frame.number, frame);
  video.decoder.decode(new EncodedVideoChunk({ type: frame.key ? 'key' : 'delta', timestamp: frame.number, data: frame.payload }));
}

async function draw(frame) {
  if (frame.format === 'h264') return decodeVideo(frame);
  if (video.decoder) resetVideo();  // another format now: a later h264 stream starts afresh
  // One decode at a time; a frame that arrives meanwhile replaces the one waiting.
  if (decoding) { queued = frame; return; }
  decoding = true;
  try {
    const bitmap = await createImageBitmap(new Blob([frame.payload], { type: 'image/jpeg' }));
    paint(bitmap, frame);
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
  // The tips event comes just before its frame; a frame without one has no devices.
  const tips = dev.tipsEvent?.frame === header.frame ? dev.tipsEvent.tips : [];
  dev.tipsEvent = null;
  dev.tips = tips;
  dev.tipsFrame = tips.length ? header.frame : null;
  dev.projection = header.projection;
  dev.size = [header.width, header.height];
  showDevices();
  overlay();
  draw({ payload: payload.slice(), tips, width: header.width, height: header.height,
         format: header.format, key: header.key, number: header.frame });
}

function onEvent(e) {
  if (e.type === 'error') {
    say(`The server refused that${e.field ? ` (${e.field})` : ''}: ${e.message}`);
  } else if (e.type === 'injection') {
    say(`Injected ${e.rate_ml_s} ml/s for ${e.duration_s} s into vessel ${e.label}` +
        (e.rendered ? '.' : ' (accepted; this server does not render contrast).'), 'info');
  } else if (e.type === 'closing') {
    explained = true;
    if (sessionId) say(`The server ended the session: ${e.message}. Reconnecting…`);   // else: a new case
  } else if (e.type === 'state') {
    fluoroS = e.session.fluoro_time_s;
  } else if (e.type === 'tips') {
    dev.tipsEvent = e;
  } else if (e.type === 'motion') {
    motionSignals = e;
  }
}

function openSocket() {
  // Browsers cannot set a WebSocket's headers: the token goes in the query.
  const auth = token() ? `?token=${encodeURIComponent(token())}` : '';
  const url = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/v1/sessions/${sessionId}/ws${auth}`;
  ws = new WebSocket(url);
  ws.binaryType = 'arraybuffer';
  resetVideo();  // a new socket's stream starts at an IDR
  ws.onopen = () => {
    send('format', { format: streamFormat });   // a session reattached may stream another
    sendPose();
    if (pedal) send('pedal', { on: true });
    if (wantedDevices().length) sendDevices(true);   // a recreated session gets them again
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
  // A session recreated continues the lost one's record (when the nodes share a database).
  const target = recordId ? `/v1/sessions?continues=${encodeURIComponent(recordId)}` : '/v1/sessions';
  const s = await api('POST', target, {
    volume: state.volume, pose: state.pose, detector: state.detector, fps: FPS,
    stream: 'pedal', pedal: false, format: streamFormat, record: state.record,
    beam: state.beam, effects: state.effects, subtraction: state.subtraction,
    ...(motionAllowed() ? { motion: state.motion } : {}),
  });
  sessionId = s.id;
  recordId = s.record_id || s.id;
  persist();
  return s;
}

// Reattach to the session if the server still has it, else create it again with our settings.
async function connect() {
  try {
    streamFormat = await chooseFormat();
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
    state.volume = s.volume;
    syncInputs();
    await loadCases(true);
    const vessels = await fetchVessels(s.volume);
    await loadLabels(s.volume, vessels);
    loadVessels(s.volume, vessels);
    runs = [];
    showRuns();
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

// The cases: every volume the server has, by name, the session's selected; for an operator
// also what the data root holds to load (GET /v1/files; a trainee gets 403 and sees none).
let rootFiles = [];
async function loadCases(withFiles = false) {
  cases = (await api('GET', '/v1/volumes')).volumes;
  if (withFiles) {
    try {
      rootFiles = (await api('GET', '/v1/files')).files;
    } catch (e) {
      if (!(e instanceof ApiError && e.status === 403)) throw e;
      rootFiles = [];
    }
  }
  const loaded = new Set(cases.map((v) => v.source));
  const loadable = rootFiles.filter((f) => !loaded.has(f.path));
  const sel = $('case');
  const shown = [...cases.map((v) => `${v.id}:${v.state}`), ...loadable.map((f) => f.path)].join(',');
  if (sel.dataset.shown !== shown) {
    sel.dataset.shown = shown;
    const here = Object.assign(document.createElement('optgroup'), { label: 'On the server' });
    here.append(...cases.map((v) => {
      const o = new Option(`${v.name || v.id}${v.dims ? ` (${v.dims.join('×')})` : ''}`, v.id);
      o.disabled = v.state !== 'ready';
      return o;
    }));
    const root = Object.assign(document.createElement('optgroup'), { label: 'Load from the data root' });
    root.append(...loadable.map((f) => new Option(
      `${f.path} (${f.kind === 'dicom' ? `${f.files} DICOM files` : `${(f.bytes / 1048576).toFixed(0)} MB`})`, `file:${f.path}`)));
    sel.replaceChildren(here, ...(loadable.length ? [root] : []));
  }
  sel.value = state.volume;
  const v = cases.find((c) => c.id === state.volume);
  // Whose name the recorded runs carry (fluorod --runs-identity): an educator shares them knowingly.
  const who = v?.runs_identity === 'patient' ? ", runs carry the CT's patient" : ', runs anonymous';
  $('case-info').textContent = v ? `${v.source}${v.labels.length ? `, ${v.labels.length} vessel labels` : ', no vessel labels'}${who}` : '';
}
setInterval(() => { if (sessionId) loadCases().catch(() => {}); }, 3000);   // volumes loaded meanwhile

// Another case: a new session on its volume (a session's volume is fixed); the old one ends.
// A file from the data root is loaded first (POST /v1/volumes: it answers once on the GPU).
$('case').addEventListener('change', async (e) => {
  const sel = e.target;
  let volume = sel.value;
  if (volume.startsWith('file:')) {
    const path = volume.slice(5);
    sel.disabled = true;
    say(`Loading ${path}…`, 'info');
    try {
      volume = (await api('POST', '/v1/volumes', { path })).id;
      await loadCases(true);
    } catch (err) {
      say(`${path} could not be loaded: ${err.message}`);
      sel.value = state.volume;
      return;
    } finally {
      sel.disabled = false;
    }
  }
  const old = sessionId;
  state.volume = volume;
  sessionId = null;
  recordId = null;
  motionSignals = null;
  syncInputs();
  persist();
  say(`Opening ${caseName(state.volume)}…`, 'info');
  explained = true;   // the old socket's close is ours
  if (old) api('DELETE', `/v1/sessions/${old}`).catch(() => {});
  if (ws) ws.close(); else connect();
});

// A volume's vessels ({label, name, ...}); one without labels has none (404).
async function fetchVessels(volume) {
  try {
    return (await api('GET', `/v1/volumes/${volume}/vessels`)).vessels;
  } catch (e) {
    if (!(e instanceof ApiError && e.status === 404)) throw e;
    return [];
  }
}

// The injection's vessels, by name where the volume names them.
async function loadLabels(volume, vessels) {
  const v = await api('GET', `/v1/volumes/${volume}`);
  const names = new Map(vessels.map((x) => [x.label, x.name]));
  const sel = $('label');
  sel.replaceChildren(...v.labels.map((l) => new Option(names.get(l) ? `${names.get(l)} (${l})` : `label ${l}`, l)));
  $('inject').disabled = v.labels.length === 0;
}

// The routes the volume's vessel axes allow.
function loadVessels(volume, vessels) {
  dev.routes = routes(vessels);
  const sel = $('device-path');
  const keep = state.devicePath;
  sel.replaceChildren(...dev.routes.map((r) => new Option(r.name, r.name)));
  if (keep && dev.routes.some((r) => r.name === keep)) sel.value = keep;
  const none = dev.routes.length === 0;
  for (const id of ['device-path', 'inserted', 'advance', 'retract', 'catheter']) $(id).disabled = none;
  $('devices-hint').textContent = none ? `Volume ${volume} has no vessel labels: no path to follow.`
    : 'Hold a button, or focus the slider and use the arrow keys (shift: 10 mm).';
  choosePath(false);
}

setInterval(async () => {   // fluoroscopy time, as the console shows it
  if (!sessionId || ws?.readyState !== WebSocket.OPEN) return;
  try {
    const s = await api('GET', `/v1/sessions/${sessionId}`);
    fluoroS = s.fluoro_time_s;
    kermaMgy = s.air_kerma_mgy;
    dapGyCm2 = s.dap_gy_cm2;
    tube = { kvp: s.beam.kvp, ma: s.beam.ma };
    const listed = (await api('GET', `/v1/sessions/${sessionId}/runs`)).runs;
    if (JSON.stringify(listed) !== JSON.stringify(runs)) { runs = listed; showRuns(); }
    record = await api('GET', `/v1/sessions/${sessionId}/record`);
    showRecord();
  } catch { /* the socket reports losses */ }
}, 1000);

// --- recorded runs ----------------------------------------------------------------------------
function showRuns() {
  const list = $('runs');
  list.replaceChildren(...runs.map((r) => {
    const li = document.createElement('li');
    const what = r.subtraction === 'dsa' ? 'DSA' : 'fluoro';
    li.textContent = `Run ${r.run}: ${what}, ${r.frames} frames, ${r.duration_s.toFixed(1)} s, ` +
      `Ka,r ${r.air_kerma_mgy.toFixed(3)} mGy${r.recording ? ' (recording)' : ''}${r.truncated ? ' (recording budget full: cut short)' : ''} `;
    const b = Object.assign(document.createElement('button'), { type: 'button', textContent: 'download .dcm' });
    b.disabled = r.frames === 0;
    b.addEventListener('click', () => download(r));
    li.append(b);
    return li;
  }));
}
// The file goes through fetch, so that a token-guarded server gets its header too.
async function download(r) {
  try {
    const res = await fetch(r.dicom, { headers: token() ? { Authorization: `Bearer ${token()}` } : {} });
    if (!res.ok) throw new Error((await res.json()).error?.message ?? `HTTP ${res.status}`);
    const a = Object.assign(document.createElement('a'), {
      href: URL.createObjectURL(await res.blob()), download: `fluoro-${sessionId}-run${r.run}.dcm` });
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  } catch (e) {
    say(`Run ${r.run} could not be downloaded: ${e.message}`);
  }
}
// --- the session's record: what a lab keeps of the procedure ----------------------------------
function showRecord() {
  if (!record) return;
  const f = record.fluoroscopy, a = record.acquisition, c = record.contrast;
  $('record-time').textContent = `${record.fluoro_time_s.toFixed(1)} s (fluoroscopy ${f.time_s.toFixed(1)} s, acquisition ${a.time_s.toFixed(1)} s)`;
  $('record-kerma').textContent = `${record.air_kerma_mgy.toFixed(3)} mGy`;
  $('record-dap').textContent = `${record.dap_gy_cm2.toFixed(4)} Gy·cm²`;
  $('record-events').textContent = `${f.events} fluoroscopy, ${a.events} acquisition`;
  $('record-contrast').textContent = `${c.ml.toFixed(1)} ml` + (c.vessels.length
    ? ` (${c.vessels.map((v) => `${v.vessel ?? `label ${v.label}`} ${v.ml.toFixed(1)} ml`).join(', ')})` : '');
  $('record-runs').replaceChildren(...record.runs.map((r) => {
    const tr = document.createElement('tr');
    for (const v of [`${r.run}${r.subtraction === 'dsa' ? ' (DSA)' : ''}`, r.frames, r.air_kerma_mgy.toFixed(3), r.dap_gy_cm2.toFixed(4)])
      tr.append(Object.assign(document.createElement('td'), { textContent: String(v) }));
    return tr;
  }));
}
// The dose report as DICOM (an X-Ray Radiation Dose SR), through fetch for the token's header.
$('rdsr').addEventListener('click', async () => {
  if (!sessionId) return;
  try {
    const res = await fetch(`/v1/records/${sessionId}/rdsr`, { headers: token() ? { Authorization: `Bearer ${token()}` } : {} });
    if (!res.ok) throw new Error((await res.json()).error?.message ?? `HTTP ${res.status}`);
    const a = Object.assign(document.createElement('a'), {
      href: URL.createObjectURL(await res.blob()), download: `fluoro-${sessionId}-rdsr.dcm` });
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  } catch (e) {
    say(`The dose report could not be downloaded: ${e.message}`);
  }
});
$('record').addEventListener('change', (e) => {
  state.record = e.target.checked;
  send('record', { on: state.record });
  persist();
});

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
  $('noise').checked = state.effects.noise; $('scatter').checked = !!state.effects.scatter || state.effects.scatter_spr > 0;
  $('subtraction').value = state.subtraction;
  $('record').checked = state.record;
  const m = state.motion, allowed = motionAllowed();
  $('breathing').checked = m.respiration.on && allowed;
  $('breath-hold').checked = m.respiration.hold;
  $('heartbeat').checked = m.cardiac.on && allowed;
  for (const id of ['breathing', 'breath-hold', 'heartbeat']) $(id).disabled = !allowed;
  $('motion-hint').hidden = allowed;
}

// The phantom knows where its diaphragm, spine and heart are; a CT's session would need them.
function motionAllowed() { return state.volume === 'phantom'; }
function setMotion(change) {
  for (const k of ['respiration', 'cardiac']) Object.assign(state.motion[k], change[k] ?? {});
  if (!change.respiration?.on && !change.cardiac?.on && !state.motion.respiration.on && !state.motion.cardiac.on)
    motionSignals = null;
  send('motion', change);
  persist();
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
$('scatter').addEventListener('change', (e) => setEffects({ scatter: e.target.checked, scatter_spr: 0 }));
$('subtraction').addEventListener('change', (e) => {
  state.subtraction = e.target.value;
  send('subtraction', { mode: state.subtraction });
  persist();
});
$('mask').addEventListener('click', () => send('mask', {}));
$('breathing').addEventListener('change', (e) => setMotion({ respiration: { on: e.target.checked } }));
$('breath-hold').addEventListener('change', (e) => setMotion({ respiration: { hold: e.target.checked } }));
$('heartbeat').addEventListener('change', (e) => setMotion({ cardiac: { on: e.target.checked } }));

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
  if (e.target.id === 'inserted' && e.code.startsWith('Arrow')) {   // the slider's arrows move the wire
    e.preventDefault();
    setInserted(dev.inserted + (e.code === 'ArrowUp' || e.code === 'ArrowRight' ? step : -step));
    return;
  }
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

// --- devices ----------------------------------------------------------------------------------
// A 0.035" nitinol guidewire with a 30 mm Pt-W tip along the chosen path, its tip `inserted` mm
// from the path's start; a 5 F catheter (two Pt-Ir bands) 30 mm behind it. Points to the um.
const um = (p) => p.map((q) => q.map((x) => Math.round(x * 1000) / 1000));
function wantedDevices() {
  if (!dev.path) return [];
  const out = [];
  const wire = dev.inserted, cath = dev.inserted - CATHETER_LAG_MM;
  if (dev.follow && cath >= WIRE_MIN_MM) {
    out.push({ id: 'cath1', kind: 'catheter', points: um(pathBetween(dev.path, 0, cath)), outer_mm: 1.67, inner_mm: 1.07,
               material: 'pebax_baso4_30', markers: [{ at_mm: 1.5, length_mm: 1, material: 'pt_ir' },
                                                     { at_mm: 21.5, length_mm: 1, material: 'pt_ir' }] });
  }
  if (wire >= WIRE_MIN_MM) {
    out.push({ id: 'wire1', kind: 'guidewire', points: um(pathBetween(dev.path, 0, wire)), diameter_mm: 0.89,
               material: 'nitinol', tip: { length_mm: 30, material: 'pt_w' } });
  }
  return out;
}

// A new set (a device in or out, a new path) goes as `devices`; a move as one `device_points`
// a device.
function sendDevices(whole = false) {
  const want = wantedDevices();
  const ids = want.map((d) => d.id).join(',');
  if (whole || ids !== dev.ids) {
    if (send('devices', { devices: want }) === null) return;
  } else {
    for (const d of want) {
      const before = dev.current.find((c) => c.id === d.id);
      if (JSON.stringify(before?.points) !== JSON.stringify(d.points)) send('device_points', { id: d.id, points: d.points });
    }
  }
  dev.ids = ids;
  dev.current = want;
}

function scheduleDevices() {
  if (dev.pending) return;
  dev.pending = true;
  requestAnimationFrame(() => { dev.pending = false; sendDevices(); });
}

function setInserted(mm) {
  const max = dev.path ? Math.floor(dev.path.lengthMm) : 0;
  dev.inserted = Math.max(0, Math.min(max, mm));
  $('inserted').max = String(max);
  $('inserted').value = String(Math.round(dev.inserted));
  $('inserted-out').textContent = `${Math.round(dev.inserted)} mm`;
  state.deviceInserted = dev.inserted;
  persist();
  scheduleDevices();
}

function choosePath(send) {
  const r = dev.routes.find((x) => x.name === $('device-path').value);
  try {
    dev.path = r ? vesselPath(r.chain) : null;
  } catch (e) {
    dev.path = null;
    say(`No device path along ${r.name}: ${e.message}`);
  }
  state.devicePath = r?.name;
  if (send) {
    dev.ids = '';   // a new path: the whole set again
    setInserted(dev.inserted);
  } else {
    dev.inserted = Math.min(state.deviceInserted ?? 0, dev.path ? Math.floor(dev.path.lengthMm) : 0);
    setInserted(dev.inserted);
  }
}

function showDevices() {
  const list = $('device-list');
  const text = dev.tips.map((t) => {
    const d = dev.current.find((c) => c.id === t.id);
    return `${t.id}${d ? ` (${d.kind})` : ''} tip ${t.px[0].toFixed(1)}, ${t.px[1].toFixed(1)} px`;
  });
  if (list.dataset.text === text.join('|')) return;
  list.dataset.text = text.join('|');
  list.replaceChildren(...text.map((x) => Object.assign(document.createElement('li'), { textContent: x })));
}

$('device-path').addEventListener('change', () => choosePath(true));
$('inserted').addEventListener('input', (e) => setInserted(Number(e.target.value)));
$('catheter').addEventListener('change', (e) => { dev.follow = e.target.checked; scheduleDevices(); });
// Held buttons move the wire at HOLD_MM_S, each animation frame by the time since the last.
for (const [id, sign] of [['advance', 1], ['retract', -1]]) {
  let hold = null;
  const step = (now) => {
    if (!hold) return;
    setInserted(dev.inserted + sign * HOLD_MM_S * (now - hold.t) / 1000);
    hold.t = now;
    hold.raf = requestAnimationFrame(step);
  };
  $(id).addEventListener('pointerdown', () => {
    setInserted(dev.inserted + sign * 2);   // a click moves 2 mm at least
    hold = { t: performance.now() };
    hold.raf = requestAnimationFrame(step);
  });
  for (const end of ['pointerup', 'pointerleave', 'pointercancel']) {
    $(id).addEventListener(end, () => { if (hold) cancelAnimationFrame(hold.raf); hold = null; });
  }
}

$('inject').addEventListener('click', () => {
  const s = send('inject', { label: Number($('label').value), rate_ml_s: Number($('rate').value),
                             duration_s: Number($('duration').value) });
  if (s === null) say('Not connected: the injection was not sent.');
});

syncInputs();
overlay();
connect();
