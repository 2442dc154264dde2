// Patients: the list with search, and the create/edit form with the safe range per joint.
import { get, post, patch, del, JOINTS, JOINT_NAMES, HW_THETA_MAX, HW_OMEGA_MAX, RANGE_ENDS, rangeText } from '../api.js';
import { h, problemBox, toast } from '../util.js';
import { can } from '../roles.js';
import { navigate } from '../app.js';

export async function render(main, { parts, query, app }) {
  if (parts[0] === 'new') return form(main, app, null);
  if (parts[1] === 'edit') return form(main, app, await get(`/patients/${Number(parts[0])}`));
  return list(main, app, query.get('q') || '');
}

async function list(main, app, q) {
  const search = h('input#patient-search', {
    type: 'search', value: q, placeholder: 'Search code or notes', 'aria-label': 'Search patients',
  });
  const body = h('tbody');
  const count = h('span.muted');
  let seq = 0;
  async function load() {
    const mine = ++seq;
    const r = await get(`/patients?limit=500&q=${encodeURIComponent(search.value.trim())}`);
    if (mine !== seq) return;
    count.textContent = `${r.total} patient${r.total === 1 ? '' : 's'}`;
    body.replaceChildren(...r.items.map((p) => h('tr', { dataset: { patient: p.id } },
      h('td.code', h('a', { href: `#/history/${p.id}` }, p.code)),
      h('td', p.notes),
      h('td.range', p.limits ? JOINTS.map((j) => h('span.chip', `${j} ${rangeText(p.limits, j)}`)) : h('span.chip.warn', 'no safe range yet')),
      h('td.actions', h('div',
        h('a.button.secondary', { href: `#/history/${p.id}` }, 'History'),
        can(app.user, 'editPatients') ? h('a.button.secondary', { href: `#/patients/${p.id}/edit` }, 'Edit') : null,
        can(app.user, 'schedule') ? h('a.button.primary', { href: `#/setup?patient=${p.id}` }, 'New session') : null)))));
    if (!r.items.length) body.append(h('tr', h('td.empty', { colSpan: 4 }, search.value.trim() ? 'No patient matches.' : 'No patients yet.')));
  }
  let timer;
  search.addEventListener('input', () => { clearTimeout(timer); timer = setTimeout(load, 200); });
  main.append(
    h('div.view-head', h('h1', 'Patients ', count),
      can(app.user, 'editPatients') ? h('a.button.primary#new-patient', { href: '#/patients/new' }, 'New patient') : null),
    h('div.search', search),
    h('table.list', h('thead', h('tr', ['Code', 'Notes', 'Safe range (min…max · θ̄v)'].map((c) => h('th', c)), h('th', h('span.sr-only', 'Actions')))), body));
  await load();
  search.focus();
}

function form(main, app, patient) {
  if (!can(app.user, 'editPatients')) {
    main.append(h('p.problem', 'Your role may not create or edit patients.'));
    return;
  }
  const problem = problemBox();
  const code = h('input#code', { required: true, maxLength: 64, value: patient?.code || '', autocomplete: 'off' });
  const notes = h('textarea#notes', { rows: 2 }, patient?.notes || '');
  const side = h('select#side', h('option', { value: '' }, 'not recorded'),
    h('option', { value: 'left' }, 'left'), h('option', { value: 'right' }, 'right'));
  side.value = patient?.side || '';
  // No default range: a new patient's fields start empty (issue 13).
  const lim = patient?.limits;
  const inputs = {};
  const rows = JOINTS.map((j) => {
    const hw = HW_THETA_MAX[j];
    const [lo, hi] = lim ? lim.range_deg[j] : ['', ''];
    const number = (id, value, min, max, label) => h(`input#${id}`, { type: 'number', step: 'any', min, max, value, 'aria-label': label });
    inputs[j] = {
      lo: number(`min-${j}`, lo, -hw, hw, `${j} ${RANGE_ENDS[j][0]} end (deg)`),
      hi: number(`max-${j}`, hi, -hw, hw, `${j} ${RANGE_ENDS[j][1]} end (deg)`),
      omega: number(`omega-${j}`, lim ? lim.theta_v_max_deg_s[j] : '', 0, HW_OMEGA_MAX, `${j} speed limit (deg/s)`),
    };
    return h('tr',
      h('th', j, h('small.muted', ` ${JOINT_NAMES[j]}`)),
      h('td', inputs[j].lo, h('small.muted', ` ° ${RANGE_ENDS[j][0]} (≥ −${hw})`)),
      h('td', inputs[j].hi, h('small.muted', ` ° ${RANGE_ENDS[j][1]} (≤ ${hw})`)),
      h('td', inputs[j].omega, h('small.muted', ` °/s (≤ ${HW_OMEGA_MAX})`)));
  });
  // The server's rules (docs/api.md): finite, min < max, within the hardware's range; speeds
  // > 0 and within the hardware's limit. All fields empty: no range (yet).
  function collect() {
    if (!code.value.trim()) throw new Error('The code is required');
    const body = { code: code.value.trim(), notes: notes.value };
    if (side.value) body.side = side.value;
    const fields = JOINTS.flatMap((j) => [inputs[j].lo, inputs[j].hi, inputs[j].omega]);
    if (fields.every((f) => f.value.trim() === '')) {
      if (lim) throw new Error('A safe range cannot be removed; enter the new one');
      return body;
    }
    const limits = { range_deg: {}, theta_v_max_deg_s: {} };
    for (const j of JOINTS) {
      const [lo, hi, v] = [inputs[j].lo, inputs[j].hi, inputs[j].omega].map((f) => (f.value.trim() === '' ? NaN : Number(f.value)));
      const hw = HW_THETA_MAX[j];
      if (!(Number.isFinite(lo) && Number.isFinite(hi))) throw new Error(`${j}: enter both ends of the range, or leave every field empty`);
      if (!(lo < hi)) throw new Error(`${j}: the ${RANGE_ENDS[j][0]} end (${lo}°) must be below the ${RANGE_ENDS[j][1]} end (${hi}°)`);
      if (lo < -hw || hi > hw) throw new Error(`${j}: the range must lie within the hardware's −${hw}…${hw}°`);
      if (!(Number.isFinite(v) && v > 0 && v <= HW_OMEGA_MAX)) throw new Error(`θ̄v ${j} must be > 0 and ≤ ${HW_OMEGA_MAX}°/s`);
      limits.range_deg[j] = [lo, hi];
      limits.theta_v_max_deg_s[j] = v;
    }
    body.limits = limits;
    return body;
  }
  main.append(h('h1', patient ? `Edit ${patient.code}` : 'New patient'),
    h('form.card.patient-form', {
      novalidate: true,
      onsubmit: async (ev) => {
        ev.preventDefault();
        problem.show(null);
        try {
          const body = collect();
          const saved = patient ? await patch(`/patients/${patient.id}`, body) : await post('/patients', body);
          toast(`Saved ${saved.code}`);
          navigate(`#/history/${saved.id}`);
        } catch (e) { problem.show(e); }
      },
    },
    h('label', { for: 'code' }, 'Code (pseudonymous)'), code,
    h('label', { for: 'notes' }, 'Notes'), notes,
    h('label', { for: 'side' }, 'Affected side'), side,
    h('h2', 'Safe range'),
    h('p.muted', 'Enforced during every session of this patient: the robot is vented the moment a joint leaves it. ',
      'Angles from neutral: negative towards flexion, radial deviation and pronation. ',
      lim ? 'Every change is kept in the range history.' : 'Leave it empty until it is measured: no session can be scheduled before.'),
    h('table.form-grid', h('thead', h('tr', h('th', 'Joint'), h('th', 'min'), h('th', 'max'), h('th', 'θ̄v max speed'))), h('tbody', rows)),
    problem,
    h('div.buttons', h('button.primary#save-patient', { type: 'submit' }, 'Save'),
      h('a.button.secondary', { href: patient ? `#/history/${patient.id}` : '#/patients' }, 'Cancel'),
      // The server keeps every patient with sessions on record and says so (409).
      patient ? h('button.danger-outline#delete-patient', { type: 'button', onclick: async () => {
        if (!confirm(`Delete ${patient.code}? This cannot be undone.`)) return;
        problem.show(null);
        try {
          await del(`/patients/${patient.id}`);
          toast(`Deleted ${patient.code}`);
          navigate('#/patients');
        } catch (e) { problem.show(e); }
      } }, 'Delete patient') : null)));
  code.focus();
}
