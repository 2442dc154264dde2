// The dashboard in headless Chromium against a real `carpal serve --clock virtual` (simulated
// robot, temporary database). Screenshots of each page go to artifacts/.
import { test, before, after } from 'node:test';
import assert from 'node:assert/strict';
import { mkdirSync, mkdtempSync, readFileSync, rmSync, writeFileSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join } from 'node:path';
import { chromium } from 'playwright-core';
import { startServer, apiClient, writeLock, ADMIN_PASSWORD, CHROMIUM_ARGS, ROOT } from './server.mjs';

const ART = join(ROOT, 'tests', 'browser', 'artifacts');
mkdirSync(ART, { recursive: true });
let server; let admin; let ctx; let page; let profile;
const foreign = []; // requests to anywhere but the server
const apiRequests = []; // every request the page (and its workers) made to the API
const inFlight = new Set(); // the page's API requests not answered yet
// A full page load of a route (a hash-only change to the current URL would not re-render),
// once the requests in flight are answered (up to 3 s): a load cuts them off, and the last
// step counts requests that never settle.
const open = async (hash) => {
  for (let i = 0; i < 60 && inFlight.size; i++) await new Promise((r) => setTimeout(r, 50));
  await page.goto(`${server.base}/?load=${Date.now()}#${hash}`);
};
const shot = (name) => page.screenshot({ path: join(ART, `${name}.png`), fullPage: true });
// axe-core, evaluated in the page through DevTools (the page's CSP, script-src 'self', refuses
// an inline script tag, and a page needs no file of the tests' own).
const AXE = readFileSync(join(ROOT, 'tests', 'browser', 'node_modules', 'axe-core', 'axe.min.js'), 'utf8');
// axe's violations on the page now, as "impact id: target, target" lines.
async function axeRun() {
  if (!await page.evaluate(() => typeof window.axe === 'object')) await page.evaluate(AXE);
  const r = await page.evaluate(() => window.axe.run(document, { resultTypes: ['violations'] }));
  return r.violations.map((v) => ({ id: v.id, impact: v.impact, targets: v.nodes.map((n) => n.target.join(' ')) }));
}

before(async () => {
  server = await startServer({ clock: 'virtual' });
  admin = await apiClient(server.base, 'admin', ADMIN_PASSWORD);
  profile = mkdtempSync(join(tmpdir(), 'carpal-chromium-'));
  ctx = await chromium.launchPersistentContext(profile, {
    executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true,
    args: CHROMIUM_ARGS,
    viewport: { width: 1600, height: 1000 },
  });
  page = ctx.pages()[0] || await ctx.newPage();
  page.setDefaultTimeout(15000);
  page.on('request', (r) => { if (!r.url().startsWith(server.base) && !r.url().startsWith('data:')) foreign.push(r.url()); });
  page.on('request', (r) => {
    if (!r.url().startsWith(`${server.base}/api/v1/`)) return;
    r.openedOn = new URL(page.url()).hash; // the page it was asked from, for a message
    apiRequests.push(r);
    inFlight.add(r);
  });
  page.on('requestfinished', (r) => inFlight.delete(r));
  page.on('requestfailed', (r) => inFlight.delete(r));
  page.on('pageerror', (e) => { console.error('page error:', e.message); });
  page.on('dialog', (d) => d.accept()); // every confirm() is answered yes
});

after(async () => {
  await ctx?.close();
  await server?.stop();
  if (server) writeFileSync(join(ART, 'server.log'), server.log());
  if (profile) rmSync(profile, { recursive: true, force: true });
});

// The report as printed: the content, none of the page's controls; and as a PDF.
async function printReport() {
  await page.emulateMedia({ media: 'print' });
  try {
    const shown = await page.evaluate(() => {
      const sel = ['#top', '#nav', '#estop', '#device-banner', '#storage-banner', '#toast', '#idle-warning', '#csv-download', '#save-notes', '#engineering'];
      const displayed = (el) => el && getComputedStyle(el).display !== 'none' && el.checkVisibility();
      return { chrome: sel.filter((s) => displayed(document.querySelector(s))),
        buttons: [...document.querySelectorAll('#view button, #view .button')].filter(displayed).map((b) => b.outerHTML.slice(0, 60)),
        content: ['#view h1', 'dl.summary', '#outcomes', '.plot-grid.report'].filter((s) => !displayed(document.querySelector(s))) };
    });
    assert.deepEqual(shown, { chrome: [], buttons: [], content: [] }, 'printed: the report, no controls');
    await shot('08b-report-print');
    const pdf = await page.pdf({ path: join(ART, 'report.pdf'), preferCSSPageSize: true, printBackground: true });
    assert.equal(pdf.subarray(0, 5).toString(), '%PDF-');
    const pages = (pdf.toString('latin1').match(/\/Type\s*\/Page[^s]/g) || []).length;
    assert.ok(pages >= 1 && pages <= 6, `${pages} pages`);
  } finally {
    await page.emulateMedia({ media: null });
  }
}

async function login(username, password) {
  await open(`/login`);
  await page.fill('#username', username);
  await page.fill('#password', password);
  await page.click('form.login button[type=submit]');
  await page.waitForFunction((u) => document.querySelector('#whoami .user-name')?.textContent === u
    && !document.getElementById('top').hidden, username);
}

test('the dashboard', { timeout: 300000 }, async (t0) => {
  let patientId; let sessionId;
  let n = 0;
  // Each step screenshots the page when it fails (artifacts/FAIL-NN.png).
  const t = { test: (name, fn) => t0.test(name, async () => {
    const k = String(++n).padStart(2, '0');
    try { await fn(); } catch (e) { await shot(`FAIL-${k}`).catch(() => {}); throw e; }
  }) };

  await t.test('carpal serves the dashboard itself, and a 404 problem for unknown files', async () => {
    const index = await fetch(`${server.base}/`);
    assert.equal(index.status, 200);
    assert.equal(index.headers.get('content-type'), 'text/html; charset=utf-8');
    assert.match(index.headers.get('content-security-policy'), /default-src 'self'/);
    const js = await fetch(`${server.base}/vendor/uPlot.esm.js`);
    assert.equal(js.headers.get('content-type'), 'text/javascript; charset=utf-8');
    const missing = await fetch(`${server.base}/no-such-file.js`);
    assert.equal(missing.status, 404);
    assert.equal(missing.headers.get('content-type'), 'application/problem+json');
    assert.equal((await missing.json()).type, 'urn:carpal:problem:not-found');
  });

  await t.test('login refuses a wrong password with the server\'s detail, then signs in', async () => {
    await page.goto(`${server.base}/`);
    await page.waitForSelector('form.login');
    await shot('01-login');
    assert.equal(await page.isVisible('#estop'), false, 'no E-STOP before signing in');
    await page.fill('#username', 'admin');
    await page.fill('#password', 'wrong-password');
    await page.click('form.login button[type=submit]');
    const problem = await page.waitForSelector('form.login .problem:not([hidden])');
    assert.equal(await problem.textContent(), 'Wrong user name or password.');
    await login('admin', ADMIN_PASSWORD);
    assert.equal(await page.textContent('#whoami .user-name'), 'admin');
    assert.equal(await page.textContent('#whoami .role'), 'admin');
    assert.ok(await page.isVisible('#estop'), 'E-STOP visible once signed in');
    // The cookie is HttpOnly and the page keeps no token of its own.
    const stored = await page.evaluate(() => JSON.stringify({ ...localStorage }) + JSON.stringify({ ...sessionStorage }) + document.cookie);
    assert.equal(stored, '{}{}');
  });

  await t.test('creates a patient with an asymmetric safe range, none by default', async () => {
    await page.click('a[href="#/patients"]');
    await page.click('#new-patient');
    // No default range (issue 13): every range field starts empty.
    for (const id of ['#min-FE', '#max-FE', '#omega-PS']) assert.equal(await page.inputValue(id), '');
    await page.fill('#code', 'P-042');
    await page.fill('#notes', 'post-stroke');
    await page.selectOption('#side', 'right');
    for (const [j, lo, hi, v] of [['FE', '-35', '30', '60'], ['AA', '-22', '25', '60'], ['PS', '-40', '40', '45']]) {
      await page.fill(`#min-${j}`, lo);
      await page.fill(`#max-${j}`, hi);
      await page.fill(`#omega-${j}`, v);
    }
    await shot('02-patient-form');
    // Client-side checks mirror the server's: beyond the hardware, or min above max.
    await page.fill('#max-AA', '41');
    await page.click('#save-patient');
    assert.match(await page.textContent('.patient-form .problem'), /AA.*40/);
    await page.fill('#max-AA', '-30');
    await page.click('#save-patient');
    assert.match(await page.textContent('.patient-form .problem'), /AA: the radial end .* below the ulnar end/);
    await page.fill('#max-AA', '25');
    await page.click('#save-patient');
    await page.waitForURL(/#\/history\/\d+/);
    patientId = Number(page.url().match(/history\/(\d+)/)[1]);
    const p = (await admin.call('GET', `/patients/${patientId}`)).json;
    assert.equal(p.code, 'P-042');
    assert.equal(p.side, 'right');
    assert.deepEqual(p.limits.range_deg, { FE: [-35, 30], AA: [-22, 25], PS: [-40, 40] });
    assert.deepEqual(p.limits.theta_v_max_deg_s, { FE: 60, AA: 60, PS: 45 });
    await page.click('a[href="#/patients"]');
    await page.fill('#patient-search', '042');
    await page.waitForSelector(`tr[data-patient="${patientId}"]`);
    assert.match(await page.textContent(`tr[data-patient="${patientId}"] .range`), /FE -35…30° · 60°\/s/);
    await shot('03-patients');
  });

  await t.test('a patient saved without a range cannot be given a session', async () => {
    await open('/patients/new');
    await page.fill('#code', 'P-NORANGE');
    await page.click('#save-patient');
    await page.waitForURL(/#\/history\/\d+/);
    const id = Number(page.url().match(/history\/(\d+)/)[1]);
    assert.equal((await admin.call('GET', `/patients/${id}`)).json.limits, null);
    assert.match(await page.textContent('.range'), /none yet/);
    await open(`/setup?patient=${id}`);
    await page.waitForFunction(() => /P-NORANGE has no safe range yet/.test(document.querySelector('.plan-summary')?.textContent || ''));
    await page.click('#schedule');
    await page.waitForSelector('.setup .problem:not([hidden])');
    assert.match(await page.textContent('.setup .problem'), /no safe range yet/);
    assert.equal((await admin.call('GET', `/sessions?patient_id=${id}`)).json.total, 0);
  });

  await t.test('set-up plans an exercise in the patient\'s range and shows a refusal beside its field', async () => {
    const small = (await admin.call('POST', '/patients', { code: 'P-SMALL', notes: '',
      limits: { theta_max_deg: { FE: 10, AA: 20, PS: 40 }, theta_v_max_deg_s: { FE: 60, AA: 60, PS: 60 } } })).json;
    await open(`/setup?patient=${small.id}`);
    // The default exercise, planned by the server in this range: 80% of 10 deg each way.
    await page.waitForFunction(() => /80% of flexion \(to -8 deg\)/.test(document.querySelector('.plan-summary')?.textContent || ''));
    assert.match(await page.textContent('.plan-summary'), /^Lasts \d+ (min|s)/);
    // Defaults from the range: a tenth of 10 deg is under the 3 deg floor.
    assert.equal(await page.inputValue('#bound-theta-FE'), '3');
    assert.equal(await page.textContent('label[for="amp-min"]'), 'Flexion (% of range)');
    await page.fill('#amp-min', '120');
    await page.waitForSelector('#amp-min-error:not([hidden])');
    assert.match(await page.textContent('#amp-min-error'), /^each amplitude must be 0-100 % of the range/);
    assert.equal(await page.getAttribute('#amp-min', 'aria-invalid'), 'true');
    await shot('04-setup-field-error');
    await page.click('#schedule');
    await page.waitForSelector('#amp-min-error:not([hidden])');
    assert.equal((await admin.call('GET', `/sessions?patient_id=${small.id}`)).json.total, 0, 'nothing stored');
    // A research trajectory the range cannot hold: the server's refusal, as it says it.
    const refused = await admin.call('POST', '/sessions', { patient_id: small.id, trajectory: 'group1', duration_s: 60 });
    assert.equal(refused.status, 422);
    await page.check('#mode-trajectory');
    await page.selectOption('#trajectory', 'group1');
    await page.fill('#duration', '60');
    await page.waitForSelector('.preview canvas');
    await page.click('#schedule');
    await page.waitForSelector('.setup .problem:not([hidden])');
    assert.equal(await page.textContent('.setup .problem'), refused.json.detail);
    await shot('04-setup-refused');
  });

  await t.test('schedules a session and starts it from Today', async () => {
    await open(`/setup?patient=${patientId}`);
    await page.waitForSelector('.preview canvas');
    await page.check('#mode-trajectory');
    await page.selectOption('#trajectory', 'group1');
    await page.fill('#duration', '1800');
    await page.waitForFunction(() => document.querySelector('.preview .u-title')?.textContent.includes('1800 s'));
    await shot('05-setup');
    await page.click('#schedule');
    await page.waitForURL(new RegExp(`#/history/${patientId}`));
    const list = (await admin.call('GET', `/sessions?patient_id=${patientId}`)).json;
    assert.equal(list.items.length, 1);
    const s = list.items[0];
    sessionId = s.id;
    assert.equal(s.status, 'scheduled');
    assert.equal(s.duration_s, 1800);
    assert.equal(s.trajectory, 'group1');
    await page.click('a[href="#/today"]');
    const start = await page.waitForSelector(`tr[data-session="${sessionId}"] button.start`);
    await shot('06-today');
    await start.click();
    await page.waitForURL(new RegExp(`#/live/${sessionId}`));
  });

  await t.test('the live plot changes while the session runs; Space e-stops it', async () => {
    await page.waitForFunction(() => Number(document.querySelector('#counters')?.dataset.received) > 0);
    // The simulated robot has no serial link: its line is left out, not written "null".
    assert.doesNotMatch(await page.textContent('#counters'), /null/);
    const canvas = () => page.evaluate(() => document.querySelector('[data-plot="track-FE"] canvas').toDataURL());
    const a = await canvas();
    await page.waitForFunction((before) => document.querySelector('[data-plot="track-FE"] canvas').toDataURL() !== before, a, { polling: 50 });
    const running = (await admin.call('GET', `/sessions/${sessionId}`)).json;
    assert.equal(running.status, 'running', 'still running when the plot changed');
    // The header says so on every page, with a link to it.
    await page.waitForSelector('#running:not([hidden])');
    assert.equal(await page.textContent('#running'), `● Session ${sessionId} running`);
    assert.equal(await page.getAttribute('#running', 'href'), `#/live/${sessionId}`);
    assert.equal(await page.getAttribute('#live-state', 'data-status'), 'running');
    await page.keyboard.press('Space');
    await page.waitForSelector('#live-ended.ended-stopped');
    assert.match(await page.textContent('#live-ended'), /E-STOPPED/);
    await page.waitForSelector('#device-banner.banner-estop');
    const s = (await admin.call('GET', `/sessions/${sessionId}`)).json;
    assert.equal(s.status, 'stopped');
    assert.equal(s.reason, 'e-stop');
    assert.equal((await admin.call('GET', '/device')).json.state, 'estop');
    await shot('07-live-estopped');
  });

  await t.test('the report shows the metrics the API reports, the plots and the CSV', async () => {
    await page.click('#open-report');
    await page.waitForSelector('#metrics', { state: 'attached' });
    const s = (await admin.call('GET', `/sessions/${sessionId}`)).json;
    assert.ok(s.metrics, 'the stopped session has metrics');
    for (const key of ['rmse_deg', 'e_m_deg', 't_s_s', 'max_abs_u_bar']) {
      for (const j of ['FE', 'AA', 'PS']) {
        const cell = await page.textContent(`#metrics tr[data-metric="${key}"] td[data-joint="${j}"]`);
        // A metric whose window the session did not reach is null, shown as a dash.
        const v = s.metrics[j][key];
        assert.equal(cell, v === null ? '—' : Number(v).toFixed(3), `${key} ${j}`);
      }
    }
    assert.match(await page.textContent('#timing'), new RegExp(String(s.timing.periods)));
    await page.waitForFunction(() => /samples, drawn/.test(document.querySelector('#plot-status')?.textContent || ''), null, { timeout: 60000 });
    assert.equal(await page.locator('.plot-grid.report canvas').count(), 7);
    const rows = Number((await page.textContent('#plot-status')).match(/^([\d,]+) samples/)[1].replace(/,/g, ''));
    assert.equal(rows, s.samples, 'every stored sample was read for the plots');
    const href = await page.getAttribute('#csv-download', 'href');
    const csv = await page.evaluate(async (u) => { const r = await fetch(u, { credentials: 'same-origin' }); return { status: r.status, name: r.headers.get('content-disposition'), head: (await r.text()).slice(0, 200) }; }, href);
    assert.equal(csv.status, 200);
    assert.match(csv.head, new RegExp(`^# Carpal session ${sessionId}; patient P-042;[^\\n]*\\nk,t_s,`));
    assert.equal(csv.name, `attachment; filename="P-042_${s.started_at.slice(0, 10)}_session-${sessionId}.csv"`);
    assert.equal(await page.getAttribute('#csv-download', 'download'), '', 'the server names the file');
    // The report in a therapist's terms: patient and side, who ran it, what ran.
    assert.match(await page.textContent('dl.summary'), /PatientP-042, right side affected/);
    assert.match(await page.textContent('dl.summary'), /Therapistadmin/);
    // How long it ran, in control periods (the virtual clock runs faster than the wall's).
    const ranS = Math.round(s.timing.periods / 1000);
    const ranText = ranS >= 60 ? `${Math.floor(ranS / 60)} min${ranS % 60 ? ` ${ranS % 60} s` : ''}` : `${ranS} s`;
    assert.match(await page.textContent('dl.summary'), new RegExp(`Length30 min planned, ${ranText} run`));
    assert.equal(await page.textContent('#what-ran'), 'Research trajectory group1');
    // It was e-stopped: the report asks why, and takes the therapist's notes.
    assert.ok(await page.isVisible('#stop-reason-missing'));
    await page.fill('#notes-pain-before', '2');
    await page.fill('#notes-pain-after', '3');
    await page.fill('#notes-fatigue', '4');
    await page.fill('#notes-stop-reason', 'the patient asked to stop');
    await page.fill('#notes-text', 'tight at the end of flexion');
    await page.click('#save-notes');
    await page.waitForSelector('#stop-reason-missing', { state: 'detached' });
    const noted = (await admin.call('GET', `/sessions/${sessionId}`)).json;
    assert.deepEqual(noted.notes, { pain_before: 2, pain_after: 3, fatigue: 4,
      stop_reason: 'the patient asked to stop', text: 'tight at the end of flexion' });
    assert.deepEqual(noted.missing, []);
    await shot('08-report');
    // The "Notes saved" toast stays on this page: the next page opens without it.
    assert.ok(await page.isVisible('#toast'));
    // The engineer's figures are folded away; the plots say in words what they show.
    assert.equal(await page.getAttribute('#engineering', 'open'), null, 'engineering detail closed by default');
    assert.equal(await page.textContent('#engineering summary'), 'Engineering detail (controller, timing, tracking)');
    assert.equal(await page.isVisible('#timing'), false);
    assert.match(await page.textContent('[data-plot="report-track-FE"] .plot-summary'), /^FE: θ and θd over [\d.]+ s: θ from −?[\d.]+ to −?[\d.]+ deg; θd from /);
    assert.equal(await page.getAttribute('[data-plot="report-track-FE"]', 'role'), 'figure');
    await printReport();
    await open('/today');
    assert.ok(await page.isHidden('#toast'));
  });

  await t.test('E-STOP stays in view and covers no control at every width from 360 to 1920 px', async () => {
    // A hit-test: E-STOP lies inside the viewport, nothing covers it, and no control of the
    // header lies under it; scrolled to the end, no control of the page either.
    const hitTest = () => page.evaluate(() => {
      const e = document.getElementById('estop').getBoundingClientRect();
      const out = [];
      if (e.left < 0 || e.top < 0 || e.right > innerWidth || e.bottom > innerHeight) out.push(`outside the viewport: ${JSON.stringify(e)}`);
      for (const [x, y] of [[e.left + 6, e.top + 6], [e.right - 6, e.top + 6], [e.left + 6, e.bottom - 6], [e.right - 6, e.bottom - 6], [(e.left + e.right) / 2, (e.top + e.bottom) / 2]]) {
        if (!document.getElementById('estop').contains(document.elementFromPoint(x, y))) out.push(`covered at ${x},${y} by ${document.elementFromPoint(x, y)?.outerHTML.slice(0, 80)}`);
      }
      // `hidden`: page content scrolled under the sticky header (and its banners) is covered by
      // them, so a tap there cannot reach it: only what shows below them counts.
      const under = (sel, hidden = -Infinity) => [...document.querySelectorAll(sel)].filter((c) => {
        if (c.closest('#estop') || !c.checkVisibility()) return false;
        const r = c.getBoundingClientRect();
        return r.width > 0 && r.left < e.right && r.right > e.left && Math.max(r.top, hidden) < e.bottom && r.bottom > e.top
          && r.bottom > hidden;
      }).map((c) => c.outerHTML.slice(0, 80));
      out.push(...under('header a, header button'));
      // Nothing runs wider than the screen: the header, its controls, the page.
      const top = document.getElementById('top');
      if (top.scrollWidth > top.clientWidth) out.push(`the header overflows: ${top.scrollWidth} > ${top.clientWidth}`);
      for (const c of top.querySelectorAll('a, button, #whoami')) {
        const r = c.getBoundingClientRect();
        if (c.checkVisibility() && (r.left < 0 || r.right > innerWidth)) out.push(`off the screen: ${c.outerHTML.slice(0, 80)}`);
      }
      if (document.documentElement.scrollWidth > innerWidth) out.push(`the page scrolls sideways: ${document.documentElement.scrollWidth} > ${innerWidth}`);
      scrollTo(0, document.documentElement.scrollHeight);
      const stuck = ['top', 'device-banner', 'storage-banner'].map((id) => document.getElementById(id))
        .filter((x) => x.checkVisibility() && getComputedStyle(x).position === 'sticky').map((x) => x.getBoundingClientRect().bottom);
      out.push(...under('main a, main button, main input, main select, main textarea', Math.max(-Infinity, ...stuck)));
      scrollTo(0, 0);
      return out;
    });
    for (const width of [360, 390, 699, 700, 768, 930, 1024, 1160, 1279, 1280, 1366, 1600, 1920]) {
      await page.setViewportSize({ width, height: 800 });
      for (const route of ['/today', `/history/${patientId}`]) {
        await open(route);
        await page.waitForSelector('#view h1');
        const narrow = width < 700;
        // Below 700 px a menu button holds the nav, the user and Log out; above, they show.
        assert.equal(await page.isVisible('#menu-button'), narrow, `${width} px: the menu button`);
        assert.equal(await page.isVisible('#nav a[href="#/patients"]'), !narrow, `${width} px: the nav`);
        assert.deepEqual(await hitTest(), [], `${width} px, ${route}`);
        if (narrow) {
          await page.click('#menu-button');
          assert.equal(await page.getAttribute('#menu-button', 'aria-expanded'), 'true');
          assert.equal(await page.getAttribute('#menu-button', 'aria-controls'), 'menu');
          assert.ok(await page.isVisible('#nav a[href="#/patients"]') && await page.isVisible('#logout'), 'the open menu shows the nav and Log out');
          // Its links are light on the header's dark background.
          const { fg, bg } = await page.$eval('#nav a[href="#/patients"]', (a) => ({ fg: getComputedStyle(a).color, bg: getComputedStyle(a).backgroundColor }));
          assert.notEqual(bg, 'rgba(0, 0, 0, 0)', `the link has its own background (${fg} on ${bg})`);
          assert.deepEqual(await hitTest(), [], `${width} px, ${route}, the menu open`);
          if (route === '/today') await shot(`07c-menu-${width}`);
          // A page opened from the menu closes it.
          await page.click('#nav a[href="#/patients"]');
          // The list loaded (a next page opened before would cut its request off).
          await page.waitForSelector('tr[data-patient]');
          assert.equal(await page.getAttribute('#menu-button', 'aria-expanded'), 'false');
          assert.equal(await page.isVisible('#nav a[href="#/patients"]'), false);
        }
      }
      if (width === 1024 || width === 390) await shot(`07b-estop-${width}`);
    }
    await page.setViewportSize({ width: 1600, height: 1000 });
    // The robot is e-stopped: Start now says so and schedules nothing.
    const before = (await admin.call('GET', `/sessions?patient_id=${patientId}`)).json.total;
    await open(`/setup?patient=${patientId}`);
    await page.click('#start-now');
    await page.waitForFunction(() => /Not started, nothing scheduled: the robot is e-stopped/.test(document.querySelector('.setup .problem')?.textContent || ''));
    assert.equal((await admin.call('GET', `/sessions?patient_id=${patientId}`)).json.total, before);
  });

  await t.test('patient history lists the session with its metrics and trend plots', async () => {
    await open(`/history/${patientId}`);
    await page.waitForSelector(`tr[data-session="${sessionId}"]`);
    // Each view has its own title, and the first Tab reaches a skip link to the content.
    assert.equal(await page.title(), `${await page.textContent('#view h1')} · Carpal`);
    assert.match(await page.title(), /^Patient P-042/);
    await page.evaluate(() => document.activeElement?.blur());
    await page.keyboard.press('Tab');
    assert.equal(await page.evaluate(() => document.activeElement?.id), 'skip');
    assert.ok(await page.isVisible('#skip'));
    await page.keyboard.press('Enter');
    assert.equal(await page.evaluate(() => document.activeElement?.id), 'view');
    assert.match(page.url(), new RegExp(`#/history/${patientId}$`), 'the route stays');
    assert.match(await page.textContent(`tr[data-session="${sessionId}"]`), /stopped/);
    // Its only session was e-stopped: no trend yet, and the page says why (issue 13).
    assert.equal(await page.locator('.trends canvas').count(), 0);
    assert.match(await page.textContent('.trends-left-out'), /^Ended early, left out of the trends \(1\): .* \(stopped\)$/);
    await shot('09-history');
  });

  await t.test('Reset clears the e-stop; a fault ends a session with an unmissable FAULT and its reason', async () => {
    await open(`/today`);
    await page.click('#reset-device');
    await page.waitForSelector('#device-banner', { state: 'hidden' });
    assert.equal((await admin.call('GET', '/device')).json.state, 'idle');
    // A hold at the edge of a 10° range: θd stays inside, the measured angle does not, and the
    // supervisor trips (as in tests/e2e/sessions.rs).
    const edge = (await admin.call('POST', '/patients', { code: 'P-EDGE', notes: '',
      limits: { theta_max_deg: { FE: 10, AA: 20, PS: 40 }, theta_v_max_deg_s: { FE: 60, AA: 60, PS: 60 } } })).json;
    const s = (await admin.call('POST', '/sessions', { patient_id: edge.id, trajectory: { kind: 'hold', theta_deg: [10, 0, 0] },
      controller: 'dlfnn-ntsmc', duration_s: 30,
      bounds: { target: 'error', theta_max_deg: { FE: 5, AA: 5, PS: 5 }, theta_v_max_deg_s: { FE: 10, AA: 10, PS: 10 } } })).json;
    await open(`/today`);
    // Space on a focused Start button is the E-STOP, never a click on Start.
    await page.focus(`tr[data-session="${s.id}"] button.start`);
    await page.keyboard.press('Space');
    await page.waitForSelector('#device-banner.banner-estop');
    assert.equal((await admin.call('GET', '/device')).json.state, 'estop');
    assert.equal((await admin.call('GET', `/sessions/${s.id}`)).json.status, 'scheduled', 'Space did not start it');
    await page.click('#reset-device');
    await page.waitForSelector('#device-banner', { state: 'hidden' });
    await page.click(`tr[data-session="${s.id}"] button.start`);
    await page.waitForSelector('#live-ended.ended-faulted');
    const done = (await admin.call('GET', `/sessions/${s.id}`)).json;
    assert.equal(done.status, 'faulted');
    assert.ok(done.reason);
    assert.ok((await page.textContent('#live-ended')).includes(done.reason), 'the live view shows the reason');
    assert.equal((await admin.call('GET', '/device')).json.state, 'faulted');
    await page.waitForSelector('#device-banner.banner-faulted');
    assert.equal(await page.textContent('#device-banner strong'), 'FAULT');
    await shot('09b-live-fault');
  });

  await t.test('an assessment runs, its suggested range is accepted, and a session fits inside it', async () => {
    // The fault test before this one leaves the robot latched: clear it (and latch an e-stop
    // at the end, for the next test's Reset).
    await admin.call('POST', '/device/reset');
    const pat = (await admin.call('POST', '/patients', { code: 'P-ASSESS', notes: '' })).json;
    assert.equal(pat.limits, null);
    await open(`/history/${pat.id}`);
    await page.click('#assess');
    await page.click('#assess-passive-rom');
    await page.waitForURL(/#\/assessment\/\d+/);
    const aid = Number(page.url().match(/assessment\/(\d+)/)[1]);
    await page.waitForSelector('#accept-range', { timeout: 120000 });
    const a = (await admin.call('GET', `/assessments/${aid}`)).json;
    assert.equal(a.status, 'completed');
    assert.match(await page.textContent('tr[data-joint="FE"] .suggested'), /…/);
    await shot('10-assessment-result');
    await page.fill('#accept-omega-FE', '40');
    await page.click('#accept-range');
    await page.waitForSelector('text=Accepted as');
    const p = (await admin.call('GET', `/patients/${pat.id}`)).json;
    assert.deepEqual(p.limits.range_deg.FE, a.result.suggested_range_deg.FE);
    assert.equal(p.limits.theta_v_max_deg_s.FE, 40);
    const hist = (await admin.call('GET', `/patients/${pat.id}/range-history`)).json;
    assert.equal(hist[0].source, `assessment:${aid}`);
    // In the new range: wrist circles, added to the patient's program, then scheduled from it.
    await open(`/setup?patient=${pat.id}`);
    await page.selectOption('#exercise', 'circumduction');
    await page.fill('#dose', '2');
    await page.waitForFunction(() => /Wrist circles.*2 repetitions/.test(document.querySelector('.plan-summary')?.textContent || ''));
    await page.click('#add-to-program');
    await page.waitForFunction(() => /Added to P-ASSESS's program/.test(document.querySelector('.plan-summary')?.textContent || ''));
    const program = (await admin.call('GET', `/patients/${pat.id}/program`)).json;
    assert.equal(program.exercises.length, 1);
    assert.equal(program.exercises[0].exercise, 'circumduction');
    await page.check('#mode-program');
    await page.waitForSelector('ol.program li:has-text("Wrist circles")');
    await shot('10b-setup-program');
    await page.click('#schedule');
    await page.waitForURL(new RegExp(`#/history/${pat.id}`));
    const planned = (await admin.call('GET', `/sessions?patient_id=${pat.id}`)).json;
    assert.equal(planned.total, 1);
    assert.deepEqual(planned.items[0].exercises, program.planned);
    await page.waitForSelector(`tr[data-assessment="${aid}"]`);
    // A short exercise inside the new range runs to its end: its outcomes show on the report,
    // and the patient page draws outcome and assessment trends (issue 13, part 5).
    const ex = (await admin.call('POST', '/sessions', { patient_id: pat.id,
      trajectory: { kind: 'min-jerk', waypoints: [{ t_s: 0, theta_deg: [0, 0, 0] }, { t_s: 3, theta_deg: [-10, 5, 0] },
        { t_s: 6, theta_deg: [8, -5, 0] }, { t_s: 9, theta_deg: [0, 0, 0] }] },
      controller: 'dlfnn-ntsmc', duration_s: 12, bounds: { target: 'error', theta_max_deg: { FE: 5, AA: 5, PS: 5 },
        theta_v_max_deg_s: { FE: 10, AA: 10, PS: 10 } } })).json;
    assert.ok(ex.id, JSON.stringify(ex));
    assert.equal((await admin.call('POST', `/sessions/${ex.id}/start`)).status, 200);
    let done;
    for (let i = 0; i < 600; i++) {
      done = (await admin.call('GET', `/sessions/${ex.id}`)).json;
      if (done.status !== 'running') break;
      await new Promise((r) => setTimeout(r, 100));
    }
    assert.equal(done.status, 'completed', JSON.stringify(done));
    await open(`/report/${ex.id}`);
    await page.waitForSelector('#outcomes table');
    assert.equal(await page.textContent('#outcomes tr[data-outcome="repetitions"] td[data-joint="FE"]'),
      String(done.outcomes.FE.repetitions));
    assert.equal(await page.textContent('#outcomes tr[data-outcome="resistance-peak"] td[data-joint="FE"]'),
      done.outcomes.FE.resistance.peak_nm.toFixed(3));
    await shot('11a-report-outcomes');
    await open(`/history/${pat.id}`);
    await page.waitForSelector('.outcome-trends [data-plot="trend-rom"] canvas');
    assert.equal(await page.locator('.outcome-trends canvas').count(), 3);
    assert.equal(await page.locator('.assessment-trends [data-plot="trend-passive-rom"] canvas').count(), 1);
    assert.match(await page.textContent('h3:has(+ .outcome-trends)'), /Outcomes over 1 completed session/);
    await shot('11-history-with-assessment');
    // The program's session (wrist circles) runs too: the trends filter by exercise, and two
    // sessions compare side by side.
    const circles = planned.items[0];
    assert.equal((await admin.call('POST', `/sessions/${circles.id}/start`)).status, 200);
    for (let i = 0; i < 600 && (await admin.call('GET', `/sessions/${circles.id}`)).json.status === 'running'; i++) {
      await new Promise((r) => setTimeout(r, 100));
    }
    assert.equal((await admin.call('GET', `/sessions/${circles.id}`)).json.status, 'completed');
    await open(`/history/${pat.id}`);
    await page.waitForFunction(() => /Outcomes over 2 completed sessions/.test(document.querySelector('.outcome-box h3')?.textContent || ''));
    await page.selectOption('#trend-exercise', 'circumduction');
    await page.waitForFunction(() => /Outcomes over 1 completed session$/.test(document.querySelector('.outcome-box h3')?.textContent || ''));
    assert.equal(await page.locator('#trend-exercise option[value="circumduction"]').textContent(), 'Wrist circles (circumduction)');
    await page.check(`input.compare[value="${circles.id}"]`);
    assert.ok(await page.isDisabled('#compare-sessions'), 'two are compared, not one');
    await page.check(`input.compare[value="${ex.id}"]`);
    await page.click('#compare-sessions');
    await page.waitForSelector('table.compare');
    assert.match(await page.textContent('table.compare tr[data-compare="what"]'), /Wrist circles \(circumduction\): 70% of flexion/);
    const reps = await page.textContent('table.compare tr[data-compare="repetitions"]');
    assert.match(reps, /FE \d+ · AA \d+ · PS/, reps);
    await shot('11b-history-compare');
    // Repeat is one click: a new session like it, planned in the range as it is now.
    await page.click(`tr[data-session="${circles.id}"] button.repeat`);
    await page.waitForFunction(() => /scheduled now, like session/.test(document.getElementById('toast')?.textContent || ''));
    const again = (await admin.call('GET', `/sessions?patient_id=${pat.id}&status=scheduled`)).json.items;
    assert.equal(again.length, 1);
    assert.deepEqual(again[0].exercises.map((e) => e.spec), circles.exercises.map((e) => e.spec));
    await admin.call('DELETE', `/sessions/${again[0].id}`);
    await admin.call('POST', '/estop');
  });

  await t.test('axe-core finds no critical or serious violation on any view at 1366x768', async () => {
    await page.setViewportSize({ width: 1366, height: 768 });
    const pid = (code) => admin.call('GET', `/patients?q=${code}`).then((r) => r.json.items.find((p) => p.code === code).id);
    const assessPid = await pid('P-ASSESS');
    const aid = (await admin.call('GET', `/patients/${assessPid}/sessions?limit=500`)).json.items
      .find((x) => x.kind !== 'exercise' && x.status === 'completed').id;
    const found = [];
    const check = async (name) => {
      for (const v of await axeRun()) {
        if (['critical', 'serious'].includes(v.impact)) found.push(`${name}: ${v.impact} ${v.id}: ${v.targets.join(', ')}`);
        else console.log(`axe ${name}: ${v.impact} ${v.id} (${v.targets.length}): ${v.targets.slice(0, 4).join(', ')}`);
      }
    };
    await page.click('#logout');
    await page.waitForSelector('form.login');
    await check('login');
    await login('admin', ADMIN_PASSWORD);
    // Today, where signing in leads, has its answers before the next page is opened.
    await page.waitForSelector('body[data-view="today"] #view .view-head h1');
    await admin.call('POST', '/device/reset');
    const views = [
      ['today', '/today', '#view h1'],
      ['patients', '/patients', 'tr[data-patient]'],
      ['patient form', `/patients/${patientId}/edit`, '#save-patient'],
      ['history', `/history/${patientId}`, `tr[data-session="${sessionId}"]`],
      ['history with trends', `/history/${assessPid}`, '.outcome-trends canvas'],
      ['setup', `/setup?patient=${patientId}`, '.preview canvas'],
      ['calendar week', '/today?view=week', '.week .day'],
      ['report', `/report/${sessionId}`, '.plot-grid.report canvas'],
      ['assessment start', `/assessment/new?patient=${assessPid}`, '#assess-passive-rom'],
      ['assessment result', `/assessment/${aid}`, 'tr[data-joint="FE"]'],
      ['users', '/users', '#users tr[data-user="admin"]'],
      ['lab', '/lab', '#lab-form'],
      ['robots', '/robots', 'tr[data-robot="robot-1"]'],
    ];
    for (const [name, route, ready] of views) {
      await open(route);
      await page.waitForSelector(ready);
      await check(name);
    }
    await open(`/setup?patient=${patientId}`);
    await page.check('#mode-trajectory');
    await page.waitForSelector('#trajectory', { state: 'visible' });
    await page.waitForSelector('.preview canvas');
    await check('setup, research');
    await open('/lab');
    await page.waitForSelector('#lab-form');
    await page.fill('#lab-duration', '2');
    await page.click('#run-compare');
    await page.waitForSelector('#lab-table thead th:nth-child(3)');
    await check('lab result');
    // The therapist's pages on a tablet (1024x768): the same checks, nothing wider than the
    // screen, and a screenshot of each to look at.
    await page.setViewportSize({ width: 1024, height: 768 });
    for (const [name, route, ready] of [['setup', `/setup?patient=${patientId}`, '.preview canvas'],
      ['calendar week', '/today?view=week', '.week .day'], ['report', `/report/${sessionId}`, '.plot-grid.report canvas'],
      ['history', `/history/${assessPid}`, '.outcome-trends canvas']]) {
      await open(route);
      await page.waitForSelector(ready);
      await check(`${name} at 1024`);
      const wide = await page.evaluate(() => document.documentElement.scrollWidth - innerWidth);
      assert.ok(wide <= 0, `${name} at 1024x768 scrolls sideways by ${wide} px`);
      await page.screenshot({ path: join(ART, `14-${name.replace(' ', '-')}-1024.png`), fullPage: true });
    }
    await page.setViewportSize({ width: 1366, height: 768 });
    // The live view of a running session, then the same page after its E-STOP.
    const run = (await admin.call('POST', '/sessions', { patient_id: patientId, trajectory: 'group1', controller: 'dlfnn-ntsmc',
      duration_s: 1800, bounds: { target: 'error', theta_max_deg: { FE: 5, AA: 5, PS: 5 }, theta_v_max_deg_s: { FE: 10, AA: 10, PS: 10 } } })).json;
    assert.equal((await admin.call('POST', `/sessions/${run.id}/start`)).status, 200);
    // The next steps expect a latched E-STOP: sent whatever happens here.
    try {
      await open(`/live/${run.id}`);
      await page.waitForFunction(() => Number(document.querySelector('#counters')?.dataset.received) > 0);
      await page.waitForSelector('#running:not([hidden])');
      await check('live');
      // Every plot of the live view is above the fold at 1366x768; the therapist may hide some.
      const below = () => page.$$eval('.plot-grid.live .plot', (els) => els.filter((e) => e.checkVisibility())
        .filter((e) => e.getBoundingClientRect().bottom > innerHeight).map((e) => `${e.dataset.plot} ${Math.round(e.getBoundingClientRect().bottom)}`));
      assert.deepEqual(await below(), [], 'live plots below the fold at 1366x768');
      assert.equal(await page.locator('.plot-grid.live .plot').count(), 7);
      await page.screenshot({ path: join(ART, '12-live-1366.png') });
      await page.click('#show-error');
      assert.equal(await page.getAttribute('#show-error', 'aria-pressed'), 'false');
      assert.equal(await page.isVisible('[data-plot="error-FE"]'), false);
      assert.ok(await page.isVisible('[data-plot="track-FE"]') && await page.isVisible('[data-plot="dp"]'));
      assert.deepEqual(await below(), []);
      await page.screenshot({ path: join(ART, '12b-live-1366-no-error.png') });
      await page.click('#show-error');
      assert.equal(await page.isVisible('[data-plot="error-FE"]'), true);
      assert.match(await page.textContent('[data-plot="track-FE"] .plot-summary'), /^FE: θ and θd over [\d.]+ s: θ FE from /);
    } finally {
      await admin.call('POST', '/estop');
    }
    await page.waitForSelector('#live-ended:not([hidden])');
    await page.waitForSelector('#device-banner:not([hidden])');
    await check('live, e-stopped');
    await page.setViewportSize({ width: 1600, height: 1000 });
    assert.deepEqual(found, [], `axe violations:\n${found.join('\n')}`);
  });

  await t.test('a database that refuses writes shows STORAGE FAULT and the session faulted; the banner goes once it recovers', async () => {
    await open(`/today`);
    await page.click('#reset-device');
    await page.waitForSelector('#device-banner', { state: 'hidden' });
    const s = (await admin.call('POST', '/sessions', { patient_id: patientId, trajectory: 'group1',
      controller: 'dlfnn-ntsmc', duration_s: 1800,
      bounds: { target: 'error', theta_max_deg: { FE: 5, AA: 5, PS: 5 }, theta_v_max_deg_s: { FE: 10, AA: 10, PS: 10 } } })).json;
    assert.equal((await admin.call('POST', `/sessions/${s.id}/start`)).status, 200);
    const lock = await writeLock(server.db);
    try {
      // The writer keeps 10 s of samples, then the session faults (the virtual clock runs
      // them out in moments); the dashboard polls GET /device.
      await page.waitForSelector('#storage-banner:not([hidden])', { timeout: 30000 });
      assert.equal(await page.textContent('#storage-banner strong'), 'STORAGE FAULT');
      assert.match(await page.textContent('#storage-banner'), /database refuses writes \(.*locked.*\)/);
      await page.waitForSelector('#device-banner.banner-faulted');
      // The thread's state shows first, the session's end once the recorder has handled it.
      let now;
      for (let i = 0; i < 500; i++) {
        now = (await admin.call('GET', `/sessions/${s.id}`)).json;
        if (now.status !== 'running') break;
        await new Promise((r) => setTimeout(r, 20));
      }
      assert.equal(now.status, 'faulted', 'the session shows how it ended before its record does');
      assert.equal(now.ended_at, null, 'its record has not ended yet');
      assert.equal(now.reason, 'storage failed');
      await shot('09c-storage-fault');
    } finally {
      await lock.release();
    }
    await page.waitForSelector('#storage-banner', { state: 'hidden', timeout: 30000 });
    const done = (await admin.call('GET', `/sessions/${s.id}`)).json;
    assert.equal(done.status, 'faulted');
    assert.ok(done.ended_at, 'the record has its end once storage is back');
    // The fault stays latched (the steps below show it to other roles).
    await page.waitForSelector('#device-banner.banner-faulted');
  });

  await t.test('an admin adds a user; a patient without sessions can be deleted, one with history is kept', async () => {
    await page.click('a[href="#/users"]');
    await page.waitForSelector('#users tr[data-user="admin"]');
    await page.fill('#new-username', 'sam');
    await page.fill('#new-password', 'short');
    await page.selectOption('#new-role', 'scheduler');
    await page.click('#add-user');
    assert.equal(await page.textContent('.user-form .problem'), 'password must have at least 8 characters');
    await page.fill('#new-password', 'scheduler-pw-1');
    await page.click('#add-user');
    await page.waitForSelector('#users tr[data-user="sam"]');
    const sam = (await admin.call('GET', '/users')).json.find((u) => u.username === 'sam');
    assert.equal(sam.role, 'scheduler');
    await page.fill('#new-username', 'sam');
    await page.fill('#new-password', 'another-pw-1');
    await page.click('#add-user');
    await page.waitForSelector('.user-form .problem:not([hidden])');
    assert.match(await page.textContent('.user-form .problem'), /sam/, 'a taken name: the server says so');
    await shot('10a-users');

    const temp = (await admin.call('POST', '/patients', { code: 'P-TEMP', notes: '',
      limits: { theta_max_deg: { FE: 10, AA: 10, PS: 10 }, theta_v_max_deg_s: { FE: 20, AA: 20, PS: 20 } } })).json;
    await open(`/patients/${temp.id}/edit`);
    await page.click('#delete-patient');
    await page.waitForURL(/#\/patients$/);
    assert.equal((await admin.call('GET', `/patients/${temp.id}`)).status, 404);
    await open(`/patients/${patientId}/edit`);
    await page.click('#delete-patient');
    await page.waitForSelector('.patient-form .problem:not([hidden])');
    assert.match(await page.textContent('.patient-form .problem'), /sessions on record; the history is kept/);
    assert.equal((await admin.call('GET', `/patients/${patientId}`)).status, 200);
  });

  await t.test('an admin changes a role, resets a password and removes a user on the Users page; the API agrees', async () => {
    assert.equal((await admin.call('POST', '/users', { username: 'ulla', password: 'therapist-pw-1', role: 'therapist' })).status, 201);
    const ulla = await apiClient(server.base, 'ulla', 'therapist-pw-1');
    const listed = async (name) => (await admin.call('GET', '/users')).json.find((u) => u.username === name);
    const loginStatus = async (username, password) => (await fetch(`${server.base}/api/v1/auth/login`, {
      method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify({ username, password }) })).status;
    const toastSays = (re) => page.waitForFunction((src) => new RegExp(src).test(document.getElementById('toast')?.textContent || ''), re.source);
    // After each change the page lists the users again; a full load before that answer came
    // would cut the request off, so wait for it.
    const relisted = () => page.waitForResponse((r) => r.url().endsWith('/api/v1/users') && r.request().method() === 'GET');
    const row = '#users tr[data-user="ulla"]';
    await open('/users');
    await page.waitForSelector(row);
    assert.equal(await page.locator('#users tr[data-user="admin"] select').count(), 0, 'no role select for yourself');
    assert.equal(await page.locator('#users tr[data-user="admin"] button.remove-user').count(), 0, 'no Remove for yourself');

    let again = relisted();
    await page.selectOption(`${row} select.user-role`, 'researcher');
    await toastSays(/ulla is now researcher/);
    await again;
    assert.equal((await listed('ulla')).role, 'researcher');
    assert.equal((await ulla.call('GET', '/me')).status, 401, 'her open session ended');
    await open('/users');
    assert.equal(await page.inputValue(`${row} select.user-role`), 'researcher');

    await page.click(`${row} button.reset-password`);
    await page.fill(`${row} input.new-password`, 'short');
    await page.click(`${row} button.save-password`);
    assert.equal(await page.textContent('#users-problem'), 'password must have at least 8 characters');
    await page.fill(`${row} input.new-password`, 'researcher-pw-9');
    again = relisted();
    await page.click(`${row} button.save-password`);
    await toastSays(/New password for ulla/);
    await again;
    assert.equal(await loginStatus('ulla', 'therapist-pw-1'), 401, 'the old password is refused');
    assert.equal(await loginStatus('ulla', 'researcher-pw-9'), 200, 'the new one works');
    await shot('10b-users-manage');

    await open('/users');
    again = relisted();
    await page.click(`${row} button.remove-user`);
    await again;
    await page.waitForSelector(row, { state: 'detached' });
    assert.equal(await listed('ulla'), undefined, 'no longer listed');
    assert.equal(await loginStatus('ulla', 'researcher-pw-9'), 401, 'cannot sign in');

    // Removed behind the page's back: the server's refusal is shown as is.
    const vic = (await admin.call('POST', '/users', { username: 'vic', password: 'vic-password', role: 'scheduler' })).json;
    await open('/users');
    await page.waitForSelector('#users tr[data-user="vic"]');
    assert.equal((await admin.call('DELETE', `/users/${vic.id}`)).status, 204);
    await page.click('#users tr[data-user="vic"] button.remove-user');
    await page.waitForSelector('#users-problem:not([hidden])');
    assert.equal(await page.textContent('#users-problem'), `no user ${vic.id}`);
  });

  await t.test('the calendar: day and week views, navigation, a patient filter, overdue sessions', async () => {
    const at = (days, hours) => { const d = new Date(); d.setDate(d.getDate() + days); d.setHours(hours, 0, 0, 0); return d; };
    const other = (await admin.call('POST', '/patients', { code: 'P-CAL', notes: '',
      limits: { theta_max_deg: { FE: 30, AA: 20, PS: 40 }, theta_v_max_deg_s: { FE: 60, AA: 60, PS: 60 } } })).json;
    const make = async (pid, when, exercise) => {
      const r = await admin.call('POST', '/sessions', { patient_id: pid, exercises: [{ exercise }], scheduled_for: when.toISOString() });
      assert.equal(r.status, 201, JSON.stringify(r.json));
      return r.json;
    };
    const overdue = await make(patientId, new Date(Date.now() - 120000), 'flexion-extension');
    const tomorrow = await make(patientId, at(1, 10), 'circumduction');
    const later = await make(other.id, at(2, 14), 'hold-stretch');
    // A time in the past is refused, beside the field.
    const past = await admin.call('POST', '/sessions', { patient_id: patientId, exercises: [{ exercise: 'flexion-extension' }], scheduled_for: at(-1, 10).toISOString() });
    assert.equal(past.status, 422);
    assert.equal(past.json.field, 'scheduled_for');
    await open('/today');
    await page.waitForSelector(`tr[data-session="${overdue.id}"]`);
    assert.equal(await page.textContent(`tr[data-session="${overdue.id}"] .badge`), 'overdue');
    assert.match(await page.textContent(`tr[data-session="${overdue.id}"]`), /Wrist flexion and extension/);
    await page.click('#next');
    await page.waitForSelector(`tr[data-session="${tomorrow.id}"]`);
    assert.equal(await page.locator(`tr[data-session="${overdue.id}"]`).count(), 0);
    await page.click('#view-week');
    await page.waitForSelector('.week');
    const day = (d) => `${d.getFullYear()}-${String(d.getMonth() + 1).padStart(2, '0')}-${String(d.getDate()).padStart(2, '0')}`;
    // The week holding tomorrow: each session on its own day (the one two days on may fall in the next week).
    assert.equal(await page.locator(`.week .day[data-date="${day(at(1, 10))}"] li[data-session="${tomorrow.id}"]`).count(), 1);
    await shot('13-calendar-week');
    await page.click('#today');
    await page.waitForSelector(`.week .day[data-date="${day(new Date())}"] li[data-session="${overdue.id}"]`);
    if (day(at(2, 14)) <= await page.getAttribute('.week .day:last-child', 'data-date')) {
      await page.waitForSelector(`.week .day[data-date="${day(at(2, 14))}"] li[data-session="${later.id}"]`);
      await page.selectOption('#calendar-patient', String(other.id));
      await page.waitForFunction(() => new URLSearchParams(location.hash.split('?')[1]).get('patient'));
      await page.waitForSelector(`li[data-session="${later.id}"]`);
      assert.equal(await page.locator(`li[data-session="${overdue.id}"]`).count(), 0, 'filtered to P-CAL');
    }
    // Reschedule, then keep the time: the edit is left, the session stays.
    await open('/today');
    await page.click(`tr[data-session="${overdue.id}"] button.reschedule`);
    await page.click(`tr[data-session="${overdue.id}"] button.keep-time`);
    assert.ok(await page.isVisible(`tr[data-session="${overdue.id}"] button.reschedule`));
    assert.equal((await admin.call('GET', `/sessions/${overdue.id}`)).json.status, 'scheduled');
    for (const s of [overdue, tomorrow, later]) await admin.call('DELETE', `/sessions/${s.id}`);
  });

  await t.test('a scheduler is offered no start control, and reschedules', async () => {
    const next = (await admin.call('POST', '/sessions', { patient_id: patientId, trajectory: 'hold', controller: 'pid', duration_s: 30,
      bounds: { target: 'error', theta_max_deg: { FE: 5, AA: 5, PS: 5 }, theta_v_max_deg_s: { FE: 10, AA: 10, PS: 10 } } })).json;
    await page.click('#logout');
    await page.waitForSelector('form.login');
    assert.equal(await page.isVisible('#estop'), false);
    assert.equal(await page.isVisible('#whoami'), false, 'no name shown once signed out');
    // Views load as they are opened: signing in to Today loads no plotting code.
    const loaded = [];
    const onRequest = (r) => loaded.push(new URL(r.url()).pathname);
    page.on('request', onRequest);
    await login('sam', 'scheduler-pw-1');
    await page.waitForSelector(`tr[data-session="${next.id}"]`);
    page.off('request', onRequest);
    assert.ok(loaded.some((u) => u.endsWith('/js/views/today.js')), loaded.join(' '));
    assert.ok(loaded.every((u) => !/^\/(js|css|vendor)\//.test(u)), `every file from its versioned path: ${loaded.join(' ')}`);
    assert.deepEqual(loaded.filter((u) => /uPlot|plot\.js|views\/(setup|live|report|lab|history)\.js/.test(u)), [], 'no uPlot for a scheduler\'s Today');
    assert.equal(await page.textContent('#whoami .role'), 'scheduler');
    await page.waitForSelector(`tr[data-session="${next.id}"]`);
    assert.equal(await page.locator('button.start').count(), 0, 'no start button on Today');
    assert.ok(await page.isVisible(`tr[data-session="${next.id}"] button:has-text("Cancel")`), 'may cancel');
    // Reschedule a few minutes later (earlier near midnight), staying today.
    const to = new Date(next.scheduled_for);
    to.setSeconds(0, 0);
    to.setMinutes(to.getMinutes() + (to.getHours() === 23 && to.getMinutes() > 50 ? -5 : 5));
    const pad = (x) => String(x).padStart(2, '0');
    const local = `${to.getFullYear()}-${pad(to.getMonth() + 1)}-${pad(to.getDate())}T${pad(to.getHours())}:${pad(to.getMinutes())}`;
    await page.click(`tr[data-session="${next.id}"] button.reschedule`);
    await page.fill(`tr[data-session="${next.id}"] input.when`, local);
    await page.click(`tr[data-session="${next.id}"] button.save-time`);
    await page.waitForFunction(() => /moved to/.test(document.getElementById('toast')?.textContent || ''));
    const moved = (await admin.call('GET', `/sessions/${next.id}`)).json;
    assert.equal(Date.parse(moved.scheduled_for), to.getTime(), `${moved.scheduled_for} vs ${to.toISOString()}`);
    await open(`/setup?patient=${patientId}`);
    await page.waitForSelector('#schedule');
    assert.equal(await page.locator('#start-now').count(), 0, 'no start-now in set-up');
    await open(`/live/${sessionId}`);
    await page.waitForSelector('#live-state');
    assert.equal(await page.locator('#stop-session').count(), 0);
    assert.equal(await page.locator('#reset-device').count(), 0, 'no device reset');
    assert.equal(await page.textContent('#device-banner strong'), 'FAULT', 'the latched fault, shown to everyone');
    assert.doesNotMatch(await page.textContent('#device-banner'), /null|undefined/);
    assert.ok(await page.isVisible('#estop'), 'but the E-STOP, for everyone');
    await open(`/today`);
    await page.waitForSelector(`tr[data-session="${next.id}"]`);
    await shot('10-today-scheduler');
    assert.equal(await page.locator('a[href="#/lab"]').count(), 0, 'no lab for a scheduler');
  });

  await t.test('a researcher compares controllers in the lab: the table is the API\'s, with plots beside it', async () => {
    assert.equal((await admin.call('POST', '/users', { username: 'rhea', password: 'researcher-pw-1', role: 'researcher' })).status, 201);
    await page.click('#logout');
    await page.waitForSelector('form.login');
    await login('rhea', 'researcher-pw-1');
    assert.equal(await page.locator('a[href="#/setup"]').count(), 0, 'a researcher schedules nothing');
    await page.click('a[href="#/lab"]');
    await page.waitForSelector('#lab-form');
    // The form refuses what the server would, before sending.
    await page.fill('#lab-duration', '500');
    await page.click('#run-compare');
    assert.match(await page.textContent('#lab-form .problem'), /duration_s must be 1-120 s/);
    await page.selectOption('#lab-group', '2');
    await page.fill('#lab-duration', '8');
    await page.click('#run-compare');
    await page.waitForSelector('#lab-table thead th:nth-child(5)');
    const shown = await page.$$eval('#lab-table td[data-metric]', (tds) => tds.map((td) => ({
      c: td.dataset.controller, j: td.dataset.joint, m: td.dataset.metric, v: td.textContent })));
    const api = (await admin.call('POST', '/compare', { group: 2, duration_s: 8, seed: 2026, plant: 'nominal' })).json;
    assert.equal(shown.length, 4 * 3 * 6);
    for (const x of shown) {
      const run = api.runs.find((r) => r.controller === x.c);
      const digits = { t_s_s: 2, max_abs_u_bar: 2, violations: 0 }[x.m] ?? 3;
      assert.equal(x.v, run.joints[x.j][x.m].toFixed(digits), `${x.c} ${x.j} ${x.m}`);
    }
    assert.equal(await page.locator('.lab-plots canvas').count(), 3, 'an error plot per joint beside the table');
    // The colour swatches show their colour (a style attribute was blocked by the CSP).
    const swatches = await page.$$eval('#lab-table .swatch', (els) => els.map((e) => getComputedStyle(e).backgroundColor));
    assert.equal(swatches.length, 4);
    for (const c of swatches) assert.notEqual(c, 'rgba(0, 0, 0, 0)');
    assert.equal(await page.locator('.lab-result ~ .plot-grid canvas').count(), 6, 'tracking and ΔP per joint');
    assert.match(await page.textContent('#lab-status'), /4 runs of 8,000 periods/);
    await shot('11-lab');
    assert.equal((await admin.call('GET', '/sessions?limit=500')).json.items.filter((x) => x.status === 'running').length, 0, 'nothing moved');
    assert.deepEqual(foreign, [], 'the page asked nothing of any other host');
  });

  await t.test('every API request the page made was authenticated by the session cookie alone', async () => {
    let checked = 0;
    const unanswered = [];
    for (const r of apiRequests) {
      const path = new URL(r.url()).pathname;
      // A request a navigation cut off may never settle: response() would wait for ever (it
      // once held this step until the suite's 300 s timeout). Such a one is listed, not waited on.
      const res = await Promise.race([r.response(), new Promise((ok) => setTimeout(() => ok(undefined), 3000))]);
      if (res === undefined) { unanswered.push(`${r.method()} ${path} (on ${r.openedOn})`); continue; }
      // Signing in, and the sign-in checks before it or after a logout, carry no session.
      if (path === '/api/v1/auth/login' || res?.status() === 401) continue;
      const headers = await r.allHeaders();
      assert.match(headers.cookie || '', /carpal_session=/, `${r.method()} ${path}`);
      assert.equal(headers.authorization, undefined, `${r.method()} ${path}: no bearer token`);
      checked++;
    }
    assert.ok(checked > 50, `${checked} requests checked`);
    if (unanswered.length) console.log(`requests a navigation cut off: ${unanswered.join(', ')}`);
    assert.ok(unanswered.length <= 3, `requests that never settled: ${unanswered.join(', ')}`);
  });
});

// The idle logout on its own server (a 6 s setting: the warning at 3 s, the logout at 6 s) and
// its own browser, so the suite above is never signed out.
test('idle logout: a warning with Stay signed in, then sign-out; never while a session runs', { timeout: 120000 }, async () => {
  // The wall clock: on the virtual one a 30-minute session can end within the test's seconds on
  // a fast machine. A loaded test machine may wake late: the supervisor is lenient here.
  const srv = await startServer({ clock: 'wall', extra: ['--idle-logout-s', '6', '--late-periods-max', '500'] });
  const browser = await chromium.launch({ executablePath: process.env.CHROMIUM || '/usr/bin/chromium', headless: true, args: CHROMIUM_ARGS });
  try {
    const boss = await apiClient(srv.base, 'admin', ADMIN_PASSWORD);
    assert.equal((await boss.call('GET', '/me')).json.idle_logout_s, 6);
    const p = await (await browser.newContext({ viewport: { width: 1366, height: 768 } })).newPage();
    p.setDefaultTimeout(15000);
    const signIn = async () => {
      await p.goto(`${srv.base}/?load=${Date.now()}#/login`);
      await p.fill('#username', 'admin');
      await p.fill('#password', ADMIN_PASSWORD);
      await p.click('form.login button[type=submit]');
      await p.waitForSelector('#whoami .user-name');
    };
    await signIn();
    // No input: the warning comes, with the time left; Stay signed in keeps the session.
    await p.waitForSelector('#idle-warning:not([hidden])', { timeout: 8000 });
    assert.match(await p.textContent('#idle-warning'), /signed out in \d+ s/);
    assert.equal(await p.evaluate(() => document.activeElement?.id), 'stay-signed-in');
    assert.ok(await p.isVisible('#estop'), 'E-STOP stays in reach');
    await p.screenshot({ path: join(ART, '13-idle-warning.png') });
    await p.click('#stay-signed-in');
    assert.ok(await p.isHidden('#idle-warning'));
    assert.ok(await p.isVisible('#whoami .user-name'), 'still signed in');
    // Then nothing: signed out, and the sign-in page says why; the token is revoked.
    await p.waitForSelector('form.login', { timeout: 10000 });
    assert.match(await p.textContent('#login-note'), /Signed out after 6 s without input/);
    assert.equal(await p.evaluate(async () => (await fetch('/api/v1/me', { credentials: 'same-origin' })).status), 401);
    assert.ok(await p.isHidden('#estop'));

    // A session on the robot: no warning and no logout, however long; after its end, the idle
    // time counts again.
    const pat = (await boss.call('POST', '/patients', { code: 'P-IDLE', notes: '',
      limits: { theta_max_deg: { FE: 40, AA: 30, PS: 40 }, theta_v_max_deg_s: { FE: 100, AA: 100, PS: 100 } } })).json;
    const s = (await boss.call('POST', '/sessions', { patient_id: pat.id, trajectory: 'group1', controller: 'dlfnn-ntsmc',
      duration_s: 1800, bounds: { target: 'error', theta_max_deg: { FE: 5, AA: 5, PS: 5 }, theta_v_max_deg_s: { FE: 10, AA: 10, PS: 10 } } })).json;
    await signIn();
    assert.equal((await boss.call('POST', `/sessions/${s.id}/start`)).status, 200);
    await p.waitForSelector('#running:not([hidden])');
    for (let i = 0; i < 10; i++) {
      await p.waitForTimeout(1000);
      assert.ok(await p.isHidden('#idle-warning'), `no warning while the session runs (${i + 1} s)`);
    }
    assert.equal((await boss.call('GET', `/sessions/${s.id}`)).json.status, 'running', 'the session ran all along');
    assert.ok(await p.isVisible('#whoami .user-name'), 'still signed in after 10 s without input');
    await boss.call('POST', '/estop');
    await p.waitForSelector('form.login', { timeout: 15000 });
  } finally {
    await browser.close();
    await srv.stop();
  }
});
