// The live session: θ and θd per joint, the tracking errors with the bound bands, ΔP, elapsed
// time and state. Samples arrive in the live worker (every one kept at full rate); this view
// asks it for a snapshot decimated to the plot width once per animation frame.
import { get, post, JOINTS } from '../api.js';
import { h, num, fmtDuration, statusBadge, toast, trajName } from '../util.js';
import { can } from '../roles.js';
import { plot, COLORS, constant } from '../plot.js';
import { refreshDevice } from '../app.js';
import { phaseText } from './assessment.js';

const WINDOW_S = 10;
// Channel layout of the worker's snapshot: 0 = t, then per joint θd, θ, e1, ū.
const ch = (field, j) => 1 + ['theta_d_deg', 'theta_deg', 'e1_deg', 'u_bar'].indexOf(field) * 3 + j;

export async function render(main, { parts, app }) {
  let id = Number(parts[0]);
  if (!id) {
    await refreshDevice();
    id = app.device?.session_id;
    if (!id) {
      const r = await get('/sessions?status=running&limit=1');
      id = r.items[0]?.id;
    }
  }
  if (!id) {
    main.append(h('h1', 'Live'), h('p.empty', 'No session is running.'), h('a.button.secondary', { href: '#/today' }, 'Today'));
    return;
  }
  let s = await get(`/sessions/${id}`);
  const p = await get(`/patients/${s.patient_id}`).catch(() => null);
  const errBounds = s.bounds.target === 'error';

  const stateEl = h('div#live-state');
  const clock = h('div.big-number#elapsed', '00:00');
  const counters = h('div.counters#counters');
  const ended = h('div.ended#live-ended', { role: 'alert', hidden: true });
  const readout = h('table.readout', h('thead', h('tr', h('th', h('span.sr-only', 'Signal')), JOINTS.map((j) => h('th', j)))),
    h('tbody', ['θd (°)', 'θ (°)', 'e (°)', 'ΔP (bar)'].map((label, r) => h('tr', h('th', label),
      JOINTS.map((j) => h('td.num', { id: `ro-${r}-${j}` }, '—'))))));
  const stopBtn = can(app.user, 'run') ? h('button.secondary#stop-session', {
    type: 'button',
    onclick: async () => {
      try { s = await post(`/sessions/${id}/stop`); showState(s.status, s.reason); } catch (e) { toast(e.message, 'error'); }
    },
  }, 'Stop session') : null;

  const grid = h('div.plot-grid.live');
  // Which plots to show (for this tab): toggle buttons, not checkboxes, since Space is E-STOP
  // on this page and Enter presses a button.
  const show = app.liveShow || (app.liveShow = { track: true, error: true, dp: true });
  const toggles = h('div.plot-toggles#plot-toggles', { role: 'group', 'aria-label': 'Plots shown' }, h('span.muted', 'Show '),
    [['track', 'θ and θd'], ['error', 'error e'], ['dp', 'ΔP']].map(([k, label]) => h(`button.secondary.toggle#show-${k}`, {
      type: 'button',
      'aria-pressed': String(show[k]),
      onclick: (ev) => {
        show[k] = !show[k];
        ev.currentTarget.setAttribute('aria-pressed', String(show[k]));
        layout();
      },
    }, label)));
  main.append(
    h('div.view-head', h('h1', `Session ${id}`, p ? h('span.muted', ` · ${p.code}`) : null, h('span.muted', ` · ${trajName(s.trajectory)} · ${s.controller}`)),
      h('div.buttons', stopBtn)),
    ended,
    // From 1280 px the strip is a column beside the plots (app.css), so they fit the screen.
    h('div.live-body',
      h('div.live-strip', stateEl, h('div', clock, h('small.muted', ` of ${fmtDuration(s.duration_s)}`)), readout, counters, toggles, key()),
      grid));

  const plots = [];
  const track = [];
  const err = [];
  for (const [j, name] of JOINTS.entries()) {
    const el = h('div.plot', { dataset: { plot: `track-${name}` } });
    grid.append(el);
    const series = [{ label: `θ ${name}`, stroke: COLORS[name], width: 3 }, { label: `θd ${name}`, stroke: COLORS.ref, dash: [8, 4] }];
    if (!errBounds) series.push({ label: '+θ̄', stroke: COLORS.bound, width: 1 }, { label: '−θ̄', stroke: COLORS.bound, width: 1 });
    // The patient's safe range, dashed in the joint's colour as on the set-up preview.
    const range = p?.limits?.range_deg[name];
    if (range) series.push({ label: `safe max ${name}`, stroke: COLORS[name], dash: [6, 6], width: 1 }, { label: `safe min ${name}`, stroke: COLORS[name], dash: [6, 6], width: 1 });
    const u = plot(el, { title: `${name}: θ and θd`, yLabel: '°', series, height: 200, minSpan: 2, compact: true,
      bands: errBounds ? undefined : [{ series: [3, 4], fill: COLORS.band }] });
    track.push(u); plots.push(u);
    u.j = j;
    u.range = range;
  }
  for (const [j, name] of JOINTS.entries()) {
    const el = h('div.plot', { dataset: { plot: `error-${name}` } });
    grid.append(el);
    const series = [{ label: `e ${name}`, stroke: COLORS[name] }];
    if (errBounds) series.push({ label: '+θ̄', stroke: COLORS.bound, width: 1 }, { label: '−θ̄', stroke: COLORS.bound, width: 1 });
    const u = plot(el, { title: `${name}: error e = θ − θd`, yLabel: '°', series, height: 200, minSpan: 2, compact: true,
      bands: errBounds ? [{ series: [2, 3], fill: COLORS.band }] : undefined });
    err.push(u); plots.push(u);
    u.j = j;
  }
  const dpEl = h('div.plot.wide', { dataset: { plot: 'dp' } });
  grid.append(dpEl);
  const dp = plot(dpEl, { title: 'ΔP (ū, bar)', yLabel: 'bar', series: JOINTS.map((j) => ({ label: j, stroke: COLORS[j] })), height: 200, minSpan: 0.5, compact: true });
  plots.push(dp);
  dp.group = 'dp';
  track.forEach((u) => { u.group = 'track'; });
  err.forEach((u) => { u.group = 'error'; });

  // The chosen plots, as tall as the screen lets every row of them be seen at once (within
  // 110-200 px); in one column (a narrow screen) at their full height.
  function layout() {
    if (!grid.isConnected) return; // the view was left
    for (const u of plots) u.root.parentElement.hidden = !show[u.group];
    const shown = plots.filter((u) => show[u.group]);
    if (!shown.length) return;
    const oneColumn = getComputedStyle(grid).gridTemplateColumns.split(' ').length === 1;
    const rows = new Set(shown.map((u) => u.group)).size;
    const el = shown[0].root.parentElement;
    const chrome = el.getBoundingClientRect().height - shown[0].height; // title, padding
    // uPlot sizes itself a moment after it is made: measure once it has.
    if (chrome < 0) { requestAnimationFrame(layout); return; }
    const gap = parseFloat(getComputedStyle(grid).rowGap) || 0;
    const room = innerHeight - (grid.getBoundingClientRect().top + scrollY) - 12;
    const fit = Math.floor((room - gap * (rows - 1)) / rows - chrome);
    const height = oneColumn ? 200 : Math.max(110, Math.min(200, fit));
    for (const u of shown) if (u.height !== height) u.setSize({ width: u.width, height });
  }
  layout();
  addEventListener('resize', layout);

  function showState(status, reason) {
    stateEl.replaceChildren(h('span.label', 'State'), statusBadge(status, reason));
    stateEl.dataset.status = status;
    if (status !== 'running' && status !== 'scheduled') {
      // The last frame is a period short of the end: a completed session shows its length.
      if (status === 'completed') clock.textContent = fmtDuration(s.duration_s);
      ended.hidden = false;
      ended.className = `ended ended-${status}`;
      const what = { stopped: reason === 'e-stop' ? 'E-STOPPED' : 'STOPPED', faulted: 'FAULT', completed: 'COMPLETED', interrupted: 'INTERRUPTED' }[status] || status.toUpperCase();
      ended.replaceChildren(h('strong', what), h('span', reason ? ` ${reason}` : ''),
        h('a.button.primary#open-report', { href: `#/report/${id}` }, 'Open report'));
      stopBtn?.remove();
      layout();
    }
  }
  showState(s.status, s.reason);

  let pending = false;
  let raf = 0;
  let latestT = 0;
  let drawn = null; // the worker's data version on screen
  let redraws = 0;
  function frame() {
    raf = requestAnimationFrame(frame);
    if (!pending && app.worker) {
      pending = true;
      // Columns as wide as the narrow plots' pixels (min and max each), also for the wide ΔP plot:
      // a third of the points to draw at 1600 px, with every excursion still shown.
      app.worker.postMessage({ type: 'snap', width: Math.max(200, (plots.find((u) => show[u.group] && u !== dp) || dp).root.parentElement.clientWidth), windowS: WINDOW_S, since: drawn });
    }
  }
  function onSnap(m) {
    pending = false;
    if (m.unchanged) return; // no new sample: nothing to redraw
    drawn = m.version;
    if (m.stats.sessionId !== id || !m.cols[0].length) return;
    grid.dataset.redraws = ++redraws;
    const c = m.cols;
    const x = c[0];
    for (const u of track) {
      const d = [x, c[ch('theta_deg', u.j)], c[ch('theta_d_deg', u.j)]];
      if (!errBounds) { const b = s.bounds.theta_max_deg[JOINTS[u.j]]; d.push(constant(x, b), constant(x, -b)); }
      if (u.range) d.push(constant(x, u.range[1]), constant(x, u.range[0]));
      u.setData(d);
    }
    for (const u of err) {
      const d = [x, c[ch('e1_deg', u.j)]];
      if (errBounds) { const b = s.bounds.theta_max_deg[JOINTS[u.j]]; d.push(constant(x, b), constant(x, -b)); }
      u.setData(d);
    }
    dp.setData([x, ...JOINTS.map((_, j) => c[ch('u_bar', j)])]);
    if (m.stats.lastT !== latestT) {
      latestT = m.stats.lastT;
      clock.textContent = fmtDuration(latestT);
      clock.dataset.t = latestT;
      ['theta_d_deg', 'theta_deg', 'e1_deg', 'u_bar'].forEach((f, r) => JOINTS.forEach((j) => {
        document.getElementById(`ro-${r}-${j}`).textContent = num(m.last[f]?.[j], r === 3 ? 3 : 2);
      }));
    }
    // replaceChildren writes a null as the text "null": the optional lines are left out instead.
    counters.replaceChildren(...[
      h('span', `samples received ${m.stats.received.toLocaleString()}`),
      h('span', { class: m.stats.gapSamples ? 'warn' : '' }, `not shown (slow display) ${m.stats.gapSamples.toLocaleString()}`),
      h('small.muted', 'The recording on the server keeps every sample.'),
      s.kind !== 'exercise' && app.device?.session_id === id ? h('strong#live-phase', phaseText(app.device.assessment_phase)) : null,
      linkLine(app.device)].filter(Boolean));
    counters.dataset.received = m.stats.received;
  }
  const listener = (m) => {
    if (m.type === 'snap') onSnap(m);
    else if (m.type === 'state' && m.session_id === id) showState(m.status, m.reason);
    else if (m.type === 'fault') { ended.hidden = false; ended.className = 'ended ended-faulted'; ended.replaceChildren(h('strong', 'FAULT'), h('span', ` ${m.reason}`)); }
    else if (m.type === 'estop-local' || m.type === 'estop') get(`/sessions/${id}`).then((x) => showState(x.status, x.reason)).catch(() => {});
  };
  app.listeners.add(listener);
  // An end that came while this view was loading, or a missed event: ask the server now, and
  // every 2 s while the session runs.
  const check = () => get(`/sessions/${id}`).then((x) => { if (x.status !== stateEl.dataset.status) showState(x.status, x.reason); }).catch(() => {});
  check();
  const poll = setInterval(() => { if (['running', 'scheduled'].includes(stateEl.dataset.status)) check(); }, 2000);
  raf = requestAnimationFrame(frame);
  return () => {
    removeEventListener('resize', layout);
    clearInterval(poll);
    cancelAnimationFrame(raf);
    app.listeners.delete(listener);
    plots.forEach((u) => u.dispose());
  };
}

// The plots' key, once for all of them (they have no legend of their own, to fit the screen).
function key() {
  const swatch = (c, cls = '') => { const el = h(`span.swatch${cls}`); el.style.backgroundColor = c; return el; };
  return h('p.plot-key#plot-key', JOINTS.map((j) => [swatch(COLORS[j]), `${j} `]),
    h('br'), 'solid θ (or e), dashed θd, ', swatch(COLORS.bound, '.thin'), ' ±θ̄ with its band, thin dashes in the joint\'s colour: the patient\'s safe range');
}

// The serial link's counters (GET /device, refreshed every 3 s); nothing for the simulated robot.
function linkLine(d) {
  if (d?.mode !== 'serial' || !d.link) return null;
  const { measurements, lost, rejected, reconnects } = d.link;
  const share = measurements + lost ? (100 * lost) / (measurements + lost) : 0;
  return h(`span#link-counters${lost || rejected || reconnects ? '.warn' : ''}`,
    `serial link: ${measurements.toLocaleString()} frames, ${lost.toLocaleString()} lost (${share.toFixed(2)} %), `
    + `${rejected.toLocaleString()} rejected, ${reconnects} reconnects`);
}
