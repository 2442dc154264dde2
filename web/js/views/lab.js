// The controller lab (researchers): POST /compare runs every chosen controller on the simulated
// robot (never the real one) with the same trajectory, plant, seed and bounds, and shows the
// paper-shaped table beside the error plots, then the tracking plots of every run.
import { get, post, JOINTS } from '../api.js';
import { h, num, problemBox } from '../util.js';
import { can } from '../roles.js';
import { plot, COLORS } from '../plot.js';

// One colour per controller, distinct from the joints' (the plots here are per joint).
const CTRL_COLORS = ['#0b61d8', '#c2410c', '#7c3aed', '#15803d', '#0e7490', '#a16207'];
// The paper's Tables I–III (e_m, t_s, RMSE per joint), then the constraints and the effort.
const METRICS = [['e_m_deg', 'e_m (°)', 3], ['t_s_s', 't_s (s)', 2], ['rmse_deg', 'RMSE (°)', 3],
  ['band_deg', 'band (°)', 3], ['violations', 'violations', 0], ['max_abs_u_bar', 'max |ΔP| (bar)', 2]];

export async function render(main, { app }) {
  if (!can(app.user, 'lab')) {
    main.append(h('p.problem', 'The controller lab is for researchers.'));
    return;
  }
  const controllers = await get('/controllers');
  const problem = problemBox();
  const group = h('select#lab-group', [1, 2, 3].map((g) => h('option', { value: g }, `Group ${g}`)));
  const plant = h('select#lab-plant', h('option', { value: 'nominal' }, 'nominal'), h('option', { value: 'ideal' }, 'ideal'), h('option', { value: 'clinical' }, 'clinical'));
  const duration = h('input#lab-duration', { type: 'number', min: 1, max: 120, step: 'any', value: 60 });
  const seed = h('input#lab-seed', { type: 'number', min: 0, step: 1, value: 2026 });
  const target = h('select#lab-target', h('option', { value: 'error' }, 'tracking errors (paper)'), h('option', { value: 'state' }, 'joint state'));
  const theta = h('input#lab-theta', { type: 'number', step: 'any', min: 0, value: 5 });
  const omega = h('input#lab-omega', { type: 'number', step: 'any', min: 0, value: 10 });
  const picks = controllers.map((c) => h('input', { type: 'checkbox', value: c.name, checked: true, id: `lab-c-${c.name}` }));
  const status = h('p.muted#lab-status', { role: 'status' });
  const result = h('div#lab-result');
  const runBtn = h('button.primary#run-compare', { type: 'submit' }, 'Run comparison');
  let plots = [];
  let busy = false;

  function collect() {
    const d = Number(duration.value);
    if (!(Number.isFinite(d) && d >= 1 && d <= 120)) throw new Error('duration_s must be 1-120 s');
    const s = Number(seed.value);
    if (!(Number.isInteger(s) && s >= 0)) throw new Error('seed must be a whole number ≥ 0');
    const t = Number(theta.value);
    const v = Number(omega.value);
    if (!(Number.isFinite(t) && t > 0)) throw new Error('θ̄ must be a finite number > 0');
    if (!(Number.isFinite(v) && v > 0)) throw new Error('θ̄v must be a finite number > 0');
    const chosen = picks.filter((p) => p.checked).map((p) => p.value);
    if (!chosen.length) throw new Error('Pick at least one controller.');
    const each = (x) => Object.fromEntries(JOINTS.map((j) => [j, x]));
    return {
      group: Number(group.value), plant: plant.value, duration_s: d, seed: s, controllers: chosen,
      bounds: { target: target.value, theta_max_deg: each(t), theta_v_max_deg_s: each(v) },
    };
  }

  async function run() {
    if (busy) return;
    problem.show(null);
    let body;
    try { body = collect(); } catch (e) { problem.show(e); return; }
    busy = true;
    runBtn.disabled = true;
    const t0 = performance.now();
    const what = `${body.controllers.length} controller${body.controllers.length > 1 ? 's' : ''} × ${body.duration_s} s, Group ${body.group}, ${body.plant} plant`;
    const tick = setInterval(() => { status.textContent = `Running ${what}… ${((performance.now() - t0) / 1000).toFixed(1)} s`; }, 200);
    status.textContent = `Running ${what}…`;
    try {
      const r = await post('/compare', body);
      plots.forEach((u) => u.dispose());
      plots = [];
      result.replaceChildren();
      show(result, r, plots);
      status.textContent = `${r.runs.length} runs of ${r.steps.toLocaleString()} periods each, simulated in ${Math.round(r.elapsed_ms)} ms on the server (seed ${r.seed}). Plots: min and max of each of ${r.t_s.length / 2} columns.`;
    } catch (e) {
      problem.show(e);
      status.textContent = '';
    } finally {
      clearInterval(tick);
      busy = false;
      runBtn.disabled = false;
    }
  }

  main.append(h('h1', 'Controller lab'),
    h('p.muted', 'Every controller runs on the simulated robot with the same trajectory, plant, seed and bounds, as carpal compare does. The robot does not move.'),
    h('form.card.setup#lab-form', { novalidate: true, onsubmit: (ev) => { ev.preventDefault(); run(); } },
      h('div.cols',
        h('div',
          h('label', { for: 'lab-group' }, 'Trajectory'), group,
          h('label', { for: 'lab-plant' }, 'Plant'), plant,
          h('label', { for: 'lab-duration' }, 'Duration (s, 1–120)'), duration,
          h('label', { for: 'lab-seed' }, 'Seed'), seed),
        h('div',
          h('label', { for: 'lab-target' }, 'Constraint bounds on'), target,
          h('label', { for: 'lab-theta' }, 'θ̄, every joint (°)'), theta,
          h('label', { for: 'lab-omega' }, 'θ̄v, every joint (°/s)'), omega,
          h('fieldset.controllers', h('legend', 'Controllers'),
            controllers.map((c, i) => h('label.check', { for: picks[i].id }, picks[i], ` ${c.title}`))))),
      problem,
      h('div.buttons', runBtn)),
    status, result);
  return () => plots.forEach((u) => u.dispose());
}

// The best (lowest) value of a row is bold; ties are all bold.
function best(runs, joint, key) {
  const vals = runs.map((r) => r.joints[joint][key]).filter((x) => Number.isFinite(x));
  return vals.length > 1 ? Math.min(...vals) : null;
}

// A colour swatch. The colour goes through the CSSOM: the CSP (style-src 'self') blocks a style
// attribute, and the swatches showed no colour.
function swatch(c) {
  const el = h('span.swatch');
  el.style.backgroundColor = c;
  return el;
}

// One row per joint and metric, one column per controller: narrow enough to sit beside the plots.
function table(title, runs) {
  const color = (i) => CTRL_COLORS[i % CTRL_COLORS.length];
  return h('table.list.lab-table#lab-table',
    h('caption', title),
    h('thead', h('tr', h('th', { colspan: 2 }, h('span.sr-only', 'Joint and metric')), runs.map((r, i) => h('th.num', { dataset: { controller: r.controller } },
      swatch(color(i)), r.title)))),
    JOINTS.map((j) => h('tbody', { dataset: { joint: j } }, METRICS.map(([k, label, d], m) => h('tr', { dataset: { metric: k } },
      m === 0 ? h('th.joint', { rowspan: METRICS.length }, j) : null,
      h('th', label),
      runs.map((r) => {
        const v = r.joints[j][k];
        const b = best(runs, j, k);
        return h(`td.num${b !== null && v === b ? '.best' : ''}`, { dataset: { controller: r.controller, joint: j, metric: k } }, num(v, d));
      }))))));
}

function show(el, r, plots) {
  const series = r.runs.map((x, i) => ({ label: x.title, stroke: CTRL_COLORS[i % CTRL_COLORS.length] }));
  const download = h('a.button.secondary#lab-json', {
    href: URL.createObjectURL(new Blob([JSON.stringify(r, null, 1)], { type: 'application/json' })),
    download: `compare-group${r.group}-${r.plant}-seed${r.seed}.json`,
  }, 'Download JSON');
  const side = h('div.lab-tables',
    table(`Group ${r.group}, ${r.plant} plant, ${r.duration_s} s, seed ${r.seed}`, r.runs),
    h('p.muted', `Bounds: θ̄ = ${r.bounds.theta_max_deg.FE}°, θ̄v = ${r.bounds.theta_v_max_deg_s.FE}°/s on the ${r.bounds.target === 'error' ? 'tracking errors' : 'joint state'}. Bold: the lowest of a row. e_m: the largest error in the first seconds; t_s: settling time; RMSE from the steady state on (docs/reproduction.md).`),
    download);
  const errPlots = h('div.lab-plots');
  el.append(h('div.lab-result', side, errPlots));
  const x = r.t_s;
  // The errors at their own scale (a ±θ̄ band would flatten them); the bound is in the title.
  const bound = r.bounds.target === 'error' ? (j) => ` (bound ±${r.bounds.theta_max_deg[j]}°)` : () => '';
  for (const j of JOINTS) {
    const p = h('div.plot', { dataset: { plot: `lab-error-${j}` } });
    errPlots.append(p);
    plots.push(plot(p, { title: `${j}: tracking error e1${bound(j)}`, yLabel: '°', height: 200, minSpan: 0.05, series,
      data: [x, ...r.runs.map((run) => run.plot[j].e1_deg)] }));
  }
  const grid = h('div.plot-grid');
  el.append(h('h2', 'Tracking'), grid);
  for (const j of JOINTS) {
    const p = h('div.plot', { dataset: { plot: `lab-track-${j}` } });
    grid.append(p);
    plots.push(plot(p, { title: `${j}: θ and θd`, yLabel: '°', height: 220, minSpan: 2,
      series: [{ label: 'θd', stroke: COLORS.ref, dash: [8, 4], width: 2 }, ...series],
      data: [x, r.theta_d_deg[j], ...r.runs.map((run) => run.plot[j].theta_deg)] }));
  }
  for (const j of JOINTS) {
    const p = h('div.plot', { dataset: { plot: `lab-u-${j}` } });
    grid.append(p);
    plots.push(plot(p, { title: `${j}: ΔP (ū)`, yLabel: 'bar', height: 200, series,
      data: [x, ...r.runs.map((run) => run.plot[j].u_bar)] }));
  }
  const url = download.href;
  plots.push({ dispose: () => URL.revokeObjectURL(url) });
}
