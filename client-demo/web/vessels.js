// A device path through a chain of straight vessel axes (GET /v1/volumes/{id}/vessels), as
// fluoro-trainer builds it (client-demo/trainer/vessel_path.h, the same steps and numbers): the
// axes ordered end to end, their corners rounded with circular fillets that keep within half the
// narrower lumen, resampled at ~1 mm. A wire or catheter laid along it keeps the protocol's bend
// rules (docs/PROTOCOL.md) for a tube up to MAX_TUBE_RADIUS_MM.

export const MAX_TUBE_RADIUS_MM = 1.4;   // an 8 F catheter is 1.33 mm

const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const mul = (s, a) => [s * a[0], s * a[1], s * a[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const norm = (a) => Math.sqrt(dot(a, a));
const unit = (a) => mul(1 / norm(a), a);
const lerp = (a, b, t) => add(a, mul(t, sub(b, a)));

// Where two axes meet: the midpoint of the lines' closest approach, or the midpoint of the two
// facing ends when the lines are near parallel or meet far from where the ends are.
function corner(a0, a1, b0, b1, reach) {
  const mid = mul(0.5, add(a1, b0));
  const u = unit(sub(a1, a0)), v = unit(sub(b1, b0)), w = sub(a0, b0);
  const uv = dot(u, v), den = 1 - uv * uv;
  if (den < 1e-3) return mid;
  const s = (uv * dot(v, w) - dot(u, w)) / den, t = (dot(v, w) - uv * dot(u, w)) / den;
  const c = mul(0.5, add(add(a0, mul(s, u)), add(b0, mul(t, v))));
  return norm(sub(c, mid)) <= reach ? c : mid;
}

// chain: [{label, centreline: [[x,y,z],[x,y,z]], radius_mm}] in the order the device goes.
// Returns {points, stepMm, lengthMm, filletsMm}. Throws an Error naming the label(s) when the
// chain cannot be a path.
export function vesselPath(chain, { stepMm = 1, deviationShare = 0.5, maxFilletMm = 60 } = {}) {
  if (!chain.length) throw new Error('no vessel to follow');
  for (const v of chain) {
    if (norm(sub(v.centreline[1], v.centreline[0])) < 1e-6) throw new Error(`label ${v.label} has no length (one voxel?)`);
  }
  const seg = [];
  chain.forEach((v, k) => {
    let [a, b] = v.centreline;
    if (k === 0 && chain.length > 1) {
      const [n0, n1] = chain[1].centreline;
      if (Math.min(norm(sub(a, n0)), norm(sub(a, n1))) < Math.min(norm(sub(b, n0)), norm(sub(b, n1)))) [a, b] = [b, a];
    } else if (k > 0 && norm(sub(b, seg[k - 1][1])) < norm(sub(a, seg[k - 1][1]))) {
      [a, b] = [b, a];
    }
    seg.push([a, b]);
  });
  const c = [seg[0][0]];
  const radius = [chain[0].radius_mm];
  for (let k = 0; k + 1 < seg.length; k++) {
    const reach = norm(sub(seg[k][1], seg[k + 1][0])) + 2 * Math.max(chain[k].radius_mm, chain[k + 1].radius_mm);
    c.push(corner(seg[k][0], seg[k][1], seg[k + 1][0], seg[k + 1][1], reach));
    radius.push(Math.min(chain[k].radius_mm, chain[k + 1].radius_mm));
  }
  c.push(seg.at(-1)[1]);
  const n = c.length;
  const leg = [], t = new Array(n).fill(0), r = new Array(n).fill(0), theta = new Array(n).fill(0);
  for (let i = 0; i + 1 < n; i++) {
    leg.push(norm(sub(c[i + 1], c[i])));
    if (leg[i] < 1e-6) throw new Error(`label ${chain[Math.min(i, chain.length - 1)].label} meets the next one at its own end`);
  }
  const filletsMm = [];
  for (let i = 1; i + 1 < n; i++) {
    const d0 = unit(sub(c[i], c[i - 1])), d1 = unit(sub(c[i + 1], c[i]));
    theta[i] = Math.acos(Math.max(-1, Math.min(1, dot(d0, d1))));
    const where = `labels ${chain[i - 1].label} and ${chain[i].label}`;
    if (theta[i] > Math.PI * 170 / 180) throw new Error(`${where} turn back on each other (a joint of ${Math.round(theta[i] * 180 / Math.PI)} degrees)`);
    if (theta[i] < 1e-9) continue;
    const half = Math.tan(theta[i] / 2);
    let rr = Math.min(maxFilletMm, deviationShare * radius[i] / (1 - Math.cos(theta[i] / 2)));
    const tMax = Math.min(i === 1 ? leg[0] : 0.5 * leg[i - 1], i + 2 === n ? leg[i] : 0.5 * leg[i]);
    rr = Math.min(rr, tMax / half);
    if (rr < 2 * MAX_TUBE_RADIUS_MM) throw new Error(`${where} meet too sharply for a device (a fillet of ${rr.toFixed(1)} mm fits)`);
    r[i] = rr;
    t[i] = rr * half;
    filletsMm.push(rr);
  }
  // Pieces: a straight run, then the fillet at its end; an arc is p(phi) = centre - R n cos(phi)
  // + R d sin(phi).
  const pieces = [];
  let at = c[0];
  for (let i = 1; i < n; i++) {
    const d0 = unit(sub(c[i], c[i - 1]));
    const end = sub(c[i], mul(t[i], d0));
    if (norm(sub(end, at)) > 1e-9) pieces.push({ p0: at, p1: end, radius: 0, length: norm(sub(end, at)) });
    at = end;
    if (r[i] > 0) {
      const d1 = unit(sub(c[i + 1], c[i]));
      const nn = unit(sub(d1, mul(dot(d1, d0), d0)));
      const p1 = add(c[i], mul(t[i], d1));
      pieces.push({ p0: end, p1, radius: r[i], n: nn, d: d0, centre: add(end, mul(r[i], nn)), length: r[i] * theta[i] });
      at = p1;
    }
  }
  const total = pieces.reduce((s, p) => s + p.length, 0);
  const samples = Math.max(1, Math.round(total / stepMm));
  const ds = total / samples;
  const points = [];
  let k = 0, s0 = 0;
  for (let m = 0; m <= samples; m++) {
    const s = m === samples ? total : m * ds;
    while (k + 1 < pieces.length && s > s0 + pieces[k].length) s0 += pieces[k++].length;
    const p = pieces[k];
    const u = Math.max(0, Math.min(1, (s - s0) / p.length));
    if (p.radius === 0) points.push(lerp(p.p0, p.p1, u));
    else {
      const phi = u * p.length / p.radius;
      points.push(add(add(p.centre, mul(-p.radius * Math.cos(phi), p.n)), mul(p.radius * Math.sin(phi), p.d)));
    }
  }
  return { points, stepMm: ds, lengthMm: total, filletsMm };
}

// The part of a path from arc length s0 to s1 as device points: the samples between, the ends
// interpolated; no piece shorter than half a step at either end. [] when under 1e-3 mm.
export function pathBetween(path, s0, s1) {
  const { points, stepMm } = path;
  const total = stepMm * (points.length - 1);
  s0 = Math.max(0, Math.min(total, s0));
  s1 = Math.max(0, Math.min(total, s1));
  if (points.length < 2 || s1 - s0 < 1e-3) return [];
  const at = (s) => {
    const x = s / stepMm;
    const i = Math.min(points.length - 2, Math.floor(x));
    return lerp(points[i], points[i + 1], x - i);
  };
  const out = [at(s0)];
  const margin = 0.5 * stepMm;
  for (let i = Math.ceil(s0 / stepMm); i < points.length; i++) {
    const s = stepMm * i;
    if (s >= s1 - margin) break;
    if (s > s0 + margin) out.push(points[i]);
  }
  out.push(at(s1));
  return out;
}

// [x, y] pixel of an LPS point through a frame header's 3x4 row-major projection (integers are
// pixel centres).
export function project(m, p) {
  const w = m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11];
  return [(m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3]) / w, (m[4] * p[0] + m[5] * p[1] + m[6] * p[2] + m[7]) / w];
}

// The chains the page offers for a volume: the phantom's routes from the groin when its labels
// are there (1 ascending aorta, 2 arch, 3 descending, 4 brachiocephalic, 9 and 10 the iliacs),
// then each vessel on its own.
const ROUTES = [
  { name: 'right iliac → ascending aorta', labels: [9, 3, 2, 1] },
  { name: 'left iliac → ascending aorta', labels: [10, 3, 2, 1] },
  { name: 'right iliac → brachiocephalic', labels: [9, 3, 2, 4] },
];
export function routes(vessels) {
  const by = new Map(vessels.map((v) => [v.label, v]));
  const out = [];
  for (const r of ROUTES) if (r.labels.every((l) => by.has(l))) out.push({ name: r.name, chain: r.labels.map((l) => by.get(l)) });
  for (const v of vessels) out.push({ name: `label ${v.label} alone`, chain: [v] });
  return out;
}
