// The trainer page in a real browser: Debian's chromium, headless, driven by playwright-core,
// against a real fluorod on loopback. Checks that the page loads, that frames arrive at the
// session's rate while the pedal is held and stop when it is released, that dragging changes
// the pose and the image, that a guidewire advanced along the phantom's aorta moves its tip
// (the tips event) and darkens the image where it lies, and that the page recovers by itself
// after the server restarts; that its frames are H.264 decoded by WebCodecs, showing the image
// the server renders (the decoded luma against the raw16 image of the same spec), with JPEG
// where asked (?format=jpeg). Saves screenshots of the page.
//   node page.test.mjs FLUOROD WEB_ROOT OUT_DIR
import { spawn, execFileSync } from 'node:child_process';
import { mkdtempSync, readFileSync, existsSync, mkdirSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, resolve } from 'node:path';
import { chromium } from 'playwright-core';

const [fluorod, webRoot, outDir, haproxyConfig] = process.argv.slice(2);
// The real CT scans: $FLUORO_DATA_DIR, or ../shared/data beside the checkout.
const dataRoot = process.env.FLUORO_DATA_DIR || resolve(webRoot, '../../../shared/data');
const CHEST = 'ct/chest_ct_lidc_idri_0001';
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
let failures = 0;
function check(ok, what) {
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}`);
  if (!ok) failures++;
}

async function startDaemon(port, extra = []) {
  const dir = mkdtempSync(join(tmpdir(), 'fluoro-browser-'));
  const portFile = join(dir, 'port');
  const p = spawn(fluorod, ['--port', String(port), '--port-file', portFile, '--web-root', webRoot, ...extra],
                  { stdio: ['ignore', 'ignore', 'inherit'] });
  for (let i = 0; i < 200 && !existsSync(portFile); i++) await sleep(50);
  if (!existsSync(portFile)) throw new Error('fluorod did not start');
  return { p, port: Number(readFileSync(portFile, 'utf8')) };
}
async function stopDaemon(d) {
  const exited = new Promise((r) => d.p.on('exit', r));
  d.p.kill('SIGTERM');
  await exited;
}
async function until(page, fn, arg, timeoutMs = 10000) {
  try {
    await page.waitForFunction(fn, arg, { timeout: timeoutMs, polling: 100 });
    return true;
  } catch {
    return false;
  }
}
const stats = (page) => page.evaluate(() => window.fluoro.stats());
// A checksum of the canvas pixels, to tell whether the image changed.
const imageSum = (page) => page.evaluate(() => {
  const c = document.getElementById('image');
  const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let s = 0;
  for (let i = 0; i < d.length; i += 4) s += d[i];
  return s;
});

const devices = (page) => page.evaluate(() => window.fluoro.devices());
// The mean red of the canvas along the path's samples from s0 to s1 mm, dx pixels to the side.
const along = (page, s0, s1, dx) => page.evaluate(([s0, s1, dx]) => {
  const d = window.fluoro.devices();
  const c = document.getElementById('image');
  const img = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let sum = 0, n = 0;
  for (let i = Math.ceil(s0 / d.stepMm); i * d.stepMm <= s1; i++) {
    const [x, y] = window.fluoro.project(d.projection, d.pathPoints[i]);
    const cx = Math.round((x + 0.5) * c.width / d.size[0] - 0.5) + dx, cy = Math.round((y + 0.5) * c.height / d.size[1] - 0.5);
    sum += img[(cy * c.width + cx) * 4];
    n++;
  }
  return sum / n;
}, [s0, s1, dx]);
// In the page: the largest distance between a tip the server reported and the page's own
// projection of the tip it sent, through the same frame's matrix (Infinity: one is missing).
const tipFns = `
  window.tipError = () => {
    const d = window.fluoro.devices();
    if (!d.projection || !d.current.length) return Infinity;
    let worst = 0;
    for (const c of d.current) {
      const t = d.tips.find((x) => x.id === c.id);
      if (!t) return Infinity;
      const own = window.fluoro.project(d.projection, c.points.at(-1));
      worst = Math.max(worst, Math.hypot(t.px[0] - own[0], t.px[1] - own[1]));
    }
    return worst;
  };
  window.tipsMatch = (n, inserted) => {
    const d = window.fluoro.devices();
    return d.current.length === n && d.tips.length === n && (inserted === undefined || d.inserted === inserted) &&
           window.tipError() < 0.05;
  };`;

let daemon = await startDaemon(0, ['--data-root', dataRoot]);
process.on('exit', () => daemon.p.kill('SIGKILL'));   // never leave a daemon behind
const url = `http://127.0.0.1:${daemon.port}/`;
// A fresh profile each run; the flags that work on these machines.
const browser = await chromium.launchPersistentContext(mkdtempSync(join(tmpdir(), 'chromium-')), {
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  headless: true,
  viewport: { width: 1000, height: 640 },
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-background-networking',
         '--disable-component-update', '--disable-sync'],
});
try {
  const page = browser.pages()[0] ?? await browser.newPage();
  page.on('pageerror', (e) => check(false, `no script error on the page (${e.message})`));
  await page.addInitScript(tipFns);
  await page.goto(url);
  check(await until(page, () => window.fluoro?.stats().connected), 'the page loads and opens its session');
  await sleep(700);
  check((await stats(page)).frames === 0, 'no frames while the pedal is up');

  // Pedal down: frames at the session's rate (15 fps).
  await page.keyboard.down('Space');
  await sleep(3000);
  let s = await stats(page);
  console.log(`     pedal down: ${s.frames} frames, ${s.fps.toFixed(1)} fps delivered, pose-to-frame ${s.latencyMs?.toFixed(0)} ms`);
  check(s.fps > 12.5 && s.fps < 16.5, `frames arrive at the session's rate (15 fps requested, ${s.fps.toFixed(1)} measured)`);
  // H.264 through WebCodecs: every frame decoded, and the picture is the server's image.
  const st = await page.evaluate(() => window.fluoro.stream());
  check(st.format === 'h264' && st.decoded >= s.frames - 2 && st.errors === 0 && st.keys >= 1,
        `the frames are H.264 decoded by WebCodecs (${st.format}: ${st.decoded} of ${s.frames} decoded, ${st.keys} key frame(s), ${st.errors} errors)`);
  await page.evaluate(() => window.fluoro.capturePicture());
  check(await until(page, () => window.fluoro.picture() !== null), 'a decoded picture is captured');
  {
    const pic = await page.evaluate(() => window.fluoro.picture());
    const sess = await (await fetch(`${url}v1/sessions/${s.sessionId}`)).json();
    const pick = (o, keys) => Object.fromEntries(keys.map((k) => [k, o[k]]));
    const spec = { volume: sess.volume, pose: sess.pose, detector: sess.detector, method: sess.method,
                   beam: pick(sess.beam, ['kvp', 'ma', 'pulse_ms', 'al_mm', 'cu_mm', 'polychromatic', 'abc']),
                   effects: pick(sess.effects, ['noise', 'blur_px', 'scatter', 'scatter_spr', 'grid', 'collimation']),
                   radiograph: sess.radiograph, format: 'raw16' };
    const r = await fetch(`${url}v1/render`, { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(spec) });
    const raw = Buffer.from(await r.arrayBuffer());
    let sum = 0, worst = 0, lit = 0;
    const n = pic ? pic.width * pic.height : 0;
    for (let k = 0; k < n; k++) {
      const d = Math.abs(pic.grey[k] - raw.readUInt16LE(2 * k) / 257);
      sum += d;
      worst = Math.max(worst, d);
      lit += pic.grey[k] > 16;
    }
    const mean = n ? sum / n : Infinity;
    check(r.ok && raw.length === 2 * n && n === sess.detector.cols * sess.detector.rows && mean < 1.5 && lit > n / 4,
          `the decoded picture (${pic?.width}x${pic?.height}, ${pic?.format}) is the raw16 image of the session's spec: mean |diff| ${mean.toFixed(2)}, worst ${worst.toFixed(0)} grey levels`);
  }

  // Drag to the right: LAO grows and the image changes.
  const before = await imageSum(page);
  const box = await page.locator('#monitor').boundingBox();
  await page.mouse.move(box.x + 256, box.y + 256);
  await page.mouse.down();
  for (let k = 1; k <= 10; k++) await page.mouse.move(box.x + 256 + 10 * k, box.y + 256), await sleep(30);
  await page.mouse.up();
  await sleep(600);
  s = await stats(page);
  check(s.pose.primary_deg >= 25 && s.pose.primary_deg <= 35, `dragging 100 px right turns the C-arm to LAO ${s.pose.primary_deg}°`);
  const server = await (await fetch(`${url}v1/sessions/${s.sessionId}`)).json();
  check(server.pose.primary_deg === s.pose.primary_deg, `the server's pose follows the drag (${server.pose.primary_deg}°)`);
  check((await imageSum(page)) !== before, 'the image changes with the pose');
  mkdirSync(outDir, { recursive: true });
  await page.screenshot({ path: join(outDir, 'web-page.png') });
  console.log(`     screenshot: ${join(outDir, 'web-page.png')}`);

  // Devices: a path up the aorta from the vessel axes, a wire advanced along it (pedal down).
  let dv = await devices(page);
  // The numbers fluoro-trainer's C++ construction gives for the same axes (test_volumes.cpp).
  const same = [420.101, 14.765, 19.446, 20.987];
  check(dv.routes[0] === 'right iliac → ascending aorta' && Math.abs(dv.stepMm - 1) < 0.01 &&
        [dv.lengthMm, ...dv.filletsMm].every((x, k) => Math.abs(x - same[k]) < 0.002) && dv.filletsMm.length === 3,
        `the page offers ${dv.routes.length} vessel paths, the first ${dv.routes[0]}: ${dv.lengthMm.toFixed(3)} mm, fillets ${dv.filletsMm.map((x) => x.toFixed(3)).join(' / ')} mm as the trainer builds it`);
  // Every path it offers keeps the protocol's bend rule for a 1.4 mm tube, cut anywhere.
  const worst = await page.evaluate(async () => {
    const { routes } = await import('./vessels.js');
    const vessels = (await (await fetch('/v1/volumes/phantom/vessels')).json()).vessels;
    let rule = 0, turn = 0, n = 0;
    const angle = (q, i) => {
      if (i === 0 || i + 1 >= q.length) return 0;
      const a = q[i].map((x, k) => x - q[i - 1][k]), b = q[i + 1].map((x, k) => x - q[i][k]);
      const dot = a.reduce((s, x, k) => s + x * b[k], 0) / Math.hypot(...a) / Math.hypot(...b);
      return Math.acos(Math.max(-1, Math.min(1, dot)));
    };
    for (const r of routes(vessels)) {
      const path = window.fluoro.vesselPath(r.chain);
      n++;
      for (let tip = 3; tip < path.lengthMm; tip += 7.37) {
        const q = window.fluoro.pathBetween(path, 0, tip);
        for (let i = 0; i + 1 < q.length; i++) {
          turn = Math.max(turn, angle(q, i));
          const len = Math.hypot(...q[i + 1].map((x, k) => x - q[i][k]));
          rule = Math.max(rule, 1.4 * (Math.tan(angle(q, i) / 2) + Math.tan(angle(q, i + 1) / 2)) / len);
        }
      }
    }
    return { routes: n, rule, turnDeg: turn * 180 / Math.PI };
  });
  check(worst.routes === dv.routes.length && worst.rule < 1 && worst.turnDeg < 10,
        `all ${worst.routes} paths keep the bend rule cut anywhere (at most ${worst.rule.toFixed(3)} of a segment, sharpest joint ${worst.turnDeg.toFixed(2)}°)`);
  check(dv.tips.length === 0 && dv.current.length === 0, 'no devices and no tips before the wire goes in');
  await page.click('#catheter');   // the wire alone first
  await sleep(500);
  const bare = { wire: await along(page, 150, 185, 0), side: await along(page, 150, 185, 25) };
  await page.focus('#inserted');
  for (let k = 0; k < 12; k++) await page.keyboard.press('Shift+ArrowUp');
  check(await until(page, () => tipsMatch(1)), 'the wire goes in with the arrow keys and its tip is reported');
  dv = await devices(page);
  const tip120 = dv.tips.find((t) => t.id === 'wire1')?.px ?? [NaN, NaN];
  check(dv.inserted === 120, `shift+arrow up 12 times inserts 120 mm (${dv.inserted} mm)`);
  for (let k = 0; k < 8; k++) await page.keyboard.press('Shift+ArrowUp');
  const matched = await until(page, () => tipsMatch(1, 200));
  dv = await devices(page);
  const tip200 = dv.tips.find((t) => t.id === 'wire1')?.px ?? [NaN, NaN];
  const errPx = await page.evaluate(() => tipError());
  check(matched && errPx < 0.05, `the reported tip is the wire's tip through the frame's matrix (${errPx.toExponential(1)} px)`);
  const moved = Math.hypot(tip200[0] - tip120[0], tip200[1] - tip120[1]);
  check(moved > 100, `advancing 80 mm moves the tip ${moved.toFixed(0)} px (from ${tip120.map((x) => x.toFixed(1))} to ${tip200.map((x) => x.toFixed(1))})`);
  await sleep(500);
  const wired = { wire: await along(page, 150, 185, 0), side: await along(page, 150, 185, 25) };
  console.log(`     grey on the wire's path ${bare.wire.toFixed(1)} -> ${wired.wire.toFixed(1)}, 25 px beside it ${bare.side.toFixed(1)} -> ${wired.side.toFixed(1)}`);
  check(bare.wire - wired.wire > 15, `the image darkens where the wire lies (${(bare.wire - wired.wire).toFixed(1)} grey levels)`);
  check(Math.abs(bare.side - wired.side) < 5, `and not beside it (${(wired.side - bare.side).toFixed(1)} grey levels)`);
  // The catheter follows: both devices in the list, both tips reported where they are.
  await page.click('#catheter');
  check(await until(page, () => tipsMatch(2)), 'with the catheter both tips are reported where they are');
  const items = await page.locator('#device-list li').allTextContents();
  check(items.length === 2 && items.some((t) => /^wire1 \(guidewire\) tip/.test(t)) && items.some((t) => /^cath1 \(catheter\) tip/.test(t)),
        `the page lists the session's devices (${items.join('; ')})`);
  await page.screenshot({ path: join(outDir, 'web-devices.png') });
  const held = (await devices(page)).inserted;
  const adv = await page.locator('#advance').boundingBox();
  await page.mouse.move(adv.x + adv.width / 2, adv.y + adv.height / 2);
  await page.mouse.down();
  await sleep(1000);
  await page.mouse.up();
  const gain = (await devices(page)).inserted - held;
  check(gain > 15 && gain < 45, `holding Advance for 1 s advances ${gain.toFixed(1)} mm (25 mm/s)`);
  await page.focus('#inserted');
  await page.keyboard.press('Home');
  check(await until(page, () => window.fluoro.devices().current.length === 0 && window.fluoro.devices().tips.length === 0 &&
                    window.fluoro.stats().frames > 0),
        'pulled out, the devices leave the session and its frames');

  // Pedal up: the stream stops and the last image stays.
  await page.keyboard.up('Space');
  await sleep(500);
  const n = (await stats(page)).frames;
  await sleep(1000);
  check((await stats(page)).frames === n, 'frames stop when the pedal is released');
  check((await page.locator('#overlay').textContent()) === 'last image hold', 'the last image is held and labelled');
  s = await stats(page);
  check(s.kermaMgy > 0, `the status line shows the dose (${s.kermaMgy.toFixed(3)} mGy reference air kerma)`);

  // DSA, then an injection under the pedal: the server subtracts and fills the vessels.
  const live = await imageSum(page);
  await page.selectOption('#subtraction', 'dsa');
  await page.keyboard.down('Space');
  await sleep(800);
  await page.click('#inject');
  await sleep(2500);
  await page.evaluate(() => window.scrollTo(0, 0));
  await page.screenshot({ path: join(outDir, 'web-dsa.png') });
  await page.keyboard.up('Space');
  const dsa = await (await fetch(`${url}v1/sessions/${s.sessionId}`)).json();
  check(dsa.subtraction === 'dsa' && dsa.injections.length === 1 && dsa.injections[0].rendered,
        `the DSA control and the injection reach the session (subtraction ${dsa.subtraction}, ${dsa.injections.length} injection)`);
  check(await until(page, () => /Injected/.test(document.getElementById('message').textContent)), 'the page confirms the injection');
  check((await imageSum(page)) !== live, 'the monitor shows the subtracted image');
  await page.selectOption('#subtraction', 'off');

  // The patient breathes and the heart beats on request: the session has them, each frame's
  // motion event reaches the page, and the status line shows the breath.
  await page.check('#breathing');
  await page.check('#heartbeat');
  await page.keyboard.down('Space');
  check(await until(page, () => { const m = window.fluoro.stats().motionSignals; return m?.breathing && m?.cardiac; }, null, 10000),
        'each frame\'s breathing and cardiac signals reach the page');
  const moving = await (await fetch(`${url}v1/sessions/${s.sessionId}`)).json();
  check(moving.motion.respiration.on && moving.motion.cardiac.on, 'the session breathes and beats');
  check(await until(page, () => / · breath \d+ % · ECG phase/.test(document.getElementById('status').textContent)),
        'the status line shows the breath and the ECG phase');
  await page.keyboard.up('Space');
  await page.uncheck('#breathing');
  await page.uncheck('#heartbeat');

  // The session's record on the page: the server's totals, the injection's contrast, and a dose
  // report (RDSR) that downloads from the page and passes dciodvfy.
  s = await stats(page);
  await sleep(1500);   // the last pulses, and the page's next look at the record
  const serverRecord = await (await fetch(`${url}v1/records/${s.sessionId}`)).json();
  check(await until(page, (p) => window.fluoro.stats().sessionRecord?.pulses === p, serverRecord.pulses, 5000),
        `the page has the session's record (${serverRecord.pulses} pulses, ${serverRecord.fluoroscopy.events} fluoroscopy events)`);
  const kermaCell = await page.locator('#record-kerma').textContent();
  check(kermaCell === `${serverRecord.air_kerma_mgy.toFixed(3)} mGy` && serverRecord.air_kerma_mgy > 0,
        `the record table shows the session's Ka,r ("${kermaCell}")`);
  const contrastCell = await page.locator('#record-contrast').textContent();
  check(serverRecord.contrast.injections === 1 && contrastCell.startsWith(`${serverRecord.contrast.ml.toFixed(1)} ml (`),
        `and its contrast ("${contrastCell}")`);
  check(serverRecord.fluoroscopy.events >= 3, `the pedal presses are irradiation events (${serverRecord.fluoroscopy.events})`);
  const [rdsrDownload] = await Promise.all([page.waitForEvent('download'), page.click('#rdsr')]);
  const rdsrFile = join(mkdtempSync(join(tmpdir(), 'fluoro-rdsr-')), rdsrDownload.suggestedFilename());
  await rdsrDownload.saveAs(rdsrFile);
  const rdsrReport = execFileSync('bash', ['-c', `dciodvfy "${rdsrFile}" 2>&1 || true`]).toString();
  check(/XRayRadiationDoseSR/.test(rdsrReport) && !/^Error/m.test(rdsrReport),
        `the dose report downloaded from the page (${rdsrDownload.suggestedFilename()}) passes dciodvfy${/^Error/m.test(rdsrReport) ? `:\n${rdsrReport}` : ''}`);

  // Cases and recorded runs: the phantom's vessels by name; the real chest CT chosen from the
  // list (an operator loaded it), a run recorded under the pedal, downloaded from the page and
  // checked with dicom3tools' dciodvfy.
  const labelText = await page.locator('#label').evaluate((sel) => [...sel.options].map((o) => o.text));
  check(labelText.some((t) => /aorta/.test(t)), `the phantom's vessels are offered by name (${labelText.slice(0, 3).join(', ')}, ...)`);
  check(/^built-in thorax phantom · (LAO|RAO) \d+ (CRA|CAU) \d+ · session /.test(await page.locator('#status').textContent()),
        `the status line names the case and the angles ("${(await page.locator('#status').textContent()).slice(0, 40)}...")`);
  if (!existsSync(join(dataRoot, CHEST))) {
    console.log(`SKIP the chest CT case: ${join(dataRoot, CHEST)} is absent (set FLUORO_DATA_DIR)`);
  } else {
    // The operator's view of the data root: the chest CT's folder, loaded from the list.
    check(await until(page, (p) => [...document.querySelectorAll('#case option')].some((o) => o.value === `file:${p}`), CHEST),
          'the page offers the data root\'s chest CT folder to load');
    const before = (await stats(page)).sessionId;
    await page.selectOption('#case', `file:${CHEST}`);
    check(await until(page, (old) => { const t = window.fluoro.stats(); return t.connected && t.caseId !== 'phantom' && t.sessionId !== old; },
                      before, 60000),
          'choosing it loads the chest CT and opens a session on it');
    const chest = await (await fetch(`${url}v1/volumes/${(await stats(page)).caseId}`)).json();
    check(chest.source === CHEST && chest.dims?.join('x') === '512x512x133', `the case is the chest CT (${chest.source}, ${chest.dims?.join('×')})`);
    s = await stats(page);
    const onChest = await (await fetch(`${url}v1/sessions/${s.sessionId}`)).json();
    check(onChest.volume === chest.id, `the server's session is on the chest CT (${onChest.volume})`);
    check(/^chest_ct_lidc_idri_0001 · /.test(await page.locator('#status').textContent()), 'the status line names the chest case');
    check(chest.runs_identity === 'anonymous' && /runs anonymous$/.test(await page.locator('#case-info').textContent()),
          `the page says its runs are anonymous (fluorod without --runs-identity: "${await page.locator('#case-info').textContent()}")`);
    await page.check('#record');
    await page.keyboard.down('Space');
    check(await until(page, (k) => window.fluoro.stats().frames > k + 8, s.frames, 15000), 'fluoroscopy frames of the chest CT arrive');
    await page.keyboard.up('Space');
    check(await until(page, () => { const r = window.fluoro.stats().runs; return r.length === 1 && !r[0].recording && r[0].frames > 8; }, null, 10000),
          'the page lists one recorded run');
    await sleep(1200);   // a frame still on its way joins the run; the list shows it next second
    const run = (await stats(page)).runs[0];
    await page.screenshot({ path: join(outDir, 'web-chest-run.png') });
    const [download] = await Promise.all([page.waitForEvent('download'), page.click('#runs button')]);
    const file = join(mkdtempSync(join(tmpdir(), 'fluoro-run-')), download.suggestedFilename());
    await download.saveAs(file);
    const report = execFileSync('bash', ['-c', `dciodvfy "${file}" 2>&1 || true`]).toString();
    check(/XAImage/.test(report) && !/^Error/m.test(report),
          `the downloaded run (${download.suggestedFilename()}, ${run.frames} frames) passes dciodvfy${/^Error/m.test(report) ? `:\n${report}` : ''}`);
    const dump = execFileSync('dcmdump', ['+P', 'NumberOfFrames', '+P', 'Rows', '+P', 'PatientName', file]).toString();
    check(new RegExp(`\\[${run.frames}\\]`).test(dump) && /US 512/.test(dump), `dcmdump reads ${run.frames} frames of 512 rows`);
    check(/\[TRAINING\^PATIENT\]/.test(dump) && !/LIDC/.test(dump), 'the run is the anonymous training patient, not the CT\'s');
    await page.uncheck('#record');
    await page.selectOption('#case', 'phantom');   // the restart below recreates the phantom's session
    check(await until(page, () => { const t = window.fluoro.stats(); return t.connected && t.caseId === 'phantom'; }, null, 20000),
          'back on the phantom');
  }

  // The server restarts: the page says so, then recreates its session with its pose.
  const port = daemon.port;
  await stopDaemon(daemon);
  check(await until(page, () => /ended the session|lost|cannot be reached/.test(document.getElementById('message').textContent)),
        `a lost server is explained on the page ("${await page.locator('#message').textContent()}")`);
  daemon = await startDaemon(port, ['--data-root', dataRoot]);
  check(await until(page, () => /no longer exists/.test(document.getElementById('message').textContent) && window.fluoro.stats().connected, null, 15000),
        `the page reconnects by itself ("${await page.locator('#message').textContent()}")`);
  s = await stats(page);
  const again = await (await fetch(`${url}v1/sessions/${s.sessionId}`)).json();
  check(again.pose.primary_deg === s.pose.primary_deg, `the recreated session has the page's pose (${again.pose.primary_deg}°)`);
  await page.keyboard.down('Space');
  const m = (await stats(page)).frames;
  check(await until(page, (k) => window.fluoro.stats().frames > k + 5, m), 'frames flow again after the restart');
  await page.keyboard.up('Space');

  // Two nodes behind HAProxy: the node holding the page's session dies (SIGKILL); the page
  // recreates its session on the other node through the proxy.
  if (haproxyConfig) {
    const nodes = [await startDaemon(0, ['--node-id', 'n1']), await startDaemon(0, ['--node-id', 'n2'])];
    process.on('exit', () => nodes.forEach((n) => n.p.kill('SIGKILL')));
    const proxyPort = 21000 + (process.pid % 20000);
    const cfg = execFileSync('bash', [haproxyConfig, `127.0.0.1:${proxyPort}`,
                                      ...nodes.map((n, k) => `n${k + 1}=127.0.0.1:${n.port}`)]);
    const cfgFile = join(mkdtempSync(join(tmpdir(), 'haproxy-')), 'haproxy.cfg');
    writeFileSync(cfgFile, cfg);
    const proxy = spawn('haproxy', ['-db', '-f', cfgFile], { stdio: 'ignore' });
    process.on('exit', () => proxy.kill('SIGKILL'));
    await sleep(1500);
    const p2 = await browser.newPage();
    await p2.goto(`http://127.0.0.1:${proxyPort}/`);
    check(await until(p2, () => window.fluoro?.stats().connected), 'the page opens a session through HAProxy');
    const first = (await stats(p2)).sessionId;
    const victim = nodes[first.startsWith('n1-') ? 0 : 1];
    victim.p.kill('SIGKILL');
    check(await until(p2, (id) => window.fluoro.stats().connected && window.fluoro.stats().sessionId !== id, first, 15000),
          `after its node died, the page recreated ${first} as ${(await stats(p2)).sessionId} ("${await p2.locator('#message').textContent()}")`);
    await p2.keyboard.down('Space');
    const k = (await stats(p2)).frames;
    check(await until(p2, (n) => window.fluoro.stats().frames > n + 5, k), 'frames flow from the other node');
    await p2.keyboard.up('Space');
    proxy.kill('SIGTERM');
    for (const n of nodes) if (n !== victim) await stopDaemon(n);
  }
  // A server with tokens: the page takes its token from the fragment (kept for the tab, taken
  // out of the address bar), sends it on REST and the WebSocket, and explains a missing one.
  {
    const dir = mkdtempSync(join(tmpdir(), 'fluoro-tokens-'));
    const tokenFile = join(dir, 'tokens.txt');
    const token = 'page-test-token-0123456789';
    writeFileSync(tokenFile, `${token}\n`);
    const guarded = await startDaemon(0, ['--auth-token-file', tokenFile]);
    try {
      const p3 = await browser.newPage();   // a new tab: its sessionStorage starts empty
      await p3.goto(`http://127.0.0.1:${guarded.port}/`);
      check(await until(p3, () => /needs a token/.test(document.querySelector('#message').textContent)),
            `without a token the page says: "${await p3.locator('#message').textContent()}"`);
      await p3.goto(`http://127.0.0.1:${guarded.port}/?format=jpeg#token=${token}`);
      await p3.reload();   // a fragment change alone does not reload the page
      check(await until(p3, () => window.fluoro?.stats().connected), 'with #token= the page opens its session');
      check(!p3.url().includes(token), `the token is gone from the address bar (${p3.url()})`);
      await p3.keyboard.down('Space');
      check(await until(p3, () => window.fluoro.stats().frames > 5), 'frames flow over the token-guarded WebSocket');
      const jpeg = await p3.evaluate(() => window.fluoro.stream());
      check(jpeg.format === 'jpeg' && jpeg.decoded === 0, `with ?format=jpeg the page streams JPEG (${jpeg.format})`);
      await p3.keyboard.up('Space');
      await p3.close();
    } finally {
      await stopDaemon(guarded);
    }
  }
} finally {
  await browser.close();
  await stopDaemon(daemon);
}
console.log(failures ? `${failures} check(s) failed` : 'all checks passed');
process.exit(failures ? 1 : 0);
