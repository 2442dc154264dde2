// Start a real `carpal serve` on a temporary database and port 0; read its address from stdout.
import { spawn } from 'node:child_process';
import { mkdtempSync, rmSync } from 'node:fs';
import { tmpdir } from 'node:os';
import { join, dirname } from 'node:path';
import { fileURLToPath } from 'node:url';

export const ROOT = join(dirname(fileURLToPath(import.meta.url)), '..', '..');
export const ADMIN_PASSWORD = 'admin-password-1';

// extra: more `carpal serve` arguments (e.g. ['--device', 'serial:/dev/pts/3']).
export async function startServer({ clock = 'virtual', extra = [] } = {}) {
  // run.sh builds into CARGO_TARGET_DIR when it is set.
  const bin = process.env.CARPAL_BIN || join(process.env.CARGO_TARGET_DIR || join(ROOT, 'target'), 'debug', 'carpal');
  const dir = mkdtempSync(join(tmpdir(), 'carpal-browser-'));
  const db = join(dir, 'carpal.db');
  const child = spawn(bin, ['serve', '--bind', '127.0.0.1:0', '--clock', clock, '--db', db, ...extra], {
    // The suite logs in often from one address: the default limit is 5 a minute.
    env: { ...process.env, CARPAL_ADMIN_PASSWORD: ADMIN_PASSWORD, CARPAL_LOGINS_PER_MINUTE: '100000', RUST_LOG: process.env.RUST_LOG || 'warn' },
    stdio: ['ignore', 'pipe', 'pipe'],
  });
  let log = '';
  child.stderr.on('data', (d) => { log += d; });
  const base = await new Promise((resolve, reject) => {
    let out = '';
    const timer = setTimeout(() => reject(new Error(`carpal serve did not start:\n${out}\n${log}`)), 30000);
    child.stdout.on('data', (d) => {
      out += d;
      const m = out.match(/listening on (http:\/\/\S+)/);
      if (m) { clearTimeout(timer); resolve(m[1]); }
    });
    child.on('exit', (code) => { clearTimeout(timer); reject(new Error(`carpal serve exited ${code}:\n${out}\n${log}`)); });
  });
  child.on('exit', (code, signal) => { log += `\n[carpal serve exited: code ${code}, signal ${signal}]\n`; });
  return {
    base,
    db,
    log: () => log,
    async stop() {
      child.kill('SIGTERM');
      await new Promise((r) => { if (child.exitCode !== null) r(); else child.on('exit', r); });
      rmSync(dir, { recursive: true, force: true });
    },
  };
}

// A tiny API client for the test's own set-up and cross-checks (bearer token, not the page's).
export async function apiClient(base, username, password) {
  const r = await fetch(`${base}/api/v1/auth/login`, {
    method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify({ username, password }),
  });
  if (!r.ok) throw new Error(`login ${username}: ${r.status}`);
  const { token } = await r.json();
  const call = async (method, path, body) => {
    const res = await fetch(`${base}/api/v1${path}`, {
      method,
      headers: { authorization: `Bearer ${token}`, ...(body ? { 'content-type': 'application/json' } : {}) },
      body: body ? JSON.stringify(body) : undefined,
    });
    const text = await res.text();
    let json = null;
    try { json = JSON.parse(text); } catch { /* not JSON */ }
    return { status: res.status, json, text };
  };
  return { call, token };
}

export const CHROMIUM_ARGS = ['--no-sandbox', '--disable-gpu', '--disable-background-networking',
  '--disable-component-update', '--disable-sync', '--no-first-run', '--disable-quic'];

// Another process's write transaction on `db` (python3's sqlite3, `BEGIN IMMEDIATE`): the server
// still reads, but its writes fail. Resolves once the lock is held; `release()` ends it.
export async function writeLock(db) {
  const code = 'import sqlite3, sys\n'
    + 'c = sqlite3.connect(sys.argv[1], isolation_level=None)\n'
    + 'c.execute("BEGIN IMMEDIATE")\n'
    + 'print("locked", flush=True)\n'
    + 'sys.stdin.read()\n';
  const child = spawn('python3', ['-c', code, db], { stdio: ['pipe', 'pipe', 'inherit'] });
  await new Promise((resolve, reject) => {
    child.stdout.on('data', (d) => { if (String(d).includes('locked')) resolve(); });
    child.on('exit', (c) => reject(new Error(`the write lock's process exited ${c}`)));
  });
  return {
    async release() {
      child.stdin.end();
      await new Promise((r) => { if (child.exitCode !== null) r(); else child.on('exit', r); });
    },
  };
}
