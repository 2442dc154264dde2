// Today: the day's sessions in time order, with what the role may do to each.
import { get, post, patch, del } from '../api.js';
import { h, fmtTime, statusBadge, toast, trajName } from '../util.js';
import { can } from '../roles.js';
import { navigate } from '../app.js';

export async function patientCodes() {
  const r = await get('/patients?limit=500');
  return new Map(r.items.map((p) => [p.id, p]));
}

export async function render(main, { app }) {
  const start = new Date();
  start.setHours(0, 0, 0, 0);
  const end = new Date(start);
  end.setDate(end.getDate() + 1);
  const q = new URLSearchParams({ from: start.toISOString(), to: end.toISOString(), limit: '500' });
  const [sessions, patients] = await Promise.all([get(`/sessions?${q}`), patientCodes()]);
  const items = sessions.items.slice().sort((a, b) => a.scheduled_for.localeCompare(b.scheduled_for));
  main.append(h('div.view-head',
    h('h1', 'Today', h('span.muted', ` ${start.toLocaleDateString([], { weekday: 'long', day: 'numeric', month: 'long' })}`)),
    can(app.user, 'schedule') ? h('a.button.primary', { href: '#/setup' }, 'New session') : null));
  if (!items.length) {
    main.append(h('p.empty', 'No sessions today.'));
    return;
  }
  const rows = items.map((s) => {
    const p = patients.get(s.patient_id);
    const actions = [];
    if (s.status === 'scheduled' && can(app.user, 'run')) {
      actions.push(h('button.primary.start', {
        type: 'button',
        dataset: { session: s.id },
        onclick: async (ev) => {
          ev.currentTarget.disabled = true;
          try {
            await post(`/sessions/${s.id}/start`);
            navigate(`#/live/${s.id}`);
          } catch (e) {
            toast(`Session ${s.id} not started: ${e.message}`, 'error');
            ev.target.disabled = false;
          }
        },
      }, 'Start'));
    }
    if (s.status === 'scheduled' && can(app.user, 'schedule')) {
      actions.push(h('button.secondary.reschedule', { type: 'button', onclick: (ev) => reschedule(ev.currentTarget, s) }, 'Reschedule'));
      actions.push(h('button.secondary', {
        type: 'button',
        onclick: async () => {
          if (!confirm(`Cancel session ${s.id}?`)) return;
          try { await del(`/sessions/${s.id}`); navigate('#/today'); } catch (e) { toast(e.message, 'error'); }
        },
      }, 'Cancel'));
    }
    if (s.status === 'running') actions.push(h('a.button.primary', { href: `#/live/${s.id}` }, 'Watch live'));
    if (['completed', 'stopped', 'faulted', 'interrupted'].includes(s.status)) {
      actions.push(h('a.button.secondary', { href: `#/report/${s.id}` }, 'Report'));
    }
    return h('tr', { dataset: { session: s.id } },
      h('td.time', fmtTime(s.scheduled_for)),
      h('td', p ? h('a', { href: `#/history/${p.id}` }, p.code) : `#${s.patient_id}`),
      h('td', trajName(s.trajectory)),
      h('td', s.controller),
      h('td', `${s.duration_s} s`),
      h('td', statusBadge(s.status, s.reason)),
      h('td.actions', h('div', actions)));
  });
  main.append(h('table.list',
    h('thead', h('tr', ['Time', 'Patient', 'Trajectory', 'Controller', 'Duration', 'Status', ''].map((c) => h('th', c)))),
    h('tbody', rows)));
}

// A local date-time input in place of the button; Save sends it, the server's refusal is shown.
function reschedule(btn, s) {
  const pad = (n) => String(n).padStart(2, '0');
  const d = new Date(s.scheduled_for);
  const when = h('input.when', { type: 'datetime-local', 'aria-label': `New time for session ${s.id}`,
    value: `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())}T${pad(d.getHours())}:${pad(d.getMinutes())}` });
  const save = h('button.primary.save-time', { type: 'button', onclick: async () => {
    if (!when.value) { toast('Pick a time first.', 'error'); return; }
    try {
      await patch(`/sessions/${s.id}`, { scheduled_for: new Date(when.value).toISOString() });
      toast(`Session ${s.id} moved to ${new Date(when.value).toLocaleString()}`);
      navigate('#/today');
    } catch (e) { toast(e.message, 'error'); }
  } }, 'Save');
  btn.replaceWith(when, save);
  when.focus();
}
