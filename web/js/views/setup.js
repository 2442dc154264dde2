// Session set-up: patient, trajectory (with a preview of θd inside the patient's safe range),
// controller, bounds (checked as the server checks them), duration; start now or schedule.
// When the server refuses, its problem detail is shown as is.
import { get, post, JOINTS, HW_THETA_MAX, HW_OMEGA_MAX } from '../api.js';
import { h, problemBox } from '../util.js';
import { can } from '../roles.js';
import { plot, COLORS, constant } from '../plot.js';
import { navigate } from '../app.js';

export async function render(main, { query, app }) {
  if (!can(app.user, 'schedule')) {
    main.append(h('p.problem', 'Your role may not schedule sessions.'));
    return;
  }
  const [patients, trajectories, controllers] = await Promise.all([
    get('/patients?limit=500'), get('/trajectories'), get('/controllers')]);
  const byId = new Map(patients.items.map((p) => [p.id, p]));
  if (!patients.items.length) {
    main.append(h('h1', 'New session'), h('p.empty', 'Create a patient first. '), h('a.button.primary', { href: '#/patients/new' }, 'New patient'));
    return;
  }
  const problem = problemBox();
  const patientSel = h('select#patient', patients.items.map((p) => h('option', { value: p.id }, p.code)));
  if (query.get('patient')) patientSel.value = query.get('patient');
  const trajSel = h('select#trajectory', trajectories.map((t) => h('option', { value: t.name }, t.name)));
  const trajDesc = h('p.muted.desc');
  const ctrlSel = h('select#controller', controllers.map((c) => h('option', { value: c.name }, c.title)));
  const duration = h('input#duration', { type: 'number', min: 1, max: 1800, step: 'any', value: 60, required: true });
  const target = h('select#bound-target', h('option', { value: 'error' }, 'tracking errors (paper)'), h('option', { value: 'state' }, 'joint state'));
  const bounds = {};
  const boundRows = JOINTS.map((j) => {
    bounds[j] = {
      theta: h(`input#bound-theta-${j}`, { type: 'number', step: 'any', min: 0, value: 5 }),
      omega: h(`input#bound-omega-${j}`, { type: 'number', step: 'any', min: 0, value: 10 }),
    };
    return h('tr', h('th', j), h('td', bounds[j].theta, ' °'), h('td', bounds[j].omega, ' °/s'));
  });
  const when = h('input#when', { type: 'datetime-local' });
  const previewEl = h('div.plot.preview');
  const previewNote = h('p.preview-note', { role: 'status' });
  let previewPlot = null;

  async function refreshPreview() {
    const t = trajectories.find((x) => x.name === trajSel.value);
    trajDesc.textContent = t?.description || '';
    const p = byId.get(Number(patientSel.value));
    const d = Math.min(1800, Math.max(1, Number(duration.value) || 60));
    let pv;
    try { pv = await get(`/trajectories/${encodeURIComponent(trajSel.value)}/preview?duration_s=${d}&points=600`); } catch (e) {
      previewNote.textContent = e.message;
      return;
    }
    const x = pv.t_s;
    const series = [];
    const data = [x];
    const outside = [];
    for (const j of JOINTS) {
      const [lo, hi] = p.limits ? p.limits.range_deg[j] : [null, null];
      series.push({ label: `θd ${j}`, stroke: COLORS[j] });
      data.push(pv.theta_d_deg[j]);
      series.push({ label: `max ${j}`, stroke: COLORS[j], dash: [6, 6], width: 1 });
      data.push(constant(x, hi));
      series.push({ label: `min ${j}`, stroke: COLORS[j], dash: [6, 6], width: 1 });
      data.push(constant(x, lo));
      if (!p.limits) continue;
      const top = Math.max(...pv.theta_d_deg[j]);
      const bottom = Math.min(...pv.theta_d_deg[j]);
      const vpeak = Math.max(...pv.omega_d_deg_s[j].map(Math.abs));
      if (top > hi) outside.push(`${j} reaches ${top.toFixed(1)}° (safe range ${lo}…${hi}°)`);
      if (bottom < lo) outside.push(`${j} reaches ${bottom.toFixed(1)}° (safe range ${lo}…${hi}°)`);
      if (vpeak > p.limits.theta_v_max_deg_s[j]) outside.push(`${j} moves at ${vpeak.toFixed(1)}°/s (safe range ${p.limits.theta_v_max_deg_s[j]}°/s)`);
    }
    if (!p.limits) previewNote.textContent = `${p.code} has no safe range yet: enter one on the patient's page, or accept an assessment's suggestion. The server will refuse a session until then.`;
    else previewNote.textContent = outside.length ? `Outside ${p.code}'s safe range: ${outside.join('; ')}. The server will refuse it.` : `Inside ${p.code}'s safe range on every joint.`;
    previewNote.classList.toggle('warn', !p.limits || outside.length > 0);
    const title = `θd preview (${d} s) with the patient's safe range`;
    // Same series every time: update in place, so the form below never jumps under a click.
    if (previewPlot) {
      previewPlot.setData(data);
      previewPlot.root.querySelector('.u-title').textContent = title;
    } else {
      previewPlot = plot(previewEl, { title, yLabel: '°', series, data, height: 260 });
    }
  }

  function collect() {
    const p = byId.get(Number(patientSel.value));
    const d = Number(duration.value);
    if (!(Number.isFinite(d) && d >= 1 && d <= 1800)) throw new Error('duration_s must be 1-1800 s');
    const b = { target: target.value, theta_max_deg: {}, theta_v_max_deg_s: {} };
    for (const j of JOINTS) {
      const t = Number(bounds[j].theta.value);
      const v = Number(bounds[j].omega.value);
      if (!(Number.isFinite(t) && t > 0)) throw new Error(`bounds.theta_max_deg.${j} must be a finite number > 0`);
      if (t > HW_THETA_MAX[j]) throw new Error(`bounds.theta_max_deg.${j} = ${t} deg is beyond the hardware's range of ${HW_THETA_MAX[j]} deg`);
      if (!(Number.isFinite(v) && v > 0)) throw new Error(`bounds.theta_v_max_deg_s.${j} must be a finite number > 0`);
      if (v > HW_OMEGA_MAX) throw new Error(`bounds.theta_v_max_deg_s.${j} = ${v} deg/s is beyond the hardware's range of ${HW_OMEGA_MAX} deg/s`);
      const [lo, hi] = p.limits ? p.limits.range_deg[j] : [-Infinity, Infinity];
      if (b.target === 'state' && (-t < lo || t > hi)) throw new Error(`bounds.theta_max_deg.${j} = ${t} deg: [-${t}, ${t}] deg reaches beyond the patient's safe range of [${lo}, ${hi}] deg`);
      if (b.target === 'state' && p.limits && v > p.limits.theta_v_max_deg_s[j]) throw new Error(`bounds.theta_v_max_deg_s.${j} = ${v} deg/s is beyond the patient's safe range of ${p.limits.theta_v_max_deg_s[j]} deg/s`);
      b.theta_max_deg[j] = t;
      b.theta_v_max_deg_s[j] = v;
    }
    return { patient_id: p.id, trajectory: trajSel.value, controller: ctrlSel.value, duration_s: d, bounds: b };
  }

  async function submit(startNow) {
    problem.show(null);
    let body;
    try {
      body = collect();
      if (!startNow && when.value) body.scheduled_for = new Date(when.value).toISOString();
    } catch (e) { problem.show(e); return; }
    if (startNow) {
      // Refused before anything is created: a start on a busy or latched robot would leave a
      // scheduled session behind it.
      const d = await get('/device').catch(() => null);
      const busy = d && (d.session_id != null ? `session ${d.session_id} is running`
        : d.state !== 'idle' ? `the robot is ${d.state === 'estop' ? 'e-stopped' : d.state}; reset it first` : null);
      if (busy) { problem.show(new Error(`Not started, nothing scheduled: ${busy}.`)); return; }
    }
    let s;
    try { s = await post('/sessions', body); } catch (e) { problem.show(e); return; }
    if (!startNow) { navigate(`#/history/${s.patient_id}`); return; }
    try {
      await post(`/sessions/${s.id}/start`);
      navigate(`#/live/${s.id}`);
    } catch (e) {
      problem.show(new Error(`Session ${s.id} was scheduled but not started: ${e.message}`));
    }
  }

  [patientSel, trajSel].forEach((el) => el.addEventListener('change', refreshPreview));
  duration.addEventListener('change', refreshPreview);
  main.append(h('h1', 'New session'),
    h('form.card.setup', { novalidate: true, onsubmit: (ev) => { ev.preventDefault(); submit(false); } },
      h('div.cols',
        h('div',
          h('label', { for: 'patient' }, 'Patient'), patientSel,
          h('label', { for: 'trajectory' }, 'Trajectory'), trajSel, trajDesc,
          h('label', { for: 'controller' }, 'Controller'), ctrlSel,
          h('label', { for: 'duration' }, 'Duration (s, 1–1800)'), duration),
        h('div',
          h('label', { for: 'bound-target' }, 'Constraint bounds on'), target,
          h('table.form-grid', h('thead', h('tr', h('th', 'Joint'), h('th', 'θ̄'), h('th', 'θ̄v'))), h('tbody', boundRows)))),
      previewEl, previewNote,
      problem,
      h('div.buttons',
        can(app.user, 'run') ? h('button.primary#start-now', { type: 'button', onclick: () => submit(true) }, 'Start now') : null,
        h('label.inline', { for: 'when' }, 'or at ', when),
        h('button.secondary#schedule', { type: 'submit' }, 'Schedule'))));
  await refreshPreview();
  return () => previewPlot?.dispose();
}
