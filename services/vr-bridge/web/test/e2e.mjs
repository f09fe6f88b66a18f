// End-to-end browser test of the VR page: headless Chromium (Debian's package) driven by
// playwright-core opens the page served by the bridge, and checks from the page's own state
// (window.__vr) and from screenshots that the scene is drawn and follows the bus; then an
// emulated Quest 2 (Meta's IWER) enters an immersive-vr session and renders frames.
//
//   node test/e2e.mjs http://127.0.0.1:8090/ [artifact dir]
//
// Exits 0 when every check passed; prints one line per check and a closing count.
import { chromium } from 'playwright-core';
import { mkdirSync, readFileSync, writeFileSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';

const here = dirname(fileURLToPath(import.meta.url));
const url = process.argv[2] || 'http://127.0.0.1:8090/';
const artifacts = process.argv[3] || join(here, '../../../../ci-artifacts/vr');
mkdirSync(artifacts, { recursive: true });
const iwer = readFileSync(join(here, '../node_modules/iwer/build/iwer.min.js'), 'utf8');

let passed = 0, failed = 0;
function check(name, ok, detail = '') {
  if (ok) passed++; else failed++;
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${name}${detail ? ` — ${detail}` : ''}`);
  return ok;
}

// Polls fn in the page until it returns a truthy value (generous: the machine is shared).
async function waitFor(page, what, fn, arg, timeoutMs = 60_000) {
  const t0 = Date.now();
  for (;;) {
    const v = await page.evaluate(fn, arg);
    if (v) return v;
    if (Date.now() - t0 > timeoutMs) throw new Error(`timed out waiting for ${what}`);
    await new Promise((r) => setTimeout(r, 250));
  }
}

// Classifies pixels of a PNG screenshot around screen points (a square of `radius` each side),
// or inside screen rectangles ({x0, y0, x1, y1}), in a separate blank page.
async function sampleColours(analyser, png, points, radius = 6) {
  return analyser.evaluate(async ({ b64, points, radius }) => {
    const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
    const bmp = await createImageBitmap(new Blob([bytes], { type: 'image/png' }));
    const c = new OffscreenCanvas(bmp.width, bmp.height);
    const ctx = c.getContext('2d');
    ctx.drawImage(bmp, 0, 0);
    const classify = (r, g, b) => {
      if (r > 110 && r > 1.7 * g && r > 1.7 * b) return 'red';
      if (g > 100 && g > 1.3 * r && g > 1.15 * b) return 'green';
      if (b > 110 && b > 1.4 * r && b > 1.05 * g) return 'blue';
      if (Math.abs(r - g) < 14 && Math.abs(g - b) < 14 && r > 70 && r < 215) return 'grey';
      return 'other';
    };
    const whole = {};
    const all = ctx.getImageData(0, 0, c.width, c.height).data;
    for (let i = 0; i < all.length; i += 4) { const k = classify(all[i], all[i + 1], all[i + 2]); whole[k] = (whole[k] || 0) + 1; }
    const at = {};
    for (const [name, p] of Object.entries(points)) {
      const counts = {};
      const rect = 'x0' in p
        ? [p.x0, p.y0, p.x1, p.y1]
        : [p.x - radius, p.y - radius, p.x + radius, p.y + radius];
      const x0 = Math.max(0, Math.round(rect[0])), y0 = Math.max(0, Math.round(rect[1]));
      const x1 = Math.min(c.width - 1, Math.round(rect[2])), y1 = Math.min(c.height - 1, Math.round(rect[3]));
      if (x1 < x0 || y1 < y0) { at[name] = counts; continue; }
      const d = ctx.getImageData(x0, y0, x1 - x0 + 1, y1 - y0 + 1).data;
      for (let i = 0; i < d.length; i += 4) { const k = classify(d[i], d[i + 1], d[i + 2]); counts[k] = (counts[k] || 0) + 1; }
      at[name] = counts;
    }
    return { whole, at, width: c.width, height: c.height };
  }, { b64: png.toString('base64'), points, radius });
}

const share = (counts, cls) => (counts[cls] || 0) / Object.values(counts).reduce((a, b) => a + b, 0);

const userDataDir = join(tmpdir(), `vr-e2e-${process.pid}`);
const context = await chromium.launchPersistentContext(userDataDir, {
  executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
  headless: true,
  viewport: { width: 1280, height: 800 },
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync',
    // WebGL on the CPU: Chromium only offers SwiftShader when asked explicitly.
    '--use-angle=swiftshader', '--enable-unsafe-swiftshader'],
});
const consoleErrors = [];
let exitCode = 1;
try {
  const analyser = await context.newPage();
  await analyser.setContent('<html><body>analyser</body></html>');
  const page = await context.newPage();
  page.on('console', (m) => { if (m.type() === 'error') consoleErrors.push(m.text()); });
  page.on('pageerror', (e) => consoleErrors.push(String(e)));
  // The console's "Failed to load resource" does not say which: name it.
  page.on('response', (r) => { if (r.status() >= 400) consoleErrors.push(`HTTP ${r.status()} ${r.url()}`); });
  // The emulated headset is installed before the page's own scripts run. Chromium exposes its
  // own navigator.xr (which reports immersive-vr unsupported without a headset), and IWER
  // leaves a native runtime in place unless told to replace it.
  await page.addInitScript({ content: `${iwer}
    window.__iwerDevice = new IWER.XRDevice(IWER.metaQuest2);
    window.__iwerDevice.installRuntime({ forceInstall: true });` });
  await page.goto(url);

  // ---- the scene before any contact
  await waitFor(page, 'connection, robot and trial', () => {
    const s = window.__vr;
    return s && s.connected && s.hello && s.robot.visible && s.trial.received > 0 && s.render.frames > 20;
  }, null, 90_000);
  let s = await page.evaluate(() => window.__vr);
  check('page connected to the bridge and decoded frames without error', s.connected && s.decodeErrors === 0, JSON.stringify(s.frames));
  check('robot built from the URDF description', s.robot.links > 5 && s.robot.shapes > 5, `${s.robot.links} links, ${s.robot.shapes} shapes`);
  // waitFor throws (and the run fails) if the robot is never posed; the check records it.
  const posed = await waitFor(page, 'robot posed from joint states', () => {
    const r = window.__vr.robot;
    return r.poses > 10 && r.armStamp > 0 && r.handStamp > 0 && { poses: r.poses };
  });
  check('robot posed from live arm and hand states', posed.poses > 10, `${posed.poses} poses`);

  // The prior is shown until the first contact: wait for an exploring trial (the synthetic
  // trial loops, so a late start only costs one cycle).
  await waitFor(page, 'a trial in its explore phase', () => window.__vr.trial.phase === 2 && window.__vr.prior.visible, null, 200_000);
  s = await page.evaluate(() => window.__vr);
  check('table drawn', s.table.visible);
  check('red prior hemisphere drawn', s.prior.visible && s.prior.radius > 0 && !s.mesh.visible, `r = ${s.prior.radius}`);
  check('green target marker drawn with the footprint', s.target.visible && s.target.footprint[0] > 0.05, JSON.stringify(s.target.footprint));
  const points = await page.evaluate(() => {
    const s = window.__vr;
    const c = s.prior.center, r = s.prior.radius, t = s.target.position;
    const tc = s.hello.scene.table_center_m, th = s.hello.scene.table_height_m, ts = s.hello.scene.table_size_m;
    // The hemisphere's screen box: the arm's translucent links can stand in front of any one
    // point of it (seen once: the sample above its centre read 'other'), never of all of it.
    const xs = [], ys = [];
    for (const dx of [-r, r]) for (const dy of [-r, r]) for (const dz of [0, r]) {
      const p = s.project([c[0] + dx, c[1] + dy, c[2] + dz]);
      xs.push(p.x); ys.push(p.y);
    }
    return {
      hemisphere: { x0: Math.min(...xs), y0: Math.min(...ys), x1: Math.max(...xs), y1: Math.max(...ys) },
      target: s.project([t[0], t[1], t[2] + 0.002]),
      // A table point away from the hemisphere, the target, the arm and the panels: from the
      // configured eye the status panel hangs over the far right of the table (-y) and the arm
      // stands at the near middle, so the free table is the near left (+y) quarter.
      table: s.project([tc[0] - 0.25 * ts[0], tc[1] + 0.32 * ts[1], th]),
    };
  });
  const shot1 = await page.screenshot({ path: join(artifacts, 'scene-prior.png') });
  const c1 = await sampleColours(analyser, shot1, points);
  // Nothing else is red at this point (the mesh is hidden, checked above): a tenth of the box
  // red is the hemisphere even half behind the arm (unobstructed it is about half the box).
  check('screenshot: red at the hemisphere', share(c1.at.hemisphere, 'red') > 0.1, JSON.stringify(c1.at.hemisphere));
  check('screenshot: green at the target', share(c1.at.target, 'green') > 0.3, JSON.stringify(c1.at.target));
  check('screenshot: grey at the table', share(c1.at.table, 'grey') > 0.5, JSON.stringify(c1.at.table));
  check('screenshot: the robot is drawn (semi-transparent grey-blue pixels beyond the table)', (c1.whole.other || 0) > 2000, JSON.stringify(c1.whole));

  // ---- after contacts: the mesh replaces the hemisphere, with variance colours
  const rev0 = s.mesh.revision;
  await waitFor(page, 'a reconstructed mesh with variance', (rev0) => {
    const m = window.__vr.mesh;
    // Low enough that some of the mesh is clearly blue: the first meshes after a contact only
    // dip to ~0.25 (the mesh has not yet reached the contacts), and a loaded machine can take
    // its screenshot at exactly that moment. At least two uploads, so that the reuse of the
    // buffers can be judged: with no mesh before (rev0 = -1) the first contact mesh (revision
    // 2) passes the revision test alone, and a busy machine can fold enough contacts into it
    // for the variance test too.
    return m.visible && !m.isPrior && m.revision > rev0 + 2 && m.uploads >= 2 && m.varianceMin < 0.1 && m.varianceMax > 0.7 && !window.__vr.prior.visible;
  }, rev0, 90_000);
  s = await page.evaluate(() => window.__vr);
  check('mesh replaced the prior hemisphere', s.mesh.visible && !s.prior.visible, `revision ${s.mesh.revision}, ${s.mesh.triangles} triangles`);
  check('mesh buffers reused across updates (rebuilt only when larger)', s.mesh.uploads > s.mesh.rebuilds && s.mesh.rebuilds <= 2,
    `${s.mesh.uploads} uploads, ${s.mesh.rebuilds} allocations`);
  check('variance spans low to high', s.mesh.varianceMin < 0.3 && s.mesh.varianceMax > 0.7, `${s.mesh.varianceMin.toFixed(3)}..${s.mesh.varianceMax.toFixed(3)}`);
  // The reconstructed mesh lies within the prior's hemisphere (the GP starts from it and the
  // object is inside it), so its pixels are inside the screen box of that hemisphere. Points
  // sampled inside it would miss a thin object or fall behind the arm's translucent links; the
  // whole box is counted instead. Nothing else in the scene is red or blue there (the prior is
  // hidden, checked above; the robot is grey-blue, the panels dark).
  const meshBox = await page.evaluate(() => {
    const s = window.__vr, c = s.prior.center, r = s.prior.radius;
    const xs = [], ys = [];
    for (const dx of [-r, r]) for (const dy of [-r, r]) for (const dz of [0, r]) {
      const p = s.project([c[0] + dx, c[1] + dy, c[2] + dz]);
      xs.push(p.x); ys.push(p.y);
    }
    return { mesh: { x0: Math.min(...xs), y0: Math.min(...ys), x1: Math.max(...xs), y1: Math.max(...ys) } };
  });
  // What the camera sees of each colour depends on which mesh the screenshot caught: with
  // contacts all over the box it saw as little as 89 blue pixels after three, and only blue on
  // the near side after fifty. The synthetic scene now touches only the far half, so the near
  // end stays red; the mesh is still photographed at successive revisions while the refine
  // phase adds contacts, and the check passes when one picture shows both (each is kept).
  const bothColours = (c) => (c.blue || 0) > 100 && (c.red || 0) > 100;
  let inBox = {}, whole = {}, shots = 0, lastRev = -1;
  // At most six: on a slow machine each picture takes seconds.
  while (shots < 6) {
    const m = await page.evaluate(() => window.__vr.mesh);
    if (!m.visible || m.isPrior || m.revision <= lastRev) break; // the refine phase is over
    lastRev = m.revision;
    const shot = await page.screenshot({ path: join(artifacts, shots === 0 ? 'scene-mesh.png' : `scene-mesh-${shots}.png`) });
    shots++;
    const c = await sampleColours(analyser, shot, meshBox);
    inBox = c.at.mesh; whole = c.whole;
    if (bothColours(inBox)) break;
    await new Promise((r) => setTimeout(r, 700)); // a contact and its mesh every 0.5 s
  }
  check('screenshot: the mesh shows blue (low variance) and red (high variance)', bothColours(inBox),
    `picture ${shots} of at most 6 (revision ${lastRev}): in the mesh's box ${JSON.stringify(inBox)}, whole ${JSON.stringify(whole)}`);

  // ---- countdowns follow the trial state
  // Early enough in the refine phase that 2.5 s later it is still on: on a slow machine the
  // mesh pictures above can take most of the phase, and then this waits for the next trial's
  // (the synthetic trial is 4 + 20 + 120 s).
  await waitFor(page, 'the 20 s refine countdown', () => window.__vr.trial.phase === 3 && window.__vr.trial.remaining > 5, null, 200_000);
  const g1 = await page.evaluate(() => ({ ...window.__vr.trial }));
  await new Promise((r) => setTimeout(r, 2500));
  const g2 = await page.evaluate(() => ({ ...window.__vr.trial }));
  check('green countdown shown in the refine phase', g1.countdownColor === '#2bd96b' && /^\[00'[0-2]\d"\]$/.test(g1.countdownText), g1.countdownText);
  check('countdown follows the trial state', Math.abs(g2.remaining - g2.messageRemaining) < 0.6 && g1.remaining - g2.remaining > 1.5 && g1.remaining - g2.remaining < 3.5,
    `${g1.remaining.toFixed(1)} s → ${g2.remaining.toFixed(1)} s (last message ${g2.messageRemaining.toFixed(1)} s)`);
  await waitFor(page, 'the 2 min pick-and-place countdown', () => window.__vr.trial.phase === 4, null, 40_000);
  await new Promise((r) => setTimeout(r, 300));
  const b1 = await page.evaluate(() => ({ ...window.__vr.trial }));
  check('blue 2 min countdown after the green one', b1.countdownColor === '#3d8bff' && /^\[0[12]'\d\d"\]$/.test(b1.countdownText) && b1.remaining > 100, b1.countdownText);
  await page.screenshot({ path: join(artifacts, 'scene-countdown.png') });
  s = await page.evaluate(() => window.__vr);
  check('health panel received', !!s.status && s.status.clients >= 1, s.status ? JSON.stringify({ rtt: s.status.rttMs, stale: s.status.stale }) : 'none');

  // ---- emulated Quest 2: immersive-vr
  await waitFor(page, 'WebXR support', () => window.__vr.xr.supported, null, 20_000);
  await page.click('#enter-vr');
  await waitFor(page, 'an immersive-vr session', () => window.__vr.xr.active, null, 20_000);
  const f0 = await page.evaluate(() => window.__vr.xr.frames);
  await waitFor(page, '60 XR frames', (f0) => window.__vr.xr.frames > f0 + 60, f0, 60_000);
  s = await page.evaluate(() => window.__vr);
  check('IWER device entered immersive-vr and rendered frames', s.xr.active && s.xr.mode === 'immersive-vr' && s.xr.frames > 60, `${s.xr.frames} XR frames, ${s.xr.recenters} re-centre`);
  check('the XR viewpoint was centred on the configured eye', s.xr.recenters >= 1);
  await page.screenshot({ path: join(artifacts, 'scene-xr.png') });
  // In the headset the page's buttons are out of sight (IWER, like the headset, puts the
  // canvas over the page): the session ends from the device, as the headset's system button
  // does, and the page must notice.
  await page.evaluate(() => window.__iwerDevice.activeSession.end());
  await waitFor(page, 'the session to end', () => !window.__vr.xr.active, null, 20_000);
  check('the page left immersive-vr when the headset ended the session',
    await page.evaluate(() => document.getElementById('enter-vr').textContent === 'Enter VR'));
  check('no page or WebXR errors', s.errors.length === 0 && s.xr.errors.length === 0 && consoleErrors.length === 0,
    JSON.stringify({ page: s.errors, xr: s.xr.errors, console: consoleErrors.slice(0, 5) }));
  writeFileSync(join(artifacts, 'page-state.json'), JSON.stringify(await page.evaluate(() => {
    const { project, xrFrameRates, ...rest } = window.__vr;
    return rest;
  }), null, 2));
  exitCode = failed === 0 ? 0 : 1;
} catch (e) {
  failed++;
  console.log(`FAIL ${e.message}`);
  console.log(`console errors: ${JSON.stringify(consoleErrors.slice(0, 10))}`);
} finally {
  await context.close();
  rmSync(userDataDir, { recursive: true, force: true });
}
console.log(`screenshots and page state in ${artifacts}`);
console.log(`${passed} passed, ${failed} failed`);
process.exit(failed === 0 ? exitCode : 1);
