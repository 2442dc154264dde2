// Look at the live view over the serial path: `carpal devsim --pty` and `carpal serve --device
// serial:…` (wall clock), a Group 1 session, a screenshot of the live view with the link's
// counters after --seconds (default 8). Not part of CI; for looking, as the suite's screenshots are.
//   node tests/browser/look-serial.mjs [--seconds 8] [--out artifacts/serial-live.png]
import { spawn } from 'node:child_process';
import { join } from 'node:path';
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { chromium } from 'playwright-core';
import { startServer, apiClient, ADMIN_PASSWORD, CHROMIUM_ARGS, ROOT } from './server.mjs';

const arg = (name, dflt) => { const i = process.argv.indexOf(`--${name}`); return i > 0 ? process.argv[i + 1] : dflt; };
const seconds = Number(arg('seconds', 8));
const out = arg('out', join(ROOT, 'tests', 'browser', 'artifacts', 'serial-live.png'));
const bin = process.env.CARPAL_BIN || join(ROOT, 'target', 'debug', 'carpal');

const devsim = spawn(bin, ['devsim', '--pty'], { stdio: ['pipe', 'pipe', 'inherit'] });
const pty = await new Promise((resolve, reject) => {
  let text = '';
  devsim.stdout.on('data', (d) => { text += d; const m = text.match(/(\/dev\/pts\/\d+)/); if (m) resolve(m[1]); });
  devsim.on('exit', (c) => reject(new Error(`devsim exited ${c}: ${text}`)));
});
const server = await startServer({ clock: 'wall', extra: ['--device', `serial:${pty}`] });
const profile = mkdtempSync(join(tmpdir(), 'carpal-chromium-'));
let ctx;
try {
  const admin = await apiClient(server.base, 'admin', ADMIN_PASSWORD);
  const p = (await admin.call('POST', '/patients', { code: 'P-SERIAL', notes: '',
    limits: { theta_max_deg: { FE: 40, AA: 25, PS: 40 }, theta_v_max_deg_s: { FE: 60, AA: 60, PS: 60 } } })).json;
  const s = (await admin.call('POST', '/sessions', { patient_id: p.id, trajectory: 'group1', controller: 'dlfnn-ntsmc', duration_s: 60,
    bounds: { target: 'error', theta_max_deg: { FE: 5, AA: 5, PS: 5 }, theta_v_max_deg_s: { FE: 10, AA: 10, PS: 10 } } })).json;
  ctx = await chromium.launchPersistentContext(profile, { executablePath: process.env.CHROMIUM || '/usr/bin/chromium',
    headless: true, args: CHROMIUM_ARGS, viewport: { width: 1600, height: 1000 } });
  const page = ctx.pages()[0] || await ctx.newPage();
  await page.goto(`${server.base}/#/login`);
  await page.fill('#username', 'admin');
  await page.fill('#password', ADMIN_PASSWORD);
  await page.click('form.login button[type=submit]');
  await page.waitForSelector('#whoami .user-name');
  // On this loaded 2-core VM a stall can trip the link's timeout while idle (Chromium's start-up
  // does): a therapist would see the latched fault and press Reset, and so does this script,
  // saying so, up to 5 times.
  for (let k = 0; ; k++) {
    const d = (await admin.call('GET', '/device')).json;
    if (d.state !== 'idle') {
      console.log(`device ${d.state} before the start (${d.fault}); resetting`);
      await admin.call('POST', '/device/reset');
    }
    const started = await admin.call('POST', `/sessions/${s.id}/start`);
    if (started.status === 200) break;
    if (k === 4) throw new Error(`start: ${started.text}`);
  }
  await page.goto(`${server.base}/?load=1#/live/${s.id}`);
  await page.waitForSelector('#link-counters', { timeout: 15000 });
  await new Promise((r) => setTimeout(r, seconds * 1000));
  console.log(await page.textContent('#link-counters'));
  await page.screenshot({ path: out });
  console.log(`screenshot: ${out}`);
  await admin.call('POST', `/sessions/${s.id}/stop`);
} finally {
  await ctx?.close();
  await server.stop();
  devsim.kill('SIGTERM');
  rmSync(profile, { recursive: true, force: true });
}
