// Patient history: every session with its status and metrics, the trends of the clinical
// outcomes and assessment results (GET /patients/{id}/progress), and the tracking trends (RMSE,
// e_m, settling time per joint), so progress shows at a glance.
import { get, post, JOINTS, rangeText } from '../api.js';
import { h, num, fmtDateTime, statusBadge, toast } from '../util.js';
import { sessionWhat } from './today.js';
import { OUTCOMES } from './report.js';
import { navigate } from '../app.js';
import { can } from '../roles.js';
import { plot, COLORS } from '../plot.js';

const FINISHED = ['completed', 'stopped', 'faulted', 'interrupted'];

export async function render(main, { parts, app }) {
  const id = Number(parts[0]);
  const [p, hist, progress] = await Promise.all([get(`/patients/${id}`), get(`/patients/${id}/sessions?limit=500`),
    get(`/patients/${id}/progress`)]);
  const all = hist.items.slice().sort((a, b) => (a.started_at || a.scheduled_for).localeCompare(b.started_at || b.scheduled_for));
  main.append(h('div.view-head',
    h('h1', `Patient ${p.code}`),
    h('div.buttons',
      can(app.user, 'editPatients') ? h('a.button.secondary', { href: `#/patients/${id}/edit` }, 'Edit') : null,
      can(app.user, 'run') ? h('a.button.secondary#assess', { href: `#/assessment/new?patient=${id}` }, 'Assess') : null,
      can(app.user, 'schedule') ? h('a.button.primary', { href: `#/setup?patient=${id}` }, 'New session') : null)),
  p.notes ? h('p', p.notes) : '',
  h('p.range', 'Safe range: ', p.limits ? JOINTS.map((j) => h('span.chip', `${j} ${rangeText(p.limits, j)}`))
    : h('span.chip.warn', 'none yet: enter one, or accept an assessment\'s suggestion, before a session'),
  p.side ? h('span.muted', ` · ${p.side} side`) : null));

  const sessions = all.filter((s) => s.kind === 'exercise');
  const assessments = all.filter((s) => s.kind !== 'exercise').reverse();
  if (assessments.length) {
    main.append(h('h2', `Assessments (${assessments.length})`), h('div.scroll', h('table.list.assessments',
      h('thead', h('tr', ['When', 'Kind', 'Status', 'FE', 'AA', 'PS'].map((c) => h('th', c)), h('th', h('span.sr-only', 'Actions')))),
      h('tbody', assessments.map((a) => h('tr', { dataset: { assessment: a.id } },
        h('td', fmtDateTime(a.started_at || a.scheduled_for)),
        h('td', a.kind),
        h('td', statusBadge(a.status, a.reason)),
        JOINTS.map((j) => h('td.num', a.result?.rom_deg?.[j] ? a.result.rom_deg[j].map((x) => num(x, 1)).join(' … ') + '°' : '—')),
        h('td', h('a.button.secondary', { href: `#/assessment/${a.id}` }, 'Result'))))))));
  }
  const plots = [];
  const outcomePlots = [];
  const trendPlot = (grid, name, title, yLabel, series, data, into = plots) => {
    const el = h('div.plot', { dataset: { plot: name } });
    grid.append(el);
    into.push(plot(el, { title, xLabel: 'date', yLabel, points: true, height: 220, time: true, series, data }));
  };
  const when = (iso) => Date.parse(iso) / 1000;
  // max − min of a [min, max] pair; null where either end is.
  const span = (r) => (r && r[0] != null && r[1] != null ? r[1] - r[0] : null);
  const perJoint = JOINTS.map((j) => ({ label: j, stroke: COLORS[j] }));

  // Outcomes are a completed session's only: a stopped or faulted one ended early, and the part
  // it ran is not the exercise. The trends can be narrowed to one exercise; the sessions that
  // ended early are listed beside them, marked by how they ended.
  const exerciseNames = [...new Set(progress.sessions.flatMap((s) => s.exercises))];
  const byId = new Map(hist.items.map((s) => [s.id, s]));
  const filter = h('select#trend-exercise', h('option', { value: '' }, 'All exercises'),
    exerciseNames.map((n) => h('option', { value: n }, titleOf(hist.items, n))),
    h('option', { value: '-' }, 'Research trajectories'));
  const trendsBox = h('div.outcome-box');
  const drawOutcomes = () => {
    outcomePlots.splice(0).forEach((u) => u.dispose());
    trendsBox.replaceChildren();
    const f = filter.value;
    const chosen = progress.sessions.filter((s) => !f || (f === '-' ? !s.exercises.length : s.exercises.includes(f)));
    const done = chosen.filter((s) => s.outcomes);
    const early = chosen.filter((s) => !s.outcomes && s.status !== 'completed');
    if (early.length) {
      trendsBox.append(h('p.muted.trends-left-out', `Ended early, left out of the trends (${early.length}): `,
        early.map((s, i) => [i ? ', ' : '', h('a', { href: `#/report/${s.session_id}` }, `${fmtDateTime(s.started_at)} (${s.status})`)])));
    }
    if (!done.length) { trendsBox.append(h('p.empty', 'No completed session to show.')); return; }
    const grid = h('div.plot-grid.trends.outcome-trends');
    trendsBox.append(h('h3', `Outcomes over ${done.length} completed session${done.length === 1 ? '' : 's'}`), grid);
    const x = done.map((s) => when(s.started_at));
    const of = (fn) => JOINTS.map((j) => done.map((s) => (s.outcomes[j] ? fn(s.outcomes[j]) : null) ?? null));
    trendPlot(grid, 'trend-rom', 'ROM reached (max − min)', '°', perJoint, [x, ...of((o) => span(o.rom_reached_deg))], outcomePlots);
    trendPlot(grid, 'trend-resistance', 'Peak resistance', 'N·m', perJoint, [x, ...of((o) => o.resistance?.peak_nm)], outcomePlots);
    trendPlot(grid, 'trend-sparc', 'Smoothness (SPARC, nearer 0 is smoother)', '', perJoint, [x, ...of((o) => o.sparc_median)], outcomePlots);
    if (done.some((s) => s.pain_after != null || s.pain_before != null)) {
      trendPlot(grid, 'trend-pain', 'Pain (NRS 0-10)', '',
        [{ label: 'before', stroke: COLORS.ref }, { label: 'after', stroke: COLORS.bound }],
        [x, done.map((s) => s.pain_before), done.map((s) => s.pain_after)], outcomePlots);
    }
  };
  if (progress.sessions.length) {
    filter.addEventListener('change', drawOutcomes);
    main.append(h('div.view-head', h('h2', 'Outcomes'), h('label.inline', { for: 'trend-exercise' }, 'Exercise ', filter)), trendsBox);
    drawOutcomes();
  }
  const measured = progress.assessments.filter((a) => a.complete && a.status === 'completed');
  if (measured.length) {
    const grid = h('div.plot-grid.trends.assessment-trends');
    main.append(h('h2', `Assessments over time (${measured.length} complete)`), grid);
    for (const [kind, title, f, unit] of [
      ['passive-rom', 'Passive ROM (max − min)', (r) => span(r.rom_deg), '°'],
      ['active-rom', 'Active ROM (max − min)', (r) => span(r.rom_deg), '°'],
      ['resistance', 'Spasticity index, stretch toward max', (r) => r.spasticity_index_nm_per_deg_s?.[1], 'N·m/(°/s)'],
    ]) {
      const of = measured.filter((a) => a.kind === kind);
      if (!of.length) continue;
      const x = of.map((a) => when(a.started_at));
      trendPlot(grid, `trend-${kind}`, title, unit, perJoint,
        [x, ...JOINTS.map((j) => of.map((a) => (a.joints[j] ? f(a.joints[j]) : null) ?? null))]);
    }
  }

  // Tracking: engineering detail, over the sessions that ran their length.
  const withMetrics = sessions.filter((s) => s.metrics && s.status === 'completed');
  if (withMetrics.length) {
    const grid = h('div.plot-grid.trends');
    main.append(h('h2', `Tracking over ${withMetrics.length} completed session${withMetrics.length === 1 ? '' : 's'}`), grid);
    const x = withMetrics.map((_, i) => i + 1);
    for (const [key, title, unit] of [['rmse_deg', 'RMSE', '°'], ['e_m_deg', 'e_m (max |e| before 5 s)', '°'], ['t_s_s', 'Settling time t_s', 's']]) {
      const el = h('div.plot');
      grid.append(el);
      plots.push(plot(el, {
        title, xLabel: 'session', yLabel: unit, points: true, height: 220,
        series: JOINTS.map((j) => ({ label: j, stroke: COLORS[j] })),
        data: [x, ...JOINTS.map((j) => withMetrics.map((s) => s.metrics[j]?.[key] ?? null))],
      }));
    }
  }

  main.append(h('h2', `Sessions (${sessions.length})`));
  if (!sessions.length) {
    main.append(h('p.empty', 'No sessions yet.'));
  } else {
    const metricCells = (s, key) => JOINTS.map((j) => h('td.num', s.metrics ? num(s.metrics[j]?.[key]) : '—'));
    const compareBox = h('section#compare', { 'aria-live': 'polite' });
    const picked = () => [...main.querySelectorAll('input.compare:checked')].map((c) => byId.get(Number(c.value)));
    const compareBtn = h('button.secondary#compare-sessions', { type: 'button', disabled: true,
      onclick: () => compareBox.replaceChildren(compareTable(picked())) }, 'Compare the two chosen');
    const repeat = async (s) => {
      try {
        const n = await post(`/sessions/${s.id}/repeat`, {});
        toast(`Session ${n.id} scheduled now, like session ${s.id}`);
        navigate('#/today');
      } catch (e) { toast(e.message, 'error'); }
    };
    main.append(h('p.muted', 'Tick two sessions to compare them side by side. ', compareBtn), h('div.scroll', h('table.list.history',
      h('thead',
        h('tr', h('th', { rowSpan: 2 }, h('span.sr-only', 'Compare')), h('th', { rowSpan: 2 }, 'When'), h('th', { rowSpan: 2 }, 'Exercise'), h('th', { rowSpan: 2 }, 'Controller'),
          h('th', { rowSpan: 2 }, 'Status'), h('th', { colSpan: 3 }, 'RMSE (°)'), h('th', { colSpan: 3 }, 'e_m (°)'), h('th', { colSpan: 3 }, 't_s (s)'), h('th', { rowSpan: 2 }, h('span.sr-only', 'Actions'))),
        h('tr', [0, 1, 2].flatMap(() => JOINTS.map((j) => h('th.num', j))))),
      h('tbody', sessions.slice().reverse().map((s) => h('tr', { dataset: { session: s.id } },
        h('td', FINISHED.includes(s.status) ? h('input.compare', { type: 'checkbox', value: s.id, 'aria-label': `Compare session ${s.id}`,
          onchange: () => { compareBtn.disabled = picked().length !== 2; } }) : null),
        h('td', fmtDateTime(s.started_at || s.scheduled_for)),
        h('td', sessionWhat(s)),
        h('td', s.controller),
        h('td', statusBadge(s.status, s.reason)),
        metricCells(s, 'rmse_deg'), metricCells(s, 'e_m_deg'), metricCells(s, 't_s_s'),
        h('td.actions', h('div', FINISHED.includes(s.status) ? h('a.button.secondary', { href: `#/report/${s.id}` }, 'Report')
          : s.status === 'running' ? h('a.button.primary', { href: `#/live/${s.id}` }, 'Live') : null,
        FINISHED.includes(s.status) && can(app.user, 'schedule')
          ? h('button.secondary.repeat', { type: 'button', onclick: () => repeat(s) }, 'Repeat') : null))))))), compareBox);
  }
  return () => [...plots, ...outcomePlots].forEach((u) => u.dispose());
}

// An exercise's title from any session that ran it.
function titleOf(sessions, name) {
  for (const s of sessions) {
    const e = s.exercises?.find((x) => x.spec.exercise === name);
    if (e) return e.title;
  }
  return name;
}

// Two sessions side by side: what ran, how it ended, the outcomes per joint, the notes.
function compareTable([a, b]) {
  const row = (label, f, key) => h('tr', key ? { dataset: { compare: key } } : {}, h('th', { scope: 'row' }, label), h('td', f(a)), h('td', f(b)));
  const outcome = (fn) => (s) => (s.outcomes ? JOINTS.map((j) => `${j} ${s.outcomes[j] ? fn(s.outcomes[j]) : '—'}`).join(' · ') : 'none (did not complete)');
  return h('div.scroll', h('table.list.compare',
    h('caption', `Session ${a.id} and session ${b.id}`),
    h('thead', h('tr', h('td'), [a, b].map((s) => h('th', { scope: 'col' }, h('a', { href: `#/report/${s.id}` }, `Session ${s.id}, ${fmtDateTime(s.started_at)}`))))),
    h('tbody',
      row('Exercise', (s) => (s.exercises?.length ? s.exercises.map((e) => e.summary).join('; ') : sessionWhat(s)), 'what'),
      row('Status', (s) => statusBadge(s.status, s.reason)),
      OUTCOMES.map(([k, label, cell]) => row(label, outcome(cell), k)),
      row('Pain before → after', (s) => `${s.notes?.pain_before ?? '—'} → ${s.notes?.pain_after ?? '—'}`),
      row('Notes', (s) => s.notes?.text || '—'))));
}
