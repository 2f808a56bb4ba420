// The conformance test (tests/conformance/run.sh): docs/openapi.yaml and docs/asyncapi.yaml are
// valid documents that agree with the source's constants, and every answer, event and frame a
// wire log recorded (FLUORO_WIRE_LOG=FILE, written by the C++ client library) conforms to them.
//
//   node validate.mjs [--self-test] [--url URL] [--docs DIR] [--source DIR] [--specs-only] [LOG]
//
// The log is JSON Lines:
//   {"kind":"http","method","target","status","content_type","headers":{lower-case},"body"|"body_bytes"}
//   {"kind":"event","session","text"}
//   {"kind":"frame","session","bytes","header":{version, format, frame, ..., projection}}
// An http line is matched to its operation by method and path template (the query stripped,
// empty segments dropped as the server's router does); its status must be one the operation
// declares, its JSON or text body must validate against that response's schema, its declared
// required headers (X-Request-Id on every answer) must be there and valid. An event validates
// against the AsyncAPI event of its `type`; a frame's header against FrameHeader, and its bytes
// must be 152 + payload_bytes. GETs of the page's static files (not /v1, /healthz, /metrics) are
// skipped. A method a path lacks is held to the path's x-fluoro-other-methods answers, a target
// no path has to x-fluoro-unknown-route (a 404 not_found): anything else there fails. A line
// with "request_headers" also has its X-Request-Id echo checked. Before the log, the documents
// themselves: valid OpenAPI 3.1 and AsyncAPI 3.0, every schema compiling under ajv's strict
// mode, their examples valid, an X-Request-Id on every answer, each error answer's codes of its
// status (server/src/errors.cpp), and the constants they repeat equal to the C++ source's
// (kVersion, the frame layout, message limits, device limits, materials, control types).
// Exit status 0 only when there is no failure (1: failures; 2: no log, or bad arguments).
//
// --self-test renames a field in one recorded session answer, in one event (and in one frame
// header when the log has frames) and checks that exactly those lines then fail: the test can
// fail. --url checks that the running server's GET /v1/openapi.json equals docs/openapi.yaml
// ($FLUORO_TOKEN as a bearer token when set).
import fs from 'node:fs';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { isDeepStrictEqual } from 'node:util';

import SwaggerParser from '@apidevtools/swagger-parser';
import { Parser as AsyncApiParser, fromFile } from '@asyncapi/parser';
import Ajv2020 from 'ajv/dist/2020.js';
import addFormats from 'ajv-formats';
import YAML from 'yaml';

const here = path.dirname(fileURLToPath(import.meta.url));

// ---- Arguments ----
const args = { selfTest: false, specsOnly: false, url: '', docs: path.resolve(here, '../../docs'),
  source: path.resolve(here, '../..'), log: '' };
for (let i = 2; i < process.argv.length; ++i) {
  const a = process.argv[i];
  if (a === '--self-test') args.selfTest = true;
  else if (a === '--specs-only') args.specsOnly = true;
  else if (a === '--url') args.url = process.argv[++i] ?? '';
  else if (a === '--docs') args.docs = path.resolve(process.argv[++i] ?? '');
  else if (a === '--source') args.source = path.resolve(process.argv[++i] ?? '');
  else if (a === '-h' || a === '--help') {
    console.log('usage: node validate.mjs [--self-test] [--url URL] [--docs DIR] [--source DIR] [--specs-only] [LOG]');
    process.exit(0);
  } else if (a.startsWith('--')) die(`unknown option ${a}`);
  else args.log = a;
}
if (!args.specsOnly && !args.log) die('give the wire log (FLUORO_WIRE_LOG) to check, or --specs-only');

function die(message) {
  console.error(`conformance: ${message}`);
  process.exit(2);
}

const failures = [];  // {line, where, message}: everything that fails the test
const fail = (line, where, message) => failures.push({ line, where, message });

// ---- The documents ----
const openapiPath = path.join(args.docs, 'openapi.yaml');
const asyncapiPath = path.join(args.docs, 'asyncapi.yaml');
const readYaml = (p) => {
  try {
    return YAML.parse(fs.readFileSync(p, 'utf8'), { maxAliasCount: -1 });
  } catch (e) {
    die(`${p}: ${e.message}`);
  }
};
const openapi = readYaml(openapiPath);
const asyncapi = readYaml(asyncapiPath);

// $ref '#/components/schemas/X' (and asyncapi's './openapi.yaml#/...') become refs into two
// ajv schemas, 'openapi' and 'asyncapi', whose $defs are the documents' component schemas.
function rewriteRefs(node, doc) {
  if (Array.isArray(node)) return node.map((n) => rewriteRefs(n, doc));
  if (!node || typeof node !== 'object') return node;
  const out = {};
  for (const [k, v] of Object.entries(node)) {
    if (k === '$ref' && typeof v === 'string') {
      const m = /^(\.\/openapi\.yaml)?#\/components\/schemas\/(.*)$/.exec(v);
      if (!m) throw new Error(`${doc}: cannot follow $ref ${v}`);
      out[k] = `${m[1] ? 'openapi' : doc}#/$defs/${m[2]}`;
    } else {
      out[k] = rewriteRefs(v, doc);
    }
  }
  return out;
}

const ajv = new Ajv2020({ strict: true, strictTypes: false, strictRequired: false, allErrors: true, allowUnionTypes: true });
addFormats(ajv);
ajv.addFormat('binary', true);
ajv.addVocabulary(['example', 'discriminator', 'xml', 'externalDocs']);
ajv.addSchema({ $id: 'openapi', $defs: rewriteRefs(openapi.components?.schemas ?? {}, 'openapi') });
ajv.addSchema({ $id: 'asyncapi', $defs: rewriteRefs(asyncapi.components?.schemas ?? {}, 'asyncapi') });

// A compiled schema; one that does not compile is a spec failure (once), and fails what it checks.
const compiled = new Map();
const uncompiled = new Set();
function validator(schema, doc) {
  const key = JSON.stringify([doc, schema]);
  if (!compiled.has(key)) {
    try {
      compiled.set(key, ajv.compile(rewriteRefs(schema, doc)));
    } catch (e) {
      if (!uncompiled.has(e.message)) fail(0, `docs/${doc}.yaml`, `a schema does not compile: ${e.message}`);
      uncompiled.add(e.message);
      const never = () => false;
      never.errors = [{ instancePath: '', message: 'cannot be checked: its schema does not compile' }];
      compiled.set(key, never);
    }
  }
  return compiled.get(key);
}
// The ajv errors as "PATH: message" lines (the most specific first, at most 6).
function explain(errors) {
  const seen = new Set();
  const out = [];
  for (const e of errors ?? []) {
    if (e.keyword === 'if' || e.keyword === 'allOf') continue;  // their branches say why
    let what = `${e.instancePath || '/'}: ${e.message}`;
    if (e.params?.additionalProperty) what += ` (${e.params.additionalProperty})`;
    else if (e.params?.allowedValue !== undefined) what += ` (${JSON.stringify(e.params.allowedValue)})`;
    else if (e.params?.allowedValues) what += ` (${e.params.allowedValues.join(', ')})`;
    if (!seen.has(what)) out.push(what);
    seen.add(what);
  }
  return out.length > 6 ? [...out.slice(0, 6), `... ${out.length - 6} more`] : out;
}

// A local JSON pointer of `doc`, or a Reference Object's target merged under its own fields.
function resolve(doc, node) {
  let seen = 0;
  while (node && typeof node === 'object' && typeof node.$ref === 'string' && seen++ < 20) {
    const m = /^#\/(.*)$/.exec(node.$ref);
    if (!m) throw new Error(`cannot resolve ${node.$ref}`);
    let target = doc;
    for (const part of m[1].split('/')) target = target?.[part.replace(/~1/g, '/').replace(/~0/g, '~')];
    if (!target) throw new Error(`${node.$ref} does not exist`);
    const { $ref, ...own } = node;
    node = { ...target, ...own, ...(target.$ref ? { $ref: target.$ref } : {}) };
    if (!target.$ref) delete node.$ref;
  }
  return node;
}

// ---- Spec checks: the documents are valid, and agree with the source ----
async function checkSpecs() {
  const t0 = Date.now();
  try {
    await SwaggerParser.validate(structuredClone(openapi));
  } catch (e) {
    fail(0, 'docs/openapi.yaml', e.message.split('\n').slice(0, 12).join('\n'));
  }
  const { diagnostics } = await fromFile(new AsyncApiParser(), asyncapiPath).parse();
  for (const d of diagnostics.filter((x) => x.severity === 0))
    fail(0, 'docs/asyncapi.yaml', `${d.code}: ${d.message} at /${(d.path ?? []).join('/')}`);
  // Every component schema compiles under ajv's strict mode (no unknown or misspelt keyword).
  for (const [doc, d] of [['openapi', openapi], ['asyncapi', asyncapi]])
    for (const name of Object.keys(d.components?.schemas ?? {}))
      try {
        ajv.compile({ $ref: `${doc}#/$defs/${name}` });
      } catch (e) {
        fail(0, `docs/${doc}.yaml`, `schema ${name} does not compile: ${e.message}`);
      }
  checkResponses();
  checkExamples();
  checkLayouts();
  checkSource();
  return Date.now() - t0;
}

// Each operation's answers, and the answers to other methods (x-fluoro-other-methods).
function* operations() {
  for (const [p, item] of Object.entries(openapi.paths ?? {})) {
    for (const m of ['get', 'put', 'post', 'delete', 'options', 'head', 'patch', 'trace'])
      if (item[m]) yield { path: p, method: m.toUpperCase(), op: item[m], responses: item[m].responses ?? {} };
    if (item['x-fluoro-other-methods'])
      yield { path: p, method: '*', op: null, responses: item['x-fluoro-other-methods'] };
  }
}

// Every answer carries X-Request-Id; a 401 WWW-Authenticate; an error's code maps to its status.
function checkResponses() {
  const statusOf = errorStatuses();
  for (const { path: p, method, responses } of operations()) {
    for (const [status, r0] of Object.entries(responses)) {
      const r = resolve(openapi, r0);
      const where = `${method} ${p} ${status}`;
      const h = Object.fromEntries(Object.entries(r.headers ?? {}).map(([k, v]) => [k.toLowerCase(), resolve(openapi, v)]));
      if (!h['x-request-id']?.required) fail(0, 'docs/openapi.yaml', `${where}: no required X-Request-Id header`);
      if (status === '401' && !h['www-authenticate']?.required)
        fail(0, 'docs/openapi.yaml', `${where}: no required WWW-Authenticate header`);
      if (Number(status) < 400 || !statusOf) continue;
      const codes = errorCodes(r);
      if (!codes) fail(0, 'docs/openapi.yaml', `${where}: an error answer without an Error schema naming its codes`);
      for (const c of codes ?? [])
        if (statusOf[c] !== Number(status))
          fail(0, 'docs/openapi.yaml', `${where}: code ${c} is status ${statusOf[c]} in server/src/errors.cpp`);
    }
  }
  const unknown = resolve(openapi, openapi['x-fluoro-unknown-route'] ?? {});
  if (!errorCodes(unknown)?.includes('not_found')) fail(0, 'docs/openapi.yaml', 'x-fluoro-unknown-route: not a not_found answer');
}

// The codes an error answer's schema allows (from its allOf's const or enum), or null.
function errorCodes(response) {
  const media = Object.values(response.content ?? {})[0];
  const schema = media && resolve(openapi, media.schema ?? {});
  const code = schema?.allOf?.map((s) => s.properties?.error?.properties?.code).find(Boolean);
  if (!code) return null;
  return code.const !== undefined ? [code.const] : code.enum ?? null;
}

// code -> status from server/src/errors.cpp's http_status (null when the source is not here).
function errorStatuses() {
  const text = readSource('server/src/errors.cpp');
  if (!text) return null;
  const body = /int http_status\(ErrorCode c\)\s*\{([\s\S]*?)\n\}/.exec(text)?.[1] ?? '';
  const out = {};
  let pending = [];
  for (const line of body.split('\n')) {
    const c = /case ErrorCode::(\w+):/.exec(line);
    if (c) pending.push(c[1]);
    const r = /return (\d+);/.exec(line);
    if (r) {
      for (const p of pending) out[p] = Number(r[1]);
      pending = [];
    }
  }
  const spec = openapi.components?.schemas?.ErrorCode?.enum ?? [];
  if (!isDeepStrictEqual([...spec].sort(), Object.keys(out).sort()))
    fail(0, 'docs/openapi.yaml', `ErrorCode is [${spec}], server/src/errors.cpp has [${Object.keys(out)}]`);
  return out;
}

// The documents' own examples validate against their schemas.
function checkExamples() {
  for (const { path: p, method, op } of operations()) {
    const body = op?.requestBody && resolve(openapi, op.requestBody);
    for (const [type, media] of Object.entries(body?.content ?? {})) {
      if (media.example === undefined) continue;
      const v = validator(media.schema, 'openapi');
      if (!v(media.example)) fail(0, 'docs/openapi.yaml', `${method} ${p} example (${type}): ${explain(v.errors).join('; ')}`);
    }
  }
  for (const [name, b] of Object.entries(openapi.components?.requestBodies ?? {}))
    for (const media of Object.values(b.content ?? {}))
      if (media.example !== undefined) {
        const v = validator(media.schema, 'openapi');
        if (!v(media.example)) fail(0, 'docs/openapi.yaml', `requestBodies ${name} example: ${explain(v.errors).join('; ')}`);
      }
  for (const [name, m] of Object.entries(asyncapi.components?.messages ?? {}))
    for (const [k, ex] of (m.examples ?? []).entries()) {
      const v = validator(m.payload, 'asyncapi');
      if (!v(ex.payload)) fail(0, 'docs/asyncapi.yaml', `message ${name} example ${k}: ${explain(v.errors).join('; ')}`);
    }
}

// The binary layouts are contiguous, and their decoded schemas have their fields.
function checkLayouts() {
  const msgs = asyncapi.components?.messages ?? {};
  for (const [name, dropped] of [['frame', ['magic']], ['fldp', []]]) {
    const layout = msgs[name]?.['x-fluoro-layout'];
    if (!layout) {
      fail(0, 'docs/asyncapi.yaml', `message ${name}: no x-fluoro-layout`);
      continue;
    }
    let at = 0;
    for (const f of layout.fields) {
      if (f.offset !== at) fail(0, 'docs/asyncapi.yaml', `${name} layout: ${f.field} at ${f.offset}, expected ${at}`);
      at = f.offset + f.size;
    }
    if (at !== layout.size) fail(0, 'docs/asyncapi.yaml', `${name} layout: fields end at ${at}, size is ${layout.size}`);
    const header = resolve(asyncapi, msgs[name].headers ?? {});
    const want = layout.fields.map((f) => f.field).filter((f) => !dropped.includes(f)).sort();
    const have = Object.keys(header.properties ?? {}).sort();
    if (!isDeepStrictEqual(want, have))
      fail(0, 'docs/asyncapi.yaml', `${name}: decoded header fields [${have}] are not the layout's [${want}]`);
  }
}

// The constants the documents repeat, read from the C++ source (skipped where it is not here).
function readSource(rel) {
  try {
    return fs.readFileSync(path.join(args.source, rel), 'utf8');
  } catch {
    return null;
  }
}
function checkSource() {
  const h = readSource('protocol/include/fluoro/protocol/messages.h');
  const cpp = readSource('protocol/src/messages.cpp');
  const devices = readSource('protocol/src/devices.cpp');
  if (!h || !cpp || !devices) {
    console.log('(the C++ source is not beside the documents: its constants are not compared)');
    return;
  }
  const num = (re) => {
    const m = re.exec(h);
    return m ? Number(m[1]) * (m[2] ? Number(m[2]) : 1) : NaN;
  };
  const kVersion = num(/kVersion = (\d+);/);
  const same = (what, spec, source) => {
    if (!isDeepStrictEqual(spec, source)) fail(0, 'docs', `${what}: the documents say ${JSON.stringify(spec)}, the source ${JSON.stringify(source)}`);
  };
  const s = openapi.components.schemas;
  const a = asyncapi.components.schemas;
  const m = asyncapi.components.messages;
  same('openapi info.version (kVersion)', openapi.info?.version, String(kVersion));
  same('asyncapi info.version (kVersion)', asyncapi.info?.version, String(kVersion));
  same('FrameHeader.version (kVersion)', a.FrameHeader?.properties?.version?.const, kVersion);
  same('Index.protocol_version (kVersion)', s.Index?.properties?.protocol_version?.const, kVersion);
  same('frame layout size (FrameHeader::kSize)', m.frame?.['x-fluoro-layout']?.size, num(/kSize = (\d+);/));
  const small = num(/kMaxControlBytes =\s*std::size_t\{(\d+)\} \* (\d+);/);
  const large = 2 ** num(/kMaxDeviceControlBytes = std::size_t\{1\} << (\d+);/);
  for (const [name, msg] of Object.entries(m))
    if (msg['x-fluoro-max-bytes'] !== undefined)
      same(`${name} x-fluoro-max-bytes`, msg['x-fluoro-max-bytes'], ['devices', 'device_points', 'fldp'].includes(name) ? large : small);
  const limits = asyncapi.channels?.session?.['x-fluoro-limits'] ?? {};
  same('x-fluoro-limits.max_control_bytes', limits.max_control_bytes, small);
  same('x-fluoro-limits.max_device_control_bytes', limits.max_device_control_bytes, large);
  same('DeviceSet maxItems (kMaxDevices)', s.DeviceSet?.maxItems, num(/kMaxDevices = (\d+);/));
  same('DevicePoints maxItems (kMaxDevicePoints)', s.DevicePoints?.maxItems, num(/kMaxDevicePoints = (\d+);/));
  same('markers maxItems (kMaxDeviceMarkers)', s.CatheterSpec?.properties?.markers?.maxItems, num(/kMaxDeviceMarkers = (\d+);/));
  same('StentSpec wires maximum (kMaxStentWires)', s.StentSpec?.properties?.wires?.maximum, num(/kMaxStentWires = (\d+);/));
  same('DeviceId pattern (kMaxDeviceIdBytes)', s.DeviceId?.pattern, `^[A-Za-z0-9_.-]{1,${num(/kMaxDeviceIdBytes = (\d+);/)}}$`);
  const names = /device_material_names\(\) \{[\s\S]*?\{([\s\S]*?)\};/.exec(devices)?.[1];
  same('Material enum (device_material_names)', s.Material?.enum, [...(names ?? '').matchAll(/"(\w+)"/g)].map((x) => x[1]));
  const controls = [...cpp.matchAll(/Message<\w+>\{\s*"(\w+)"/g)].map((x) => x[1]);
  same('ControlType enum (kMessages)', [...(a.ControlType?.enum ?? [])].sort(), [...controls].sort());
  const received = (asyncapi.operations?.receiveControl?.messages ?? []).map((r) => r.$ref.split('/').pop());
  same('receiveControl messages (kMessages and fldp)', [...received].sort(), [...controls, 'fldp'].sort());
}

// ---- Routing: an http line's operation ----
const segments = (p) => p.split('/').filter((s) => s.length > 0);
const routes = Object.entries(openapi.paths ?? {}).map(([template, item]) => ({
  template, item, parts: segments(template),
  params: segments(template).filter((s) => s.startsWith('{')).length,
})).sort((x, y) => x.params - y.params);  // concrete paths win over templated ones (OpenAPI)
function route(target) {
  const parts = segments(target.split('?')[0]);
  return routes.find((r) => r.parts.length === parts.length &&
    r.parts.every((s, k) => s.startsWith('{') || s === parts[k])) ?? null;
}
const isStatic = (method, target) => {
  const p = '/' + segments(target.split('?')[0]).join('/');
  return method === 'GET' && !(p === '/v1' || p.startsWith('/v1/') || p === '/healthz' || p === '/metrics');
};

// The content type's entry: the same media type, with each parameter the entry names (the
// answer may have more: a charset).
function mediaFor(content, type) {
  if (!type) return null;
  const parse = (t) => {
    const [base, ...params] = t.split(';').map((x) => x.trim());
    return { base: base.toLowerCase(), params: new Set(params.filter(Boolean).map((p) => p.replace(/^([^=]+)=/, (m, k) => `${k.toLowerCase()}=`))) };
  };
  const got = parse(type);
  const key = Object.keys(content).find((k) => {
    const want = parse(k);
    return want.base === got.base && [...want.params].every((p) => got.params.has(p));
  });
  return key ? { key, media: content[key] } : null;
}

// The eventual events and frames: by the AsyncAPI `type` of each sent message.
const eventSchemas = new Map();
for (const ref of asyncapi.operations?.sendEvent?.messages ?? []) {
  const msg = resolve(asyncapi, { $ref: `#/components/messages/${ref.$ref.split('/').pop()}` });
  let payload = msg.payload;
  const ext = /^\.\/openapi\.yaml(#.*)$/.exec(payload?.$ref ?? '');
  payload = ext ? resolve(openapi, { $ref: ext[1] }) : resolve(asyncapi, payload);
  const type = payload?.properties?.type?.const;
  if (!type) die(`docs/asyncapi.yaml: event ${msg.name} has no type const`);
  eventSchemas.set(type, msg.payload);
}
const frameMessage = asyncapi.components?.messages?.frame ?? {};

// ---- The log ----
function readLog(file) {
  let text;
  try {
    text = fs.readFileSync(file, 'utf8');
  } catch (e) {
    die(`cannot read the wire log ${file}: ${e.message} (was FLUORO_WIRE_LOG set for the tests?)`);
  }
  const lines = [];
  text.split('\n').forEach((raw, k) => {
    if (!raw.trim()) return;
    try {
      lines.push({ n: k + 1, entry: JSON.parse(raw) });
    } catch (e) {
      lines.push({ n: k + 1, entry: null, error: e.message });
    }
  });
  if (lines.length === 0) die(`the wire log ${file} is empty: no test recorded anything (was FLUORO_WIRE_LOG set?)`);
  return lines;
}

// Checks the lines; returns {failures, counts} (counts: what was checked, by operation or event).
function checkLog(lines) {
  const out = [];
  const counts = new Map();
  const count = (key, detail) => {
    const c = counts.get(key) ?? { n: 0, detail: new Map() };
    c.n++;
    if (detail !== undefined) c.detail.set(detail, (c.detail.get(detail) ?? 0) + 1);
    counts.set(key, c);
  };
  for (const { n, entry, error } of lines) {
    const bad = (where, message) => out.push({ line: n, where, message });
    if (!entry) {
      bad('log', `not JSON: ${error}`);
      continue;
    }
    if (entry.kind === 'http') checkHttp(entry, bad, count);
    else if (entry.kind === 'event') checkEvent(entry, bad, count);
    else if (entry.kind === 'frame') checkFrame(entry, bad, count);
    else bad('log', `unknown kind ${JSON.stringify(entry.kind)}`);
  }
  return { failures: out, counts };
}

function checkHttp(e, bad, count) {
  const method = String(e.method ?? '').toUpperCase();
  const target = String(e.target ?? '');
  const status = String(e.status);
  if (!method || !target.startsWith('/') || !/^\d{3}$/.test(status)) return bad('log', 'an http line needs method, target and status');
  if (isStatic(method, target)) return count('(static files, skipped)');
  const r = route(target);
  let response;
  let where;
  if (!r) {
    where = `${method} (no route)`;
    response = status === '404' ? openapi['x-fluoro-unknown-route'] : null;
    if (!response) return bad(`${method} ${target}`, `no operation matches, and the answer is ${status}, not the 404 of an unknown route`);
  } else {
    const op = r.item[method.toLowerCase()];
    where = op ? `${method} ${r.template}` : `${method} ${r.template} (other method)`;
    response = (op ? op.responses : r.item['x-fluoro-other-methods'] ?? {})[status];
    if (!response) {
      const declared = Object.keys(op ? op.responses : r.item['x-fluoro-other-methods'] ?? {}).join(', ');
      return bad(where, `status ${status} is not declared (${declared})`);
    }
  }
  count(where, status);
  response = resolve(openapi, response);
  // Headers: each declared required one, and X-Request-Id on every answer.
  const got = Object.fromEntries(Object.entries(e.headers ?? {}).map(([k, v]) => [k.toLowerCase(), String(v)]));
  const declared = Object.fromEntries(Object.entries(response.headers ?? {}).map(([k, v]) => [k.toLowerCase(), resolve(openapi, v)]));
  if (!declared['x-request-id']) declared['x-request-id'] = resolve(openapi, { $ref: '#/components/headers/X-Request-Id' });
  for (const [name, h] of Object.entries(declared)) {
    if (!(name in got)) {
      if (h.required) bad(where, `header ${name} missing`);
      continue;
    }
    let value = got[name];
    if (['integer', 'number'].includes(h.schema?.type) && /^-?[0-9.eE+-]+$/.test(value)) value = Number(value);
    const v = validator(h.schema ?? {}, 'openapi');
    if (!v(value)) bad(where, `header ${name} ${JSON.stringify(got[name])}: ${explain(v.errors).join('; ')}`);
  }
  const sent = e.request_headers?.['x-request-id'];  // when the log has the request's headers
  if (e.request_headers && got['x-request-id'] !== undefined) {
    const valid = typeof sent === 'string' && /^[A-Za-z0-9._:-]{1,128}$/.test(sent);
    if (valid && got['x-request-id'] !== sent) bad(where, `X-Request-Id ${got['x-request-id']} does not echo the request's ${sent}`);
    if (!valid && !/^[0-9a-f]{16}$/.test(got['x-request-id'])) bad(where, `X-Request-Id ${got['x-request-id']} is not 16 hex characters the server made`);
  }
  // The body (a HEAD answer has none).
  if (method === 'HEAD') return;
  const content = response.content ?? {};
  const hasBody = (e.body !== undefined && e.body !== '') || (e.body_bytes ?? 0) > 0;
  if (Object.keys(content).length === 0) {
    if (hasBody) bad(where, `status ${status} declares no body; the answer has one (${e.content_type})`);
    return;
  }
  const found = mediaFor(content, e.content_type);
  if (!found) return bad(where, `content type ${JSON.stringify(e.content_type ?? null)} is not one of ${Object.keys(content).join(', ')}`);
  const schema = found.media.schema ?? {};
  if (/json/i.test(found.key)) {
    if (typeof e.body !== 'string') return bad(where, 'a JSON answer without its body in the log');
    let body;
    try {
      body = JSON.parse(e.body);
    } catch (x) {
      return bad(where, `the body is not JSON: ${x.message}`);
    }
    const v = validator(schema, 'openapi');
    if (!v(body)) for (const line of explain(v.errors)) bad(where, `body ${line}`);
  } else if (typeof e.body === 'string') {
    const v = validator(schema, 'openapi');
    if (!v(e.body)) for (const line of explain(v.errors)) bad(where, `body ${line}`);
  }
  // A raw render's size follows from its headers.
  const bpp = frameMessage['x-fluoro-bytes-per-pixel']?.[got['x-fluoro-format']];
  if (bpp && e.body_bytes !== undefined && e.body_bytes !== Number(got['x-fluoro-width']) * Number(got['x-fluoro-height']) * bpp)
    bad(where, `${e.body_bytes} bytes of ${got['x-fluoro-format']}, not ${got['x-fluoro-width']} x ${got['x-fluoro-height']} x ${bpp}`);
}

function checkEvent(e, bad, count) {
  let body;
  try {
    body = JSON.parse(e.text);
  } catch (x) {
    return bad('event', `not JSON: ${x.message}`);
  }
  const type = body?.type;
  const schema = eventSchemas.get(type);
  if (!schema) return bad(`event ${JSON.stringify(type)}`, `no such event in docs/asyncapi.yaml (${[...eventSchemas.keys()].join(', ')})`);
  count(`event ${type}`);
  const v = validator(schema, 'asyncapi');
  if (!v(body)) for (const line of explain(v.errors)) bad(`event ${type}`, line);
}

function checkFrame(e, bad, count) {
  const h = e.header;
  count('frame');
  const v = validator(frameMessage.headers ?? {}, 'asyncapi');
  if (!v(h)) for (const line of explain(v.errors)) bad('frame', `header ${line}`);
  const size = frameMessage['x-fluoro-layout']?.size ?? 152;
  if (e.bytes !== size + (h?.payload_bytes ?? NaN)) bad('frame', `${e.bytes} bytes, not ${size} + payload_bytes ${h?.payload_bytes}`);
  const bpp = frameMessage['x-fluoro-bytes-per-pixel']?.[h?.format];
  if (bpp && h.payload_bytes !== h.width * h.height * bpp)
    bad('frame', `payload_bytes ${h.payload_bytes} of ${h.format}, not ${h.width} x ${h.height} x ${bpp}`);
}

// ---- Self-test: renamed fields must fail, on exactly their lines ----
function renameKey(obj, from, to) {
  return Object.fromEntries(Object.entries(obj).map(([k, v]) => [k === from ? to : k, v]));
}
function selfTest(lines) {
  const baseline = new Set(checkLog(lines).failures.map((f) => f.line));
  const mutated = structuredClone(lines);
  const changed = [];
  // A session answer: fps -> frame_rate.
  const session = mutated.find(({ n, entry }) => !baseline.has(n) && entry?.kind === 'http' &&
    /^\/v1\/sessions\/[^/?]+$|^\/v1\/sessions(\?|$)/.test(entry.target) && entry.status < 300 &&
    typeof entry.body === 'string' && /"fps":/.test(entry.body));
  if (session) {
    const b = JSON.parse(session.entry.body);
    if (b.fps !== undefined) {
      session.entry.body = JSON.stringify(renameKey(b, 'fps', 'frame_rate'));
    } else {  // GET /v1/sessions: the first session of the list
      b.sessions[0] = renameKey(b.sessions[0], 'fps', 'frame_rate');
      session.entry.body = JSON.stringify(b);
    }
    changed.push({ n: session.n, what: `${session.entry.method} ${session.entry.target}: fps -> frame_rate` });
  }
  // An event: an ack's applied -> applied_type, else the first field after type.
  const event = mutated.find(({ n, entry }) => !baseline.has(n) && entry?.kind === 'event' && /"type":"ack"/.test(entry.text)) ??
    mutated.find(({ n, entry }) => !baseline.has(n) && entry?.kind === 'event');
  if (event) {
    const b = JSON.parse(event.entry.text);
    const key = b.type === 'ack' ? 'applied' : Object.keys(b).find((k) => k !== 'type');
    event.entry.text = JSON.stringify(renameKey(b, key, `${key}_renamed`));
    changed.push({ n: event.n, what: `event ${b.type}: ${key} -> ${key}_renamed` });
  }
  // A frame header, when the log has frames: payload_bytes -> payload_size.
  const frame = mutated.find(({ n, entry }) => !baseline.has(n) && entry?.kind === 'frame' && entry.header);
  if (frame) {
    frame.entry.header = renameKey(frame.entry.header, 'payload_bytes', 'payload_size');
    changed.push({ n: frame.n, what: 'frame header: payload_bytes -> payload_size' });
  }
  const problems = [];
  if (!session) problems.push('the log has no successful session answer (with fps) to rename a field in');
  if (!event) problems.push('the log has no event to rename a field in');
  const after = new Set(checkLog(mutated).failures.map((f) => f.line));
  const added = [...after].filter((n) => !baseline.has(n)).sort((x, y) => x - y);
  const want = changed.map((c) => c.n).sort((x, y) => x - y);
  if (!isDeepStrictEqual(added, want)) problems.push(`the renamed lines [${want}] should fail alone; the new failures are on lines [${added}]`);
  if ([...baseline].some((n) => !after.has(n))) problems.push('a line that failed before passes after the renames');
  console.log('\n== Self-test: a renamed field fails ==');
  for (const c of changed) console.log(`  line ${c.n}: ${c.what}: ${after.has(c.n) ? 'fails, as it should' : 'PASSES (the test cannot see it)'}`);
  for (const p of problems) fail(0, 'self-test', p);
  if (!problems.length) console.log(`  ok: exactly the ${changed.length} renamed lines fail`);
}

// ---- The served spec equals the YAML ----
async function checkServed(url) {
  const target = url.replace(/\/+$/, '') + '/v1/openapi.json';
  const headers = process.env.FLUORO_TOKEN ? { Authorization: `Bearer ${process.env.FLUORO_TOKEN}` } : {};
  console.log(`\n== GET ${target} ==`);
  let served;
  try {
    const r = await fetch(target, { headers });
    if (r.status !== 200) return fail(0, target, `status ${r.status}: ${(await r.text()).slice(0, 300)}`);
    served = await r.json();
  } catch (e) {
    return fail(0, target, e.message);
  }
  if (isDeepStrictEqual(served, JSON.parse(JSON.stringify(openapi)))) return console.log('  ok: equals docs/openapi.yaml');
  const diff = firstDifference(served, openapi, '');
  fail(0, target, `differs from docs/openapi.yaml at ${diff} (rebuild fluorod after changing the YAML)`);
}
function firstDifference(a, b, at) {
  if (typeof a !== typeof b || Array.isArray(a) !== Array.isArray(b) || a === null || b === null || typeof a !== 'object')
    return isDeepStrictEqual(a, b) ? null : `${at || '/'} (${JSON.stringify(a)?.slice(0, 60)} vs ${JSON.stringify(b)?.slice(0, 60)})`;
  for (const k of new Set([...Object.keys(a), ...Object.keys(b)])) {
    const d = firstDifference(a[k], b[k], `${at}/${k}`);
    if (d) return d;
  }
  return null;
}

// ---- Main ----
const specMs = await checkSpecs();
console.log(`== Specs: docs/openapi.yaml (OpenAPI ${openapi.openapi}), docs/asyncapi.yaml (AsyncAPI ${asyncapi.asyncapi}): ` +
  `${failures.length ? failures.length + ' problem(s)' : 'valid, and in line with the source'} (${specMs} ms) ==`);

let tally = null;  // log lines passed, failed and skipped, for the closing line
if (!args.specsOnly) {
  const lines = readLog(args.log);
  if (args.selfTest) selfTest(lines);
  const { failures: found, counts } = checkLog(lines);
  failures.push(...found);
  console.log(`\n== ${args.log}: ${lines.length} lines ==`);
  const keys = [...counts.keys()].sort();
  for (const k of keys) {
    const c = counts.get(k);
    const detail = [...c.detail.entries()].sort().map(([s, n]) => `${s}x${n}`).join(' ');
    console.log(`  ${String(c.n).padStart(6)}  ${k}${detail ? `  (${detail})` : ''}`);
  }
  const seenOps = new Set(keys.map((k) => k.replace(/ \(other method\)$/, '')));
  const never = [...operations()].filter((o) => o.method !== '*').map((o) => `${o.method} ${o.path}`).filter((k) => !seenOps.has(k));
  const neverEvents = [...eventSchemas.keys()].filter((t) => !counts.has(`event ${t}`));
  console.log(`\n  coverage: ${[...operations()].filter((o) => o.method !== '*').length - never.length} of ` +
    `${[...operations()].filter((o) => o.method !== '*').length} operations, ${eventSchemas.size - neverEvents.length} of ${eventSchemas.size} events, frames ${counts.has('frame') ? 'seen' : 'never seen'}`);
  if (never.length) console.log(`  operations never seen: ${never.join(', ')}`);
  if (neverEvents.length) console.log(`  events never seen: ${neverEvents.join(', ')}`);
  const failed = new Set(found.map((f) => f.line)).size;
  const skipped = counts.get('(static files, skipped)')?.n ?? 0;
  tally = { passed: lines.length - failed - skipped, failed, skipped };
}
if (args.url) await checkServed(args.url);

const specFailures = failures.filter((f) => !f.line).length;
const closing = () => {
  const t = tally ?? { passed: 0, failed: 0, skipped: 0 };
  // The plain closing line: log lines (and spec checks, as failures) passed and failed.
  console.log(`conformance: ${t.passed} passed, ${t.failed + specFailures} failed, ${t.skipped} skipped`);
};
if (failures.length) {
  console.log(`\n== ${failures.length} failure(s) ==`);
  const shown = failures.slice(0, 200);
  for (const f of shown) console.log(`  ${f.line ? `line ${f.line}` : 'spec'}: ${f.where}: ${f.message}`);
  if (failures.length > shown.length) console.log(`  ... and ${failures.length - shown.length} more`);
  const lines = new Set(failures.filter((f) => f.line).map((f) => f.line));
  console.log(`\nconformance: FAILED (${failures.length} failure(s) on ${lines.size} log line(s))`);
  closing();
  process.exit(1);
}
console.log('\nconformance: passed');
closing();
