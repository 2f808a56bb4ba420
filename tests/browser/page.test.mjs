// The trainer page in a real browser: Debian's chromium, headless, driven by playwright-core,
// against a real fluorod on loopback. Checks that the page loads, that frames arrive at the
// session's rate while the pedal is held and stop when it is released, that dragging changes
// the pose and the image, and that the page recovers by itself after the server restarts.
// Saves a screenshot of the page.
//   node page.test.mjs FLUOROD WEB_ROOT OUT_DIR
import { spawn, execFileSync } from 'node:child_process';
import { mkdtempSync, readFileSync, existsSync, mkdirSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';

const [fluorod, webRoot, outDir, haproxyConfig] = process.argv.slice(2);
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

let daemon = await startDaemon(0);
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

  // The server restarts: the page says so, then recreates its session with its pose.
  const port = daemon.port;
  await stopDaemon(daemon);
  check(await until(page, () => /ended the session|lost|cannot be reached/.test(document.getElementById('message').textContent)),
        `a lost server is explained on the page ("${await page.locator('#message').textContent()}")`);
  daemon = await startDaemon(port);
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
      await p3.goto(`http://127.0.0.1:${guarded.port}/#token=${token}`);
      await p3.reload();   // a fragment change alone does not reload the page
      check(await until(p3, () => window.fluoro?.stats().connected), 'with #token= the page opens its session');
      check(!p3.url().includes(token), `the token is gone from the address bar (${p3.url()})`);
      await p3.keyboard.down('Space');
      check(await until(p3, () => window.fluoro.stats().frames > 5), 'frames flow over the token-guarded WebSocket');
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
