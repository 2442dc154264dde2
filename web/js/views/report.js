// The report after a session, in a therapist's terms: patient, therapist, date, what ran in
// plain words, outcomes with the ROM reached against the patient's range, notes and who signed
// them; the plots of the whole session from the server's decimated series (min/max per column,
// GET /sessions/{id}/samples/decimated); the engineering figures folded away; the CSV.
import { get, api, JOINTS, RANGE_ENDS, lengthText } from '../api.js';
import { h, num, fmtDateTime, statusBadge, trajName, problemBox, toast } from '../util.js';
import { can } from '../roles.js';
import { plot, COLORS, constant } from '../plot.js';

const METRICS = [
  ['rmse_deg', 'RMSE ē (°)', 3], ['e_m_deg', 'e_m (°)', 3], ['t_s_s', 't_s (s)', 3], ['band_deg', 'band (°)', 3],
  ['violations', 'violations', 0], ['violation_time_s', 'violation time (s)', 3], ['max_abs_u_bar', 'max |ΔP| (bar)', 3],
  ['recovery_s', 'recovery (s)', 3], ['pulse_max_dev_deg', 'pulse max dev (°)', 3],
];
const TIMING = [
  ['periods', 'periods', 0], ['wake_p50_us', 'wake-up p50 (µs)', 1], ['wake_p99_us', 'wake-up p99 (µs)', 1],
  ['wake_p999_us', 'wake-up p99.9 (µs)', 1], ['wake_max_us', 'wake-up max (µs)', 1], ['overruns', 'overruns', 0],
  ['compute_p99_us', 'compute p99 (µs)', 1], ['compute_max_us', 'compute max (µs)', 1],
];
// The decimated series' channels the plots draw, in the order draw() reads them.
const FIELDS = ['theta_d_deg', 'theta_deg', 'e1_deg', 'u_bar'];
const ch = (field, j) => 1 + FIELDS.indexOf(field) * 3 + j;

// What a session ran, in words: its exercises' summaries, or its trajectory's name.
const whatRan = (s) => (s.exercises?.length ? h('ul.plain', s.exercises.map((e) => h('li', e.summary)))
  : `Research trajectory ${trajName(s.trajectory)}`);

export async function render(main, { parts, app }) {
  const id = Number(parts[0]);
  const s = await get(`/sessions/${id}`);
  const p = await get(`/patients/${s.patient_id}`).catch(() => null);
  const csvUrl = `/api/v1/sessions/${id}/samples.csv`;
  // How long it ran: its control periods at 1 kHz (wall-clock timestamps would not do on the
  // virtual clock, which runs faster than time).
  const ran = s.ended_at ? (s.timing?.periods ?? s.samples + s.dropped_samples) / 1000 : null;
  main.append(h('div.view-head',
    h('h1', `Report: session ${id}`, p ? h('span.muted', ` · ${p.code}`) : null),
    h('div.buttons',
      // The server names the file (patient code, date): `download` without a name keeps it.
      ...(can(app.user, 'export') && s.samples > 0 && !s.raw_samples_removed_at ? [
        h('a.button.secondary#csv-download', { href: csvUrl, download: '' }, 'Download CSV'),
        h('a.button.secondary#parquet-download', { href: `/api/v1/sessions/${id}/samples.parquet`, download: '' }, 'Download Parquet')] : []),
      h('button.secondary#print-report', { type: 'button', onclick: () => window.print() }, 'Print'),
      p ? h('a.button.secondary', { href: `#/history/${p.id}` }, 'Patient history') : null)),
  h('dl.summary',
    h('dt', 'Patient'), h('dd', p ? `${p.code}${p.side ? `, ${p.side} side affected` : ''}` : `#${s.patient_id}`),
    h('dt', 'Therapist'), h('dd', s.signed?.started_by || '—'),
    h('dt', 'Date'), h('dd', fmtDateTime(s.started_at || s.scheduled_for)),
    h('dt', 'Exercise'), h('dd#what-ran', whatRan(s)),
    h('dt', 'Status'), h('dd', statusBadge(s.status, s.reason)),
    h('dt', 'Length'), h('dd', `${lengthText(s.duration_s)} planned${ran !== null ? `, ${lengthText(ran)} run` : ''}`),
    ...(s.raw_samples_removed_at ? [h('dt', 'Recording'), h('dd#raw-removed',
      `Full-rate samples removed ${fmtDateTime(s.raw_samples_removed_at)} (the clinic's retention policy); the plots show the kept range of every quarter second.`)] : [])));

  main.append(notesForm(s, app));
  // An assessment's result is on its own page; outcomes are an exercise's.
  if (s.kind === 'exercise') main.append(outcomesTable(s, p));

  // The engineer's figures (the controller, the bounds, the paper's tracking metrics, the loop's
  // timing in µs), folded away: a therapist reads the outcomes and the plots, and they are not
  // printed.
  main.append(h('details.engineering#engineering', h('summary', 'Engineering detail (controller, timing, tracking)'),
    h('dl.summary',
      h('dt', 'Controller'), h('dd', s.controller),
      h('dt', 'Safety limits'), h('dd', `on ${s.bounds.target === 'error' ? 'the deviation from the planned path' : 'the joint angle'}: ${JOINTS.map((j) => `${j} θ̄ ${s.bounds.theta_max_deg[j]}°, θ̄v ${s.bounds.theta_v_max_deg_s[j]}°/s`).join('; ')}`),
      h('dt', 'Samples'), h('dd', `${s.samples.toLocaleString()} stored, ${s.dropped_samples} dropped`)),
    s.metrics ? [h('h2', 'Tracking metrics'), h('table.list.metrics#metrics',
      h('thead', h('tr', h('th', 'metric'), JOINTS.map((j) => h('th.num', j)))),
      h('tbody', METRICS.map(([k, label, d]) => h('tr', { dataset: { metric: k } }, h('th', label),
        JOINTS.map((j) => h('td.num', { dataset: { joint: j } }, num(s.metrics[j]?.[k], d)))))))]
      : h('p.empty', s.status === 'running' ? 'The session is still running; metrics come when it ends.' : 'No metrics for this session.'),
    s.timing ? [h('h2', 'Control loop timing'), h('table.list.timing#timing',
      h('tbody', TIMING.map(([k, label, d]) => h('tr', h('th', label), h('td.num', num(s.timing[k], d))))))] : null));

  const plots = [];
  let alive = true;
  if (s.samples > 0) {
    const status = h('p.muted#plot-status', 'Loading samples…');
    const grid = h('div.plot-grid.report');
    main.append(h('h2', 'The whole session'), status, grid);
    if (!can(app.user, 'export')) {
      status.textContent = 'Your role may not export samples, so the plots of the samples are not shown.';
    } else {
      get(`/sessions/${id}/samples/decimated?columns=1200`).then((d) => {
        if (!alive) return;
        const cols = [d.t_s, ...FIELDS.flatMap((f) => JOINTS.map((j) => d.channels[`${f}_${j}`]))];
        status.textContent = `${d.samples.toLocaleString()} samples, drawn as ${d.t_s.length / 2} columns (min/max per column).`;
        draw(grid, s, cols, plots);
      }, (e) => { if (alive) status.textContent = `Cannot load the samples: ${e.message}`; });
    }
  }
  return () => { alive = false; plots.forEach((u) => u.dispose()); };
}

function draw(grid, s, c, plots) {
  const x = c[0];
  const errB = s.bounds.target === 'error';
  JOINTS.forEach((name, j) => {
    const el = h('div.plot', { dataset: { plot: `report-track-${name}` } });
    grid.append(el);
    plots.push(plot(el, { title: `${name}: θ and θd`, yLabel: '°', height: 220, minSpan: 2,
      series: [{ label: 'θ', stroke: COLORS[name], width: 3 }, { label: 'θd', stroke: COLORS.ref, dash: [8, 4] }],
      data: [x, c[ch('theta_deg', j)], c[ch('theta_d_deg', j)]] }));
  });
  JOINTS.forEach((name, j) => {
    const el = h('div.plot', { dataset: { plot: `report-error-${name}` } });
    grid.append(el);
    const series = [{ label: 'e', stroke: COLORS[name] }];
    const data = [x, c[ch('e1_deg', j)]];
    if (errB) {
      const b = s.bounds.theta_max_deg[name];
      series.push({ label: '+θ̄', stroke: COLORS.bound, width: 1 }, { label: '−θ̄', stroke: COLORS.bound, width: 1 });
      data.push(constant(x, b), constant(x, -b));
    }
    plots.push(plot(el, { title: `${name}: error e`, yLabel: '°', height: 220, minSpan: 2, series, data,
      bands: errB ? [{ series: [2, 3], fill: COLORS.band }] : undefined }));
  });
  const el = h('div.plot.wide');
  grid.append(el);
  plots.push(plot(el, { title: 'ΔP (ū, bar)', yLabel: 'bar', height: 220,
    series: JOINTS.map((j) => ({ label: j, stroke: COLORS[j] })), data: [x, ...JOINTS.map((_, j) => c[ch('u_bar', j)])] }));
}

// The clinical outcomes of a completed session (docs/assessments.md, "Session outcomes"); a
// session that did not complete has none, and says so rather than show the part it ran.
export const OUTCOMES = [
  ['rom', 'ROM reached (°)', (o) => o.rom_reached_deg ? o.rom_reached_deg.map((x) => num(x, 1)).join(' … ') : '—'],
  ['repetitions', 'Repetitions', (o) => num(o.repetitions, 0)],
  ['active', 'Active time (s)', (o) => num(o.active_time_s, 1)],
  ['resistance-mean', 'Resistance, mean (N·m)', (o) => num(o.resistance?.mean_nm, 3)],
  ['resistance-peak', 'Resistance, peak (N·m)', (o) => num(o.resistance?.peak_nm, 3)],
  ['sparc', 'Smoothness (SPARC; nearer 0 is smoother)', (o) => num(o.sparc_median, 2)],
];

function outcomesTable(s, p) {
  if (!s.outcomes) {
    return h('section#outcomes', h('h2', 'Outcomes'), h('p.muted', s.status === 'running'
      ? 'The session is still running; outcomes come when it completes.'
      : 'No outcomes: the session did not complete, and the part it ran is not an exercise\'s outcome.'));
  }
  return h('section#outcomes', h('h2', 'Outcomes'), h('table.list.outcomes',
    h('thead', h('tr', h('th', 'outcome'), JOINTS.map((j) => h('th.num', j)))),
    h('tbody', OUTCOMES.map(([k, label, cell]) => h('tr', { dataset: { outcome: k } }, h('th', label),
      JOINTS.map((j) => h('td.num', { dataset: { joint: j } }, s.outcomes[j] ? cell(s.outcomes[j]) : '—')))),
    // The ROM reached against the patient's safe range (their range now: it may have changed
    // since the session).
    p?.limits ? h('tr', { dataset: { outcome: 'range' } }, h('th', `Safe range now (°, ${JOINTS.map((j) => RANGE_ENDS[j].join('…')).join(' / ')})`),
      JOINTS.map((j) => h('td.num', { dataset: { joint: j } }, p.limits.range_deg[j].map((x) => num(x, 1)).join(' … ')))) : null)),
  h('p.muted', 'Resistance is estimated by the controller, less the robot\'s own share from a replay on its model; on a real robot the model\'s errors count as the patient\'s.'));
}

// The therapist's notes (PUT /sessions/{id}/notes): pain before and after (NRS 0-10), fatigue,
// why it ended early (asked for when it did), free text.
// Who signed the notes, and when.
const signedLine = (s) => (s.signed?.notes_by
  ? h('p.muted#notes-signed', `Signed by ${s.signed.notes_by}, ${fmtDateTime(s.signed.notes_at)}`) : null);

function notesForm(s, app) {
  const n = s.notes || {};
  const missing = (s.missing || []).includes('notes.stop_reason');
  if (!can(app.user, 'editPatients')) {
    return h('section.notes#notes', h('h2', 'Notes'), signedLine(s),
      s.notes ? h('p', `Pain ${n.pain_before ?? '—'} → ${n.pain_after ?? '—'} / 10 · fatigue ${n.fatigue ?? '—'} / 10. ${n.stop_reason ? `Ended early: ${n.stop_reason}. ` : ''}${n.text || ''}`) : h('p.muted', 'No notes.'),
      missing ? h('p.warn', 'It ended early and nobody has said why.') : null);
  }
  const scale = (id, label, v) => h('label.inline', { for: id }, `${label} `,
    h(`input#${id}`, { type: 'number', min: 0, max: 10, step: 1, value: v ?? '' }), ' / 10 ');
  const problem = problemBox();
  const text = h('textarea#notes-text', { rows: 2, 'aria-label': 'Notes' }, n.text || '');
  const reason = h('input#notes-stop-reason', { type: 'text', value: n.stop_reason || '', 'aria-label': 'Why it ended early' });
  const number = (id) => {
    const v = document.getElementById(id).value.trim();
    return v === '' ? null : Number(v);
  };
  const early = ['stopped', 'faulted', 'interrupted'].includes(s.status);
  return h('section.notes#notes', h('h2', 'Notes'), signedLine(s),
    h('p', scale('notes-pain-before', 'Pain before', n.pain_before), scale('notes-pain-after', 'Pain after', n.pain_after),
      scale('notes-fatigue', 'Fatigue', n.fatigue)),
    early ? h('p', h('label', { for: 'notes-stop-reason' }, 'Why it ended early'), reason,
      missing ? h('small.warn#stop-reason-missing', ' It ended early and nobody has said why yet.') : null) : null,
    text, problem,
    h('button.secondary#save-notes', { type: 'button', onclick: async () => {
      problem.show(null);
      const body = { pain_before: number('notes-pain-before'), pain_after: number('notes-pain-after'),
        fatigue: number('notes-fatigue'), stop_reason: early && reason.value.trim() ? reason.value.trim() : null, text: text.value };
      try {
        await api('PUT', `/sessions/${s.id}/notes`, body);
        toast('Notes saved');
        document.getElementById('stop-reason-missing')?.remove();
      } catch (e) { problem.show(e); }
    } }, 'Save notes'));
}
