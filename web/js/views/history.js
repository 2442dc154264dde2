// Patient history: every session with its status and metrics, and the trends over sessions
// (RMSE, e_m, settling time per joint) so progress shows at a glance.
import { get, JOINTS, rangeText } from '../api.js';
import { h, num, fmtDateTime, statusBadge, trajName } from '../util.js';
import { can } from '../roles.js';
import { plot, COLORS } from '../plot.js';

const FINISHED = ['completed', 'stopped', 'faulted', 'interrupted'];

export async function render(main, { parts, app }) {
  const id = Number(parts[0]);
  const [p, hist] = await Promise.all([get(`/patients/${id}`), get(`/patients/${id}/sessions?limit=500`)]);
  const all = hist.items.slice().sort((a, b) => (a.started_at || a.scheduled_for).localeCompare(b.started_at || b.scheduled_for));
  main.append(h('div.view-head',
    h('h1', `Patient ${p.code}`),
    h('div.buttons',
      can(app.user, 'editPatients') ? h('a.button.secondary', { href: `#/patients/${id}/edit` }, 'Edit') : null,
      can(app.user, 'run') ? h('a.button.secondary#assess', { href: `#/assessment/new?patient=${id}` }, 'Assess') : null,
      can(app.user, 'schedule') ? h('a.button.primary', { href: `#/setup?patient=${id}` }, 'New session') : null)),
  p.notes ? h('p', p.notes) : null,
  h('p.range', 'Safe range: ', p.limits ? JOINTS.map((j) => h('span.chip', `${j} ${rangeText(p.limits, j)}`))
    : h('span.chip.warn', 'none yet: enter one, or accept an assessment\'s suggestion, before a session'),
  p.side ? h('span.muted', ` · ${p.side} side`) : null));

  const sessions = all.filter((s) => s.kind === 'exercise');
  const assessments = all.filter((s) => s.kind !== 'exercise').reverse();
  if (assessments.length) {
    main.append(h('h2', `Assessments (${assessments.length})`), h('div.scroll', h('table.list.assessments',
      h('thead', h('tr', ['When', 'Kind', 'Status', 'FE', 'AA', 'PS', ''].map((c) => h('th', c)))),
      h('tbody', assessments.map((a) => h('tr', { dataset: { assessment: a.id } },
        h('td', fmtDateTime(a.started_at || a.scheduled_for)),
        h('td', a.kind),
        h('td', statusBadge(a.status, a.reason)),
        JOINTS.map((j) => h('td.num', a.result?.rom_deg?.[j] ? a.result.rom_deg[j].map((x) => num(x, 1)).join(' … ') + '°' : '—')),
        h('td', h('a.button.secondary', { href: `#/assessment/${a.id}` }, 'Result'))))))));
  }
  // Trends are over the sessions that ran their length: a stopped or faulted one ended early, and
  // its figures are not the exercise's (they are in the table below, marked by their status).
  const withMetrics = sessions.filter((s) => s.metrics && s.status === 'completed');
  const plots = [];
  const left = sessions.filter((s) => s.metrics && s.status !== 'completed').length;
  if (left) main.append(h('p.muted.trends-left-out', `${left} stopped, faulted or interrupted session${left === 1 ? ' is' : 's are'} left out of the trends.`));
  if (withMetrics.length) {
    const grid = h('div.plot-grid.trends');
    main.append(h('h2', `Trends over ${withMetrics.length} completed session${withMetrics.length === 1 ? '' : 's'}`), grid);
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
    main.append(h('div.scroll', h('table.list.history',
      h('thead',
        h('tr', h('th', { rowSpan: 2 }, 'When'), h('th', { rowSpan: 2 }, 'Trajectory'), h('th', { rowSpan: 2 }, 'Controller'),
          h('th', { rowSpan: 2 }, 'Status'), h('th', { colSpan: 3 }, 'RMSE (°)'), h('th', { colSpan: 3 }, 'e_m (°)'), h('th', { colSpan: 3 }, 't_s (s)'), h('th', { rowSpan: 2 }, '')),
        h('tr', [0, 1, 2].flatMap(() => JOINTS.map((j) => h('th.num', j))))),
      h('tbody', sessions.slice().reverse().map((s) => h('tr', { dataset: { session: s.id } },
        h('td', fmtDateTime(s.started_at || s.scheduled_for)),
        h('td', trajName(s.trajectory)),
        h('td', s.controller),
        h('td', statusBadge(s.status, s.reason)),
        metricCells(s, 'rmse_deg'), metricCells(s, 'e_m_deg'), metricCells(s, 't_s_s'),
        h('td', FINISHED.includes(s.status) ? h('a.button.secondary', { href: `#/report/${s.id}` }, 'Report')
          : s.status === 'running' ? h('a.button.primary', { href: `#/live/${s.id}` }, 'Live') : null)))))));
  }
  return () => plots.forEach((u) => u.dispose());
}
