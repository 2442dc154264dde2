// Session set-up in a therapist's terms (docs/exercises.md): an exercise from the catalogue, or
// the patient's program, with its amplitude as % of the patient's range, speed, dose and rests;
// the safety limits (θ̄, θ̄v) in plain words, defaulted from the range; the plan the server makes
// of it (summary, length, preview) before anything is stored. The controller and the paper's
// research trajectories sit under "Advanced / research" for admins. A refusal is shown beside
// the field it is about.
import { get, post, api, JOINTS, lengthText as minutes } from '../api.js';
import { h, problemBox } from '../util.js';
import { can } from '../roles.js';
import { plot, COLORS, constant } from '../plot.js';
import { navigate } from '../app.js';

const DEFAULT_CONTROLLER = 'dlfnn-ntsmc';

// θd of a min-jerk trajectory at `n` times over [0, duration] (the quintic of the server's
// trajectory, docs/api.md): [t, {FE: [], AA: [], PS: []}].
export function sampleMinJerk(waypoints, duration, n = 600) {
  const ts = Array.from({ length: n }, (_, i) => (duration * i) / (n - 1));
  const out = { FE: [], AA: [], PS: [] };
  let k = 0;
  for (const t of ts) {
    while (k < waypoints.length - 2 && t >= waypoints[k + 1].t_s) k++;
    const a = waypoints[k];
    const b = waypoints[Math.min(k + 1, waypoints.length - 1)];
    const span = b.t_s - a.t_s;
    const x = span > 0 ? Math.min(1, Math.max(0, (t - a.t_s) / span)) : 1;
    const s = x * x * x * (10 - 15 * x + 6 * x * x);
    JOINTS.forEach((j, i) => out[j].push(a.theta_deg[i] + (b.theta_deg[i] - a.theta_deg[i]) * s));
  }
  return [ts, out];
}

// A number field with its label and a place for its error.
function field(id, label, attrs) {
  const input = h(`input#${id}`, { type: 'number', step: 'any', ...attrs, 'aria-describedby': `${id}-error` });
  const error = h(`p.field-error#${id}-error`, { hidden: true });
  return { input, error, el: h('div.field', h('label', { for: id }, label), input, error) };
}

export async function render(main, { query, app }) {
  if (!can(app.user, 'schedule')) {
    main.append(h('p.problem', 'Your role may not schedule sessions.'));
    return;
  }
  const research = app.user.role === 'admin';
  const [patients, catalogue, trajectories, controllers] = await Promise.all([
    get('/patients?limit=500'), get('/exercises'), get('/trajectories'), get('/controllers')]);
  const byId = new Map(patients.items.map((p) => [p.id, p]));
  main.append(h('h1', 'New session'));
  if (!patients.items.length) {
    main.append(h('p.empty', 'Create a patient first. '), h('a.button.primary', { href: '#/patients/new' }, 'New patient'));
    return;
  }
  const dirs = catalogue.directions;
  const problem = problemBox();
  const patientSel = h('select#patient', patients.items.map((p) => h('option', { value: p.id }, p.code)));
  if (query.get('patient')) patientSel.value = query.get('patient');
  const patient = () => byId.get(Number(patientSel.value));

  // What to run.
  const modes = [['exercise', 'An exercise'], ['program', 'The patient\'s program'], ...(research ? [['trajectory', 'A research trajectory']] : [])];
  const modeInputs = modes.map(([v]) => h(`input#mode-${v}`, { type: 'radio', name: 'mode', value: v, checked: v === 'exercise' }));
  const mode = () => modeInputs.find((i) => i.checked).value;
  const modeBox = h('fieldset.modes', h('legend', 'What to do'),
    modes.map(([v, label], i) => h('label.check', { for: `mode-${v}` }, modeInputs[i], ' ', label)));

  // The exercise.
  const exSel = h('select#exercise', { 'aria-describedby': 'exercise-error' }, catalogue.exercises.map((e) => h('option', { value: e.name }, e.title)));
  const exDesc = h('p.muted.desc');
  const exError = h('p.field-error#exercise-error', { hidden: true });
  const jointSel = h('select#ex-joint', JOINTS.map((j) => h('option', { value: j }, `${j}: ${dirs[j].join(' / ')}`)));
  const jointRow = h('div.field', h('label', { for: 'ex-joint' }, 'Joint'), jointSel);
  const amp = [field('amp-min', '', { min: 0, max: 100 }), field('amp-max', '', { min: 0, max: 100 })];
  const speedKind = h('select#speed-kind', h('option', { value: 'peak' }, 'peak speed (°/s)'), h('option', { value: 'cpm' }, 'repetitions per minute'));
  const speed = field('speed', 'Speed', { min: 0 });
  speed.el.insertBefore(speedKind, speed.input);
  speedKind.setAttribute('aria-label', 'Speed given as');
  const doseKind = h('select#dose-kind', h('option', { value: 'reps' }, 'repetitions'), h('option', { value: 'minutes' }, 'minutes'));
  doseKind.setAttribute('aria-label', 'Dose given as');
  const dose = field('dose', 'Each set', { min: 0 });
  dose.el.insertBefore(doseKind, dose.input);
  const sets = field('sets', 'Sets', { min: 1, max: 20, step: 1 });
  const rest = field('rest', 'Rest between sets (s)', { min: 0, max: 600 });
  const hold = field('hold', 'Hold at each end (s)', { min: 0, max: 120 });
  const addToProgram = can(app.user, 'editPatients') ? h('button.secondary#add-to-program', { type: 'button' }, 'Add to the patient\'s program') : null;
  const exerciseBox = h('fieldset.exercise', h('legend', 'Exercise'),
    h('div.field', h('label', { for: 'exercise' }, 'Exercise'), exSel, exDesc, exError), jointRow,
    h('div.row', amp[0].el, amp[1].el), h('div.row', speed.el, dose.el), h('div.row', sets.el, rest.el, hold.el), addToProgram);

  // The program.
  const programList = h('ol.program');
  const programNote = h('p.muted');
  const programBox = h('fieldset.program-box', { hidden: true }, h('legend', 'Program'), programNote, programList);
  let program = null;

  // Research: the paper's trajectories, the controller, what the bounds apply to.
  const trajSel = h('select#trajectory', trajectories.map((t) => h('option', { value: t.name }, t.name)));
  const trajDesc = h('p.muted.desc');
  const duration = field('duration', 'Duration (s, 1–1800)', { min: 1, max: 1800, value: 60 });
  const trajBox = h('div.trajectory-box', { hidden: true }, h('div.field', h('label', { for: 'trajectory' }, 'Trajectory'), trajSel, trajDesc), duration.el);
  const ctrlSel = h('select#controller', controllers.map((c) => h('option', { value: c.name }, c.title)));
  ctrlSel.value = DEFAULT_CONTROLLER;
  const target = h('select#bound-target', h('option', { value: 'error' }, 'the deviation from the planned path'), h('option', { value: 'state' }, 'the joint angle itself'));
  const advanced = research ? h('details.advanced', h('summary', 'Advanced / research'),
    trajBox,
    h('div.field', h('label', { for: 'controller' }, 'Controller'), ctrlSel),
    h('div.field', h('label', { for: 'bound-target' }, 'Safety limits apply to'), target)) : null;

  // The safety limits.
  const bounds = {};
  const boundRows = JOINTS.map((j) => {
    bounds[j] = {
      theta: h(`input#bound-theta-${j}`, { type: 'number', step: 'any', min: 0, 'aria-label': `${j} (${dirs[j].join(' / ')}): how far the wrist may deviate from the planned path, θ̄ (°)` }),
      omega: h(`input#bound-omega-${j}`, { type: 'number', step: 'any', min: 0, 'aria-label': `${j}: how fast that deviation may grow, θ̄v (°/s)` }),
    };
    return h('tr', h('th', { scope: 'row' }, `${j} `, h('span.muted', dirs[j].join(' / '))), h('td', bounds[j].theta, ' °'), h('td', bounds[j].omega, ' °/s'));
  });
  const boundsError = h('p.field-error#bounds-error', { hidden: true });
  let boundsEdited = false;
  const boundsBox = h('fieldset.bounds', h('legend', 'Safety limits'),
    h('p.muted.desc', 'The controller keeps the wrist within these; defaults come from the patient\'s range.'),
    h('table.form-grid', h('thead', h('tr', h('th', { scope: 'col' }, 'Joint'),
      h('th', { scope: 'col' }, 'How far the wrist may deviate from the planned path, θ̄'),
      h('th', { scope: 'col' }, 'How fast that deviation may grow, θ̄v'))), h('tbody', boundRows)), boundsError);

  const summary = h('div.plan-summary', { role: 'status', 'aria-live': 'polite' });
  const previewEl = h('div.plot.preview');
  let previewPlot = null;
  const when = h('input#when', { type: 'datetime-local', 'aria-describedby': 'when-error' });
  const whenError = h('p.field-error#when-error', { hidden: true });
  const repeatBox = h('div.repeat');

  // Errors beside their fields.
  const errorSlots = [
    [/^patient_id/, null, patientSel],
    [/^exercises\[(\d+)\]\.amplitude_pct/, amp[0].error, amp[0].input],
    [/^exercises\[(\d+)\]\.(peak_speed_deg_s|cycles_per_min)/, speed.error, speed.input],
    [/^exercises\[(\d+)\]\.(repetitions|minutes)/, dose.error, dose.input],
    [/^exercises\[(\d+)\]\.sets/, sets.error, sets.input],
    [/^exercises\[(\d+)\]\.rest_s/, rest.error, rest.input],
    [/^exercises\[(\d+)\]\.hold_s/, hold.error, hold.input],
    [/^exercises\[(\d+)\]\.(exercise|joint)/, exError, exSel],
    [/^duration_s/, duration.error, duration.input],
    [/^bounds/, boundsError, null],
    [/^scheduled_for/, whenError, when],
  ];
  function clearErrors() {
    problem.show(null);
    for (const [, slot, input] of errorSlots) {
      if (slot) { slot.hidden = true; slot.textContent = ''; }
      input?.removeAttribute('aria-invalid');
    }
    programList.querySelectorAll('.field-error').forEach((e) => e.remove());
  }
  // Show a refusal at its field; true when it found one.
  function showError(err) {
    const f = err?.problem?.field;
    const message = f && err.message.startsWith(`${f}: `) ? err.message.slice(f.length + 2) : err?.message;
    if (f && mode() === 'program') {
      const m = f.match(/^exercises\[(\d+)\]/);
      const item = m && programList.children[Number(m[1])];
      if (item) { item.append(h('p.field-error', message)); return true; }
    }
    for (const [re, slot, input] of errorSlots) {
      if (!f || !re.test(f) || (mode() === 'trajectory' && f.startsWith('exercises['))) continue;
      if (!slot) break;
      slot.textContent = message;
      slot.hidden = false;
      input?.setAttribute('aria-invalid', 'true');
      return true;
    }
    problem.show(err);
    return false;
  }

  // The exercise as the form holds it.
  function spec() {
    const e = catalogue.exercises.find((x) => x.name === exSel.value);
    const n = (el) => (el.value === '' ? undefined : Number(el.value));
    const s = { exercise: e.name, amplitude_pct: [n(amp[0].input) ?? 0, n(amp[1].input) ?? 0] };
    if (e.name === 'hold-stretch') s.joint = jointSel.value;
    if (speedKind.value === 'peak') s.peak_speed_deg_s = n(speed.input); else s.cycles_per_min = n(speed.input);
    if (doseKind.value === 'reps') s.repetitions = n(dose.input); else s.minutes = n(dose.input);
    s.sets = n(sets.input);
    s.rest_s = n(rest.input);
    s.hold_s = n(hold.input);
    return Object.fromEntries(Object.entries(s).filter(([, v]) => v !== undefined && !Number.isNaN(v)));
  }

  // Labels follow the exercise: "Flexion (% of range)".
  function exerciseChanged() {
    const e = catalogue.exercises.find((x) => x.name === exSel.value);
    exDesc.textContent = e.description;
    jointRow.hidden = e.name !== 'hold-stretch';
    const joints = e.name === 'hold-stretch' ? [jointSel.value] : e.joints;
    [0, 1].forEach((d) => {
      amp[d].el.querySelector('label').textContent = `${joints.map((j) => dirs[j][d]).join(' and ')} (% of range)`.replace(/^./, (c) => c.toUpperCase());
      amp[d].input.value = e.defaults.amplitude_pct[d];
    });
    speedKind.value = 'peak';
    speed.input.value = '';
    speed.input.placeholder = `auto, ≤ ${e.defaults.peak_speed_deg_s}`;
    doseKind.value = 'reps';
    dose.input.value = e.defaults.repetitions;
    sets.input.value = e.defaults.sets;
    rest.input.value = e.defaults.rest_s;
    hold.input.value = e.defaults.hold_s;
  }

  function setBounds(b) {
    target.value = b.target;
    for (const j of JOINTS) {
      bounds[j].theta.value = b.theta_max_deg[j];
      bounds[j].omega.value = b.theta_v_max_deg_s[j];
    }
  }

  function collectBounds() {
    const b = { target: target.value, theta_max_deg: {}, theta_v_max_deg_s: {} };
    for (const j of JOINTS) {
      b.theta_max_deg[j] = Number(bounds[j].theta.value);
      b.theta_v_max_deg_s[j] = Number(bounds[j].omega.value);
    }
    return b;
  }

  // The body to post (without the time).
  function body() {
    const b = { patient_id: patient().id };
    if (mode() === 'trajectory') {
      b.trajectory = trajSel.value;
      b.duration_s = Number(duration.input.value);
    } else {
      b.exercises = mode() === 'program' ? (program?.exercises || []) : [spec()];
    }
    if (ctrlSel.value !== DEFAULT_CONTROLLER) b.controller = ctrlSel.value;
    if (boundsEdited || mode() === 'trajectory') b.bounds = collectBounds();
    return b;
  }

  function drawPreview(title, x, theta) {
    const p = patient();
    const series = [];
    const data = [x];
    for (const j of JOINTS) {
      const [lo, hi] = p.limits ? p.limits.range_deg[j] : [null, null];
      series.push({ label: `planned ${j}`, stroke: COLORS[j] }, { label: `safe max ${j}`, stroke: COLORS[j], dash: [6, 6], width: 1 },
        { label: `safe min ${j}`, stroke: COLORS[j], dash: [6, 6], width: 1 });
      data.push(theta[j], constant(x, hi), constant(x, lo));
    }
    // Same series every time: update in place, so the form below never jumps under a click.
    if (previewPlot) {
      previewPlot.setData(data);
      previewPlot.root.querySelector('.u-title').textContent = title;
    } else {
      previewPlot = plot(previewEl, { title, yLabel: '°', series, data, height: 240 });
    }
  }

  let seq = 0;
  async function refresh() {
    const n = ++seq;
    clearErrors();
    const m = mode();
    exerciseBox.hidden = m !== 'exercise';
    programBox.hidden = m !== 'program';
    trajBox.hidden = m !== 'trajectory';
    if (m === 'trajectory' && advanced) advanced.open = true;
    const p = patient();
    if (!p.limits) {
      summary.replaceChildren(h('p.warn', `${p.code} has no safe range yet: enter one on the patient's page, or accept an assessment's suggestion. No session can be scheduled until then.`));
      return;
    }
    if (m === 'trajectory') {
      const t = trajectories.find((x) => x.name === trajSel.value);
      trajDesc.textContent = t?.description || '';
      const d = Math.min(1800, Math.max(1, Number(duration.input.value) || 60));
      const pv = await get(`/trajectories/${encodeURIComponent(trajSel.value)}/preview?duration_s=${d}&points=600`).catch((e) => e);
      if (n !== seq) return;
      if (pv instanceof Error) { showError(pv); return; }
      summary.replaceChildren(h('p', `${trajSel.value}, ${minutes(d)}.`));
      drawPreview(`Planned path (${d} s) with the patient's safe range`, pv.t_s, pv.theta_d_deg);
      return;
    }
    const exercises = m === 'program' ? (program?.exercises || []) : [spec()];
    if (!exercises.length) { summary.replaceChildren(h('p.warn', `${p.code} has no program yet: add exercises to it from "An exercise".`)); return; }
    let plan;
    try { plan = await post('/exercises/plan', { patient_id: p.id, exercises }); } catch (e) {
      if (n !== seq) return;
      summary.replaceChildren(h('p.warn', 'This cannot be scheduled as it is: see the field marked.'));
      showError(e);
      return;
    }
    if (n !== seq) return;
    if (!boundsEdited) setBounds(plan.default_bounds);
    summary.replaceChildren(h('p', h('strong', `Lasts ${minutes(plan.duration_s)}.`)),
      h('ul', plan.exercises.map((e) => h('li', e.summary))));
    const [x, theta] = sampleMinJerk(plan.trajectory.waypoints, plan.duration_s);
    drawPreview(`Planned path (${minutes(plan.duration_s)}) with the patient's safe range`, x, theta);
  }

  async function loadProgram() {
    const p = patient();
    program = await get(`/patients/${p.id}/program`).catch(() => null);
    programList.replaceChildren();
    const items = program?.exercises || [];
    programNote.textContent = items.length ? `${p.code}'s program, in order${program.duration_s ? `: ${minutes(program.duration_s)} in all` : ''}.`
      : `${p.code} has no program yet.`;
    if (program?.problem) programNote.textContent += ` It no longer fits the patient's range: ${program.problem}`;
    items.forEach((e, i) => {
      const label = program.planned[i]?.summary || e.exercise;
      programList.append(h('li', label, can(app.user, 'editPatients')
        ? h('button.secondary.small', { type: 'button', 'aria-label': `Remove ${label} from the program`,
          onclick: () => saveProgram(items.filter((_, k) => k !== i)) }, 'Remove') : null));
    });
  }

  async function saveProgram(exercises) {
    clearErrors();
    try { await api('PUT', `/patients/${patient().id}/program`, { exercises }); } catch (e) { showError(e); return false; }
    await loadProgram();
    await refresh();
    return true;
  }

  async function loadRepeat() {
    const p = patient();
    repeatBox.replaceChildren();
    const hist = await get(`/patients/${p.id}/sessions?limit=20`).catch(() => null);
    const last = hist?.items.find((s) => s.kind === 'exercise' && s.ended_at);
    if (!last) return;
    const what = last.exercises ? last.exercises.map((e) => e.title).join(', ') : (typeof last.trajectory === 'string' ? last.trajectory : last.trajectory?.kind);
    repeatBox.append(h('button.secondary#repeat-last', { type: 'button', onclick: () => submitRepeat(last.id) },
      `Repeat last session (${new Date(last.ended_at).toLocaleDateString()}: ${what})`));
  }

  async function submitRepeat(id) {
    clearErrors();
    const body = {};
    if (when.value) body.scheduled_for = new Date(when.value).toISOString();
    try { await post(`/sessions/${id}/repeat`, body); } catch (e) { showError(e); return; }
    navigate(`#/history/${patient().id}`);
  }

  async function submit(startNow) {
    clearErrors();
    const b = body();
    if (!startNow && when.value) b.scheduled_for = new Date(when.value).toISOString();
    if (startNow) {
      // Refused before anything is created: a start on a busy or latched robot would leave a
      // scheduled session behind it.
      const d = await get('/device').catch(() => null);
      const busy = d && (d.session_id != null ? `session ${d.session_id} is running`
        : d.state !== 'idle' ? `the robot is ${d.state === 'estop' ? 'e-stopped' : d.state}; reset it first` : null);
      if (busy) { problem.show(new Error(`Not started, nothing scheduled: ${busy}.`)); return; }
    }
    let s;
    try { s = await post('/sessions', b); } catch (e) { showError(e); return; }
    if (!startNow) { navigate(`#/history/${s.patient_id}`); return; }
    try {
      await post(`/sessions/${s.id}/start`);
      navigate(`#/live/${s.id}`);
    } catch (e) {
      problem.show(new Error(`Session ${s.id} was scheduled but not started: ${e.message}`));
    }
  }

  let timer;
  const later = () => { clearTimeout(timer); timer = setTimeout(refresh, 250); };
  exSel.addEventListener('change', () => { exerciseChanged(); refresh(); });
  jointSel.addEventListener('change', () => { exerciseChanged(); refresh(); });
  for (const el of [amp[0].input, amp[1].input, speed.input, dose.input, sets.input, rest.input, hold.input, duration.input]) el.addEventListener('input', later);
  for (const el of [speedKind, doseKind, trajSel, ctrlSel]) el.addEventListener('change', refresh);
  modeInputs.forEach((i) => i.addEventListener('change', refresh));
  for (const j of JOINTS) for (const el of [bounds[j].theta, bounds[j].omega]) el.addEventListener('input', () => { boundsEdited = true; });
  target.addEventListener('change', () => { boundsEdited = true; });
  patientSel.addEventListener('change', async () => { boundsEdited = false; await Promise.all([loadProgram(), loadRepeat()]); refresh(); });
  addToProgram?.addEventListener('click', async () => {
    const ok = await saveProgram([...(program?.exercises || []), spec()]);
    if (ok) summary.prepend(h('p.ok', `Added to ${patient().code}'s program.`));
  });
  const pad = (x) => String(x).padStart(2, '0');
  const now = new Date();
  when.min = `${now.getFullYear()}-${pad(now.getMonth() + 1)}-${pad(now.getDate())}T${pad(now.getHours())}:${pad(now.getMinutes())}`;

  main.append(
    h('form.card.setup', { novalidate: true, onsubmit: (ev) => { ev.preventDefault(); submit(false); } },
      h('div.cols',
        h('div',
          h('div.field', h('label', { for: 'patient' }, 'Patient'), patientSel), repeatBox,
          modeBox, exerciseBox, programBox, advanced),
        h('div', boundsBox, summary, previewEl)),
      problem,
      h('div.buttons',
        can(app.user, 'run') ? h('button.primary#start-now', { type: 'button', onclick: () => submit(true) }, 'Start now') : null,
        h('label.inline', { for: 'when' }, 'or at ', when),
        h('button.secondary#schedule', { type: 'submit' }, 'Schedule'), whenError)));
  exerciseChanged();
  await Promise.all([loadProgram(), loadRepeat()]);
  await refresh();
  return () => previewPlot?.dispose();
}
