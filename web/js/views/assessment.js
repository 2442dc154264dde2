// Assessments (issue 13): start one for a patient, watch it run, read its result and accept
// the suggested safe range. The robot runs it like a session: E-STOP stops it at once.
import { get, post, JOINTS, JOINT_NAMES, RANGE_ENDS, HW_OMEGA_MAX } from '../api.js';
import { h, num, problemBox, statusBadge, fmtDateTime, toast } from '../util.js';
import { can } from '../roles.js';
import { navigate } from '../app.js';

const KINDS = {
  'passive-rom': ['Passive range of motion', 'The patient relaxes; the robot moves each joint slowly (5°/s) out from rest until the wrist resists (0.2 N·m), three times each way.'],
  'active-rom': ['Active range of motion', 'The robot goes transparent for 20 s; ask the patient to move each way as far as they can.'],
  resistance: ['Resistance to stretch (spasticity)', 'Stretches at 10, 30 and 60°/s within 80 % of the last passive range measured: does the resistance grow with speed?'],
};

export async function render(main, { parts, query, app }) {
  if (parts[0] === 'new') return start(main, app, Number(query.get('patient')));
  return show(main, app, Number(parts[0]));
}

async function start(main, app, patientId) {
  const p = await get(`/patients/${patientId}`);
  main.append(h('h1', `Assess ${p.code}`));
  if (!can(app.user, 'run')) {
    main.append(h('p.problem', 'Your role may not move the robot.'));
    return;
  }
  const problem = problemBox();
  const joints = {};
  const threshold = h('input#threshold', { type: 'number', step: 'any', min: 0, max: 5, value: 0.2, 'aria-label': 'Passive ROM stop torque (N·m)' });
  const cards = Object.entries(KINDS).map(([kind, [title, text]]) => h('div.card.assess-kind',
    h('h2', title), h('p.muted', text),
    h(`button.primary#assess-${kind}`, { type: 'button', onclick: () => go(kind) }, `Start ${title.toLowerCase()}`)));
  async function go(kind) {
    problem.show(null);
    const body = { kind, joints: JOINTS.filter((j) => joints[j].checked) };
    if (kind === 'passive-rom') body.threshold_nm = Number(threshold.value);
    try {
      const a = await post(`/patients/${patientId}/assessments`, body);
      navigate(`#/assessment/${a.id}`);
    } catch (e) { problem.show(e); }
  }
  main.append(
    h('p', 'Joints: ', JOINTS.map((j) => {
      joints[j] = h(`input#joint-${j}`, { type: 'checkbox', checked: true });
      return h('label.inline', joints[j], ` ${j} (${JOINT_NAMES[j]}) `);
    })),
    h('p', h('label.inline', { for: 'threshold' }, 'Passive ROM stops at '), threshold, ' N·m'),
    h('div.cols', cards), problem,
    h('p.muted', 'A simulator is not a patient: on the simulated robot these measure the simulated patient (docs/assessments.md).'));
}

// What the running assessment does now, in words (GET /device's assessment_phase).
const STAGES = { returning: 'Moving to the start', holding: 'Resting before the next stroke', measuring: 'Measuring',
  free: 'The robot is transparent: ask the patient to move each way as far as they can', done: 'Finishing' };
export function phaseText(ph) {
  if (!ph) return 'Starting…';
  const where = ph.joint ? ` · ${ph.joint} toward ${RANGE_ENDS[ph.joint][ph.toward === 'min' ? 0 : 1]}` : '';
  const speed = ph.speed_deg_s != null && ph.stage === 'measuring' ? ` at ${num(ph.speed_deg_s, 0)}°/s` : '';
  return `${STAGES[ph.stage] || ph.stage}${where}${speed}${ph.joint ? ` · repeat ${ph.repeat}` : ''}`;
}

// "a…b°" of a [min, max] pair, "—" where not measured.
const pair = (v, unit = '°', d = 1) => (Array.isArray(v) ? v.map((x) => (x == null ? '—' : num(x, d))).join(' … ') + unit : '—');

async function show(main, app, id) {
  const head = h('div');
  const body = h('div');
  main.append(head, body);
  let timer = null;
  async function refresh() {
    const a = await get(`/assessments/${id}`);
    const p = await get(`/patients/${a.patient_id}`);
    head.replaceChildren(h('div.view-head', h('h1', `${KINDS[a.kind]?.[0] || a.kind} · ${p.code}`),
      h('div.buttons', h('a.button.secondary', { href: `#/history/${p.id}` }, 'Patient history'))),
    h('p', statusBadge(a.status, a.reason), ` started ${fmtDateTime(a.started_at)}`, a.ended_at ? ` · ended ${fmtDateTime(a.ended_at)}` : '', ` · ${a.samples} samples`));
    if (a.status === 'running') {
      const d = await get('/device').catch(() => null);
      body.replaceChildren(h('p#assessment-phase', phaseText(d?.session_id === id ? d.assessment_phase : null)),
        h('p', 'Running. E-STOP stops it at once. ', h('a.button.secondary', { href: `#/live/${id}` }, 'Watch live'),
        can(app.user, 'run') ? h('button.secondary#stop-assessment', { type: 'button', onclick: async () => { await post(`/assessments/${id}/stop`); refresh(); } }, 'Stop') : null));
      timer = setTimeout(refresh, 500);
      return;
    }
    body.replaceChildren(...result(a, p, app, refresh));
  }
  await refresh();
  return () => clearTimeout(timer);
}

function result(a, p, app, refresh) {
  const r = a.result;
  if (!r) return [h('p.empty', 'No result: the assessment ended before it measured anything.')];
  const out = [];
  if (!r.complete) out.push(h('p.warn', 'Partial: it ended before its protocol did; what was not measured shows —.'));
  const rows = JOINTS.filter((j) => r.joints[j]).map((j) => {
    const x = r.joints[j];
    return h('tr', { dataset: { joint: j } },
      h('th', j, h('small.muted', ` ${RANGE_ENDS[j][0]} … ${RANGE_ENDS[j][1]}`)),
      h('td.rom', pair(x.rom_deg)),
      h('td', pair(x.rom_spread_deg)),
      h('td', pair(x.end_torque_nm, ' N·m', 2)),
      h('td', (x.limited_by || []).map((l) => l || '—').join(' / ')),
      h('td', x.resistance?.length ? x.resistance.map((s) => `${num(s.speed_deg_s, 0)}°/s: ${pair(s.mean_nm, ' N·m', 2)}`).join('; ') : '—'),
      h('td', pair(x.spasticity_index_nm_per_deg_s, '', 5)),
      h('td', pair(x.catch_angle_deg)),
      h('td.suggested', pair(x.suggested_range_deg)));
  });
  out.push(h('div.scroll', h('table.list.assessment-result',
    h('thead', h('tr', ['Joint', 'Range (min … max)', 'Spread of repeats', 'Torque at the ends', 'Ended by', 'Resistance (mean, min / max way)', 'Spasticity index (N·m per °/s)', 'Catch angle', 'Suggested safe range'].map((c) => h('th', c)))),
    h('tbody', rows))));
  const suggested = JOINTS.some((j) => r.suggested_range_deg?.[j]);
  if (a.status === 'completed' && suggested && can(app.user, 'editPatients')) {
    if (a.accepted_at) {
      out.push(h('p', `Accepted as ${p.code}'s safe range ${fmtDateTime(a.accepted_at)}.`));
    } else {
      const problem = problemBox();
      const speeds = {};
      const speedInputs = p.limits ? null : h('p', 'Speed limit θ̄v (°/s): ', JOINTS.map((j) => {
        speeds[j] = h(`input#accept-omega-${j}`, { type: 'number', step: 'any', min: 0, max: HW_OMEGA_MAX, value: 30, 'aria-label': `${j} speed limit (deg/s)` });
        return h('label.inline', ` ${j} `, speeds[j]);
      }));
      out.push(h('div.card',
        h('p', p.limits ? `Accepting replaces ${p.code}'s safe range on the measured joints; the change is kept in the range history.`
          : `${p.code} has no safe range yet: accepting gives them this one.`),
        speedInputs, problem,
        h('button.primary#accept-range', { type: 'button', onclick: async () => {
          problem.show(null);
          const body = {};
          if (!p.limits) body.theta_v_max_deg_s = Object.fromEntries(JOINTS.map((j) => [j, Number(speeds[j].value)]));
          try {
            await post(`/assessments/${a.id}/accept`, body);
            toast(`Safe range of ${p.code} updated`);
            refresh();
          } catch (e) { problem.show(e); }
        } }, 'Accept the suggested range')));
    }
  }
  out.push(h('p.muted', 'The suggested range is the measured one less a 5° margin each side, never excluding where the wrist rests. ',
    'A simulator is not a patient (docs/assessments.md).'));
  return out;
}
