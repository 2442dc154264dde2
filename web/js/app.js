// The dashboard shell: who is signed in, the navigation, the device banner, the E-STOP (button,
// Space, Escape) and the hash router. Views live in views/*.js and render into <main id="view">.

import { api, get, post, setUnauthenticatedHandler } from './api.js';
import { h, parseHash, toast, hideToast } from './util.js';
import { can } from './roles.js';

export const app = {
  user: null,
  device: null,
  faultReason: null, // the last fault's reason (GET /device does not carry it)
  worker: null,
  listeners: new Set(), // (msg) => void, for live-stream events
  cleanup: null, // the current view's teardown
};

// Each view is loaded when it is first opened: a role loads only the views it opens, and uPlot
// (with plot.js) comes only with the views that plot.
const ROUTES = {
  login: () => import('./views/login.js'),
  today: () => import('./views/today.js'),
  patients: () => import('./views/patients.js'),
  history: () => import('./views/history.js'),
  setup: () => import('./views/setup.js'),
  live: () => import('./views/live.js'),
  report: () => import('./views/report.js'),
  lab: () => import('./views/lab.js'),
  users: () => import('./views/users.js'),
  assessment: () => import('./views/assessment.js'),
  robots: () => import('./views/robots.js'),
};

const NAV = [
  { route: 'today', label: 'Today', key: 't' },
  { route: 'patients', label: 'Patients', key: 'p' },
  { route: 'setup', label: 'New session', key: 'n', needs: 'schedule' },
  { route: 'live', label: 'Live', key: 'l' },
  // Only in a clinic of several robots (#/robots still opens with one).
  { route: 'robots', label: 'Robots', key: 'r', clinic: true },
  { route: 'lab', label: 'Lab', key: 'c', needs: 'lab' },
  { route: 'users', label: 'Users', key: 'u', needs: 'manageUsers' },
];

function renderChrome() {
  const signedIn = !!app.user;
  document.getElementById('top').hidden = !signedIn;
  document.getElementById('estop').hidden = !signedIn;
  document.body.classList.toggle('signed-in', signedIn);
  if (!signedIn) {
    document.getElementById('device-banner').hidden = true;
    document.getElementById('storage-banner').hidden = true;
    return;
  }
  const who = document.getElementById('whoami');
  who.replaceChildren(h('span.user-name', app.user.username), ' ', h(`span.role.role-${app.user.role}`, app.user.role));
  const nav = document.getElementById('nav');
  const current = parseHash().parts[0];
  nav.replaceChildren(...NAV.filter((n) => (!n.needs || can(app.user, n.needs)) && (!n.clinic || app.robots > 1)).map((n) =>
    h('a', {
      href: `#/${n.route}`,
      'aria-current': current === n.route ? 'page' : null,
      'aria-keyshortcuts': `Alt+${n.key.toUpperCase()}`,
      title: `Alt+${n.key.toUpperCase()}`,
    }, n.label)));
  renderDevice();
}

// Storage, from GET /device: while the database refuses the samples, say so (they wait in
// memory, at most 10 s of them, and no session starts).
function renderStorage() {
  const banner = document.getElementById('storage-banner');
  const st = app.user && app.device && app.device.storage;
  const failing = Boolean(st && st.ok === false && st.error);
  banner.hidden = !failing;
  if (!failing) return;
  const waiting = st.pending_chunks > 0 ? ` ${st.pending_chunks} s of samples wait in memory.` : '';
  banner.replaceChildren(
    h('strong', 'STORAGE FAULT'),
    h('span', `The database refuses writes (${st.error}).${waiting} No session can start until storage recovers.`),
  );
}

// The device's state, always visible: an e-stop or a fault is latched until reset.
export function renderDevice() {
  renderStorage();
  const banner = document.getElementById('device-banner');
  const d = app.device;
  // On every page: a session or assessment is moving the robot.
  const running = document.getElementById('running');
  running.hidden = !(app.user && d?.session_id);
  if (!running.hidden) {
    running.href = `#/live/${d.session_id}`;
    running.textContent = `● Session ${d.session_id} running`;
  }
  if (!app.user || !d) { banner.hidden = true; return; }
  // estop and faulted are latched until reset; stopped means the control thread has ended.
  const disconnected = d.connected === false && d.state !== 'stopped';
  const shown = ['estop', 'faulted', 'stopped'].includes(d.state) || disconnected;
  banner.hidden = !shown;
  document.body.classList.toggle('latched', shown);
  if (!shown) return;
  const reason = d.fault || app.faultReason || 'The robot tripped and was vented';
  const text = {
    estop: ['E-STOP ACTIVE', 'Robot vented. No motion until the device is reset.'],
    faulted: ['FAULT', `${reason.replace(/\.?$/, '.')} No motion until the device is reset.`],
    stopped: ['CONTROL STOPPED', 'The control thread has ended: no session can run. Restart the server.'],
  }[d.state] || ['DEVICE DISCONNECTED', 'The server has no link to the robot.'];
  banner.className = `banner-${text[0] === 'DEVICE DISCONNECTED' ? 'faulted' : d.state}`;
  banner.replaceChildren(...[
    h('strong', text[0]),
    h('span', text[1]),
    can(app.user, 'run') && d.state !== 'stopped'
      ? h('button.secondary#reset-device', { type: 'button', onclick: resetDevice }, 'Reset device') : null,
  ].filter(Boolean));
}

async function resetDevice() {
  try {
    app.device = await post('/device/reset');
    renderDevice();
    toast('Device reset: the robot is idle and safe.');
  } catch (e) {
    toast(e.message, 'error');
  }
}

export async function estop() {
  const btn = document.getElementById('estop');
  btn.classList.add('pressed');
  try {
    const r = await post('/estop');
    app.device = r.device;
    toast(`E-STOP: robot vented (${r.latency_ms.toFixed(1)} ms)`, 'error');
  } catch (e) {
    // The REST call failed: try the live socket as well, then say so.
    app.worker?.postMessage({ type: 'estop' });
    toast(`E-STOP request failed (${e.message}); sent over the live connection`, 'error');
  } finally {
    btn.classList.remove('pressed');
    renderDevice();
    app.listeners.forEach((f) => f({ type: 'estop-local', device: app.device }));
  }
}

function startWorker() {
  if (app.worker) return;
  // Relative to this module: under the versioned path (/v/VERSION/js/) when the page is.
  app.worker = new Worker(new URL('./live-worker.js', import.meta.url));
  app.worker.onmessage = (ev) => {
    const m = ev.data;
    if (m.type === 'event') {
      const f = m.msg;
      if (f.device) app.device = f.device;
      if (f.type === 'fault') {
        app.faultReason = f.reason;
        app.device = { ...(app.device || {}), state: 'faulted' };
      }
      if (f.type === 'state' && f.status === 'faulted') app.faultReason = f.reason;
      if (f.type === 'state' || f.type === 'reset' || f.type === 'fault') refreshDevice();
      renderDevice();
    }
    app.listeners.forEach((f) => f(m.type === 'event' ? m.msg : m));
  };
  app.worker.postMessage({ type: 'connect' });
}

function stopWorker() {
  if (!app.worker) return;
  app.worker.postMessage({ type: 'close' });
  app.worker.terminate();
  app.worker = null;
}

export async function refreshDevice() {
  try {
    app.device = await get('/device');
    renderDevice();
  } catch { /* shown by the next attempt */ }
}

export function navigate(hash) {
  if (location.hash === hash) route();
  else location.hash = hash;
}

let routeSeq = 0;
async function route() {
  const { parts, query } = parseHash();
  let name = parts[0] || 'today';
  if (!app.user && name !== 'login') {
    location.replace('#/login');
    return;
  }
  if (app.user && name === 'login') name = 'today';
  const load = ROUTES[name];
  if (app.cleanup) { try { app.cleanup(); } catch { /* ignore */ } app.cleanup = null; }
  renderChrome();
  // A page opened from the menu closes it.
  document.getElementById('menu-button').setAttribute('aria-expanded', 'false');
  // A toast belongs to the page it was raised on: it must not cover the next page's fields.
  hideToast();
  const main = document.getElementById('view');
  main.replaceChildren();
  document.body.dataset.view = name;
  const seq = ++routeSeq;
  if (!load) {
    main.append(h('h1', 'Not found'), h('p', 'No such page. '), h('a', { href: '#/today' }, 'Back to today'));
  } else {
    try {
      const view = await load();
      if (seq !== routeSeq) return; // another page was opened meanwhile: it renders
      app.cleanup = (await view.render(main, { parts: parts.slice(1), query, app })) || null;
    } catch (e) {
      main.append(h('div.problem', { role: 'alert' }, e.message));
    }
  }
  // A title per view (browser tabs, history, screen readers): the view's heading.
  const heading = main.querySelector('h1')?.textContent.trim();
  document.title = heading ? `${heading} · Carpal` : 'Carpal';
}

export async function signedIn(user) {
  // The login's answer names the user; GET /me adds the dashboard's settings (idle logout).
  app.user = user.idle_logout_s === undefined ? await get('/me') : user;
  idle.last = Date.now();
  try { app.robots = (await get('/robots')).length; } catch { app.robots = 1; }
  startWorker();
  await refreshDevice();
}

// why: a line for the sign-in page (after an idle logout).
export async function logout(why) {
  try { await api('POST', '/auth/logout', {}); } catch { /* the session is gone either way */ }
  app.user = null;
  app.device = null;
  app.loginNote = typeof why === 'string' ? why : null;
  showIdleWarning(false);
  stopWorker();
  navigate('#/login');
}

// Idle logout (GET /me's idle_logout_s, `carpal serve --idle-logout-min`; 0: never): after that
// long without input the page signs out, with a warning a minute before (half the time for a
// setting under 2 minutes) that offers "Stay signed in". Never while a session or an assessment
// runs on the robot: the device state (polled every 3 s, asked again before signing out) counts
// as activity. The warning is not modal: E-STOP stays in reach.
const idle = { last: Date.now(), checking: false };
function onInput() {
  // While the warning shows, only its button keeps the user signed in.
  if (document.getElementById('idle-warning').hidden) idle.last = Date.now();
}
function showIdleWarning(on, left) {
  const box = document.getElementById('idle-warning');
  if (on) {
    document.getElementById('idle-left').textContent = `${Math.max(0, Math.ceil(left))} s`;
    if (box.hidden) { box.hidden = false; document.getElementById('stay-signed-in').focus(); }
  } else {
    box.hidden = true;
  }
}
async function idleTick() {
  const limit = app.user?.idle_logout_s || 0;
  if (!limit) { showIdleWarning(false); return; }
  if (idle.checking) return;
  if (app.device?.session_id) idle.last = Date.now();
  const left = limit - (Date.now() - idle.last) / 1000;
  if (left > Math.min(60, limit / 2)) { showIdleWarning(false); return; }
  if (left > 0) { showIdleWarning(true, left); return; }
  idle.checking = true;
  try {
    await refreshDevice();
    if (app.device?.session_id) { idle.last = Date.now(); showIdleWarning(false); return; }
    const m = limit % 60 ? `${limit} s` : `${limit / 60} minute${limit === 60 ? '' : 's'}`;
    await logout(`Signed out after ${m} without input.`);
  } finally { idle.checking = false; }
}

function onKey(ev) {
  if (!app.user) return;
  const t = ev.target;
  const typing = t && (t.isContentEditable || ['INPUT', 'TEXTAREA', 'SELECT'].includes(t.tagName))
    && !['checkbox', 'radio', 'button', 'submit'].includes(t.type);
  // Escape always stops the robot; Space does unless the user is typing text. Space never
  // activates a focused button here: on this page Space means E-STOP.
  if (ev.key === 'Escape' || (ev.key === ' ' && !typing)) {
    ev.preventDefault();
    ev.stopPropagation();
    if (!ev.repeat) estop();
    return;
  }
  if (ev.altKey && !ev.ctrlKey && !ev.metaKey) {
    const n = NAV.find((x) => x.key === ev.key.toLowerCase());
    if (n && (!n.needs || can(app.user, n.needs))) {
      ev.preventDefault();
      navigate(`#/${n.route}`);
    }
  }
}

async function boot() {
  setUnauthenticatedHandler(() => {
    if (app.user) {
      app.user = null;
      stopWorker();
      toast('Signed out: your session has ended.', 'error');
      navigate('#/login');
    }
  });
  document.getElementById('estop').addEventListener('click', estop);
  document.getElementById('logout').addEventListener('click', logout);
  // Narrow screens (app.css): the menu button shows and hides the nav, the user and Log out.
  const menu = document.getElementById('menu-button');
  menu.addEventListener('click', () => menu.setAttribute('aria-expanded', String(menu.getAttribute('aria-expanded') !== 'true')));
  for (const ev of ['pointerdown', 'pointermove', 'keydown', 'wheel', 'touchstart']) window.addEventListener(ev, onInput, { capture: true, passive: true });
  document.getElementById('stay-signed-in').addEventListener('click', () => { idle.last = Date.now(); showIdleWarning(false); });
  setInterval(idleTick, 1000);
  // The hash is the router's: the skip link moves the focus without following its href.
  document.getElementById('skip').addEventListener('click', (e) => { e.preventDefault(); document.getElementById('view').focus(); });
  // Capture phase: Space/Escape reach the E-STOP before any focused control.
  window.addEventListener('keydown', onKey, true);
  window.addEventListener('keyup', (ev) => { if (ev.key === ' ' && app.user) ev.preventDefault(); }, true);
  window.addEventListener('hashchange', route);
  try {
    await signedIn(await get('/me'));
  } catch { app.user = null; }
  setInterval(() => { if (app.user) refreshDevice(); }, 3000);
  route();
}

boot();
