// The wire format of docs/PROTOCOL.md, for the browser: the binary frame header and REST calls
// whose refusals become readable errors.

export const HEADER_BYTES = 152;
export const FORMATS = { 1: 'jpeg', 2: 'png16', 3: 'raw16', 4: 'float32', 5: 'h264' };
export const KEY_FRAME = 1;   // the header's flags: an h264 IDR

// Decodes one binary WebSocket message: {header, payload (Uint8Array)}. Throws on a bad frame.
export function decodeFrame(buffer) {
  if (buffer.byteLength < HEADER_BYTES) throw new Error(`frame of ${buffer.byteLength} bytes is too short`);
  const v = new DataView(buffer);
  const magic = String.fromCharCode(v.getUint8(0), v.getUint8(1), v.getUint8(2), v.getUint8(3));
  if (magic !== 'FLRO') throw new Error('not a Fluoro frame');
  const header = {
    version: v.getUint16(4, true),
    format: FORMATS[v.getUint16(6, true)],
    frame: Number(v.getBigUint64(8, true)),
    captureUs: Number(v.getBigUint64(16, true)),
    lastSeq: Number(v.getBigUint64(24, true)),
    renderUs: v.getUint32(32, true),
    encodeUs: v.getUint32(36, true),
    width: v.getUint32(40, true),
    height: v.getUint32(44, true),
    payloadBytes: v.getUint32(48, true),
    key: (v.getUint32(52, true) & KEY_FRAME) !== 0,
    projection: Array.from({ length: 12 }, (_, k) => v.getFloat64(56 + 8 * k, true)),
  };
  return { header, payload: new Uint8Array(buffer, HEADER_BYTES, header.payloadBytes) };
}

// A refused request: the HTTP status and the server's {code, field, message}.
export class ApiError extends Error {
  constructor(status, error) {
    super(error.field ? `${error.field}: ${error.message}` : error.message);
    this.status = status;
    this.code = error.code;
    this.field = error.field;
  }
}

// The bearer token of a server started with --auth-token-file: given once in the page's
// fragment (http://host:port/#token=T, never sent to the server or written to its logs),
// then kept for this tab only (sessionStorage) and taken out of the address bar.
export function token() {
  const m = /(?:^#|&)token=([^&]+)/.exec(location.hash);
  if (m) {
    sessionStorage.setItem('fluoro.token', decodeURIComponent(m[1]));
    history.replaceState(null, '', location.pathname + location.search);
  }
  return sessionStorage.getItem('fluoro.token') || '';
}

export async function api(method, path, body) {
  const headers = body === undefined ? {} : { 'Content-Type': 'application/json' };
  if (token()) headers.Authorization = `Bearer ${token()}`;
  const r = await fetch(path, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  if (!r.ok) {
    const e = await r.json().catch(() => ({ error: { code: 'http', field: '', message: r.statusText } }));
    throw new ApiError(r.status, e.error);
  }
  const type = r.headers.get('Content-Type') || '';
  if (r.status === 204) return null;
  return type.startsWith('application/json') ? r.json() : r.blob();
}
