// The calendar (docs/dashboard.md): a day or a week of sessions, with navigation, a patient
// filter, and the sessions that were due and never ran (overdue today, missed before). Each
// session offers what the role may do to it. `#/today?view=week&date=2026-12-22&patient=3`.
import { get, post, patch, del, lengthText } from '../api.js';
import { h, fmtTime, statusBadge, toast, trajName } from '../util.js';
import { can } from '../roles.js';
import { navigate } from '../app.js';

export async function patientCodes() {
  const r = await get('/patients?limit=500');
  return new Map(r.items.map((p) => [p.id, p]));
}

const pad = (n) => String(n).padStart(2, '0');
const isoDate = (d) => `${d.getFullYear()}-${pad(d.getMonth() + 1)}-${pad(d.getDate())}`;
const localInput = (d) => `${isoDate(d)}T${pad(d.getHours())}:${pad(d.getMinutes())}`;
const dayName = (d, long = true) => d.toLocaleDateString([], long
  ? { weekday: 'long', day: 'numeric', month: 'long' } : { weekday: 'short', day: 'numeric', month: 'short' });

// Midnight (local) of a YYYY-MM-DD, or of today.
function dayStart(s) {
  const m = /^(\d{4})-(\d{2})-(\d{2})$/.exec(s || '');
  const d = m ? new Date(Number(m[1]), Number(m[2]) - 1, Number(m[3])) : new Date();
  d.setHours(0, 0, 0, 0);
  return d;
}
const addDays = (d, n) => { const x = new Date(d); x.setDate(x.getDate() + n); return x; };

// What a session runs, in words: its exercises' titles, or its trajectory's name.
export const sessionWhat = (s) => (s.exercises?.length ? s.exercises.map((e) => e.title).join(', ') : trajName(s.trajectory));

// Due and not run: overdue if today, missed if on an earlier day.
function lateness(s, now) {
  if (s.status !== 'scheduled' || new Date(s.scheduled_for) >= now) return null;
  return new Date(s.scheduled_for) < dayStart() ? 'missed' : 'overdue';
}

export async function render(main, { app, query }) {
  const view = query.get('view') === 'week' ? 'week' : 'day';
  let start = dayStart(query.get('date'));
  if (view === 'week') start = addDays(start, -((start.getDay() + 6) % 7)); // Monday
  const days = view === 'week' ? 7 : 1;
  const end = addDays(start, days);
  const patientFilter = query.get('patient') || '';
  const now = new Date();
  const q = new URLSearchParams({ from: start.toISOString(), to: end.toISOString(), limit: '500' });
  // Due before today and never run, in the same filter.
  const lateQ = new URLSearchParams({ status: 'scheduled', to: dayStart().toISOString(), limit: '100' });
  if (patientFilter) { q.set('patient_id', patientFilter); lateQ.set('patient_id', patientFilter); }
  const [sessions, late, patients] = await Promise.all([get(`/sessions?${q}`), get(`/sessions?${lateQ}`), patientCodes()]);
  const items = sessions.items.slice().sort((a, b) => a.scheduled_for.localeCompare(b.scheduled_for));

  const go = (changes) => {
    const p = new URLSearchParams({ view, date: isoDate(start), ...(patientFilter ? { patient: patientFilter } : {}), ...changes });
    for (const [k, v] of [...p]) if (v === '') p.delete(k);
    navigate(`#/today?${p}`);
  };
  const title = view === 'week'
    ? `Week of ${dayName(start, false)} – ${dayName(addDays(end, -1), false)}`
    : (isoDate(start) === isoDate(now) ? 'Today' : dayName(start));
  const patientSel = h('select#calendar-patient', h('option', { value: '' }, 'All patients'),
    [...patients.values()].map((p) => h('option', { value: p.id, selected: String(p.id) === patientFilter }, p.code)));
  patientSel.addEventListener('change', () => go({ patient: patientSel.value }));
  const viewBtn = (v, label) => h(`button.secondary#view-${v}`, { type: 'button', 'aria-pressed': String(view === v), onclick: () => go({ view: v }) }, label);
  main.append(h('div.view-head',
    h('h1', title, view === 'day' && title === 'Today' ? h('span.muted', ` ${dayName(start)}`) : null),
    can(app.user, 'schedule') ? h('a.button.primary', { href: '#/setup' }, 'New session') : null),
  h('div.calendar-bar',
    h('div.nav-days',
      h('button.secondary#prev', { type: 'button', 'aria-label': view === 'week' ? 'Previous week' : 'Previous day', onclick: () => go({ date: isoDate(addDays(start, -days)) }) }, '‹ Previous'),
      h('button.secondary#today', { type: 'button', onclick: () => go({ date: '' }) }, 'Today'),
      h('button.secondary#next', { type: 'button', 'aria-label': view === 'week' ? 'Next week' : 'Next day', onclick: () => go({ date: isoDate(addDays(start, days)) }) }, 'Next ›')),
    h('div.views', { role: 'group', 'aria-label': 'Calendar view' }, viewBtn('day', 'Day'), viewBtn('week', 'Week')),
    h('label.inline', { for: 'calendar-patient' }, 'Patient ', patientSel)));

  const lateItems = late.items.filter((s) => new Date(s.scheduled_for) < now);
  if (lateItems.length && start <= now && now < end) {
    main.append(h('section.late', { 'aria-label': 'Missed sessions' },
      h('h2', `Missed: ${lateItems.length} session${lateItems.length === 1 ? '' : 's'} due on an earlier day never ran`),
      h('p.muted', 'Reschedule each one or cancel it.'),
      sessionTable(lateItems, patients, app, now, true)));
  }
  if (view === 'day') {
    main.append(items.length ? sessionTable(items, patients, app, now, false)
      : h('p.empty', `No sessions ${title === 'Today' ? 'today' : 'this day'}${patientFilter ? ' for this patient' : ''}.`));
    return;
  }
  main.append(h('div.week', Array.from({ length: 7 }, (_, i) => {
    const d = addDays(start, i);
    const mine = items.filter((s) => isoDate(new Date(s.scheduled_for)) === isoDate(d));
    return h('section.day', { dataset: { date: isoDate(d) }, class: isoDate(d) === isoDate(now) ? 'day today' : 'day' },
      h('h2', h('a', { href: `#/today?date=${isoDate(d)}${patientFilter ? `&patient=${patientFilter}` : ''}` }, dayName(d, false))),
      mine.length ? h('ul', mine.map((s) => {
        const p = patients.get(s.patient_id);
        const l = lateness(s, now);
        return h('li', { dataset: { session: s.id } },
          h('span.time', fmtTime(s.scheduled_for)), ' ', h('strong', p?.code || `#${s.patient_id}`), ' ',
          h('span', sessionWhat(s)), ' ', l ? h(`span.badge.late-${l}`, l) : statusBadge(s.status, s.reason));
      })) : h('p.muted', 'No sessions'));
  })));
}

// Sessions as a table with their actions; `dated`: show the date with the time.
function sessionTable(items, patients, app, now, dated) {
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
      actions.push(h('button.secondary.cancel-session', {
        type: 'button',
        onclick: async () => {
          if (!confirm(`Cancel session ${s.id} of ${p?.code || `patient ${s.patient_id}`}? It will not run.`)) return;
          try { await del(`/sessions/${s.id}`); navigate(location.hash); } catch (e) { toast(e.message, 'error'); }
        },
      }, 'Cancel session'));
    }
    if (s.status === 'running') actions.push(h('a.button.primary', { href: `#/live/${s.id}` }, 'Watch live'));
    if (['completed', 'stopped', 'faulted', 'interrupted'].includes(s.status)) {
      actions.push(h('a.button.secondary', { href: `#/report/${s.id}` }, 'Report'));
    }
    const l = lateness(s, now);
    return h('tr', { dataset: { session: s.id } },
      h('td.time', dated ? `${new Date(s.scheduled_for).toLocaleDateString()} ${fmtTime(s.scheduled_for)}` : fmtTime(s.scheduled_for)),
      h('td', p ? h('a', { href: `#/history/${p.id}` }, p.code) : `#${s.patient_id}`),
      h('td', sessionWhat(s)),
      h('td', lengthText(s.duration_s)),
      h('td', l ? h(`span.badge.late-${l}`, { title: `due at ${fmtTime(s.scheduled_for)}, not started` }, l) : statusBadge(s.status, s.reason)),
      h('td.actions', h('div', actions)));
  });
  return h('table.list',
    h('thead', h('tr', ['Time', 'Patient', 'Exercise', 'Length', 'Status', 'Actions'].map((c) => h('th', { scope: 'col' }, c)))),
    h('tbody', rows));
}

// A local date-time input in place of the button; Save sends it (the server refuses a time in
// the past), Keep time puts the button back.
function reschedule(btn, s) {
  const d = new Date(s.scheduled_for);
  const when = h('input.when', { type: 'datetime-local', 'aria-label': `New time for session ${s.id}`,
    min: localInput(new Date()), value: localInput(d < new Date() ? new Date() : d) });
  const save = h('button.primary.save-time', { type: 'button', onclick: async () => {
    if (!when.value) { toast('Pick a time first.', 'error'); return; }
    const to = new Date(when.value);
    try {
      await patch(`/sessions/${s.id}`, { scheduled_for: to.toISOString() });
      toast(`Session ${s.id} moved to ${dayName(to, false)} ${fmtTime(to.toISOString())}`);
      const p = new URLSearchParams(location.hash.split('?')[1] || '');
      p.set('date', isoDate(to));
      navigate(`#/today?${p}`);
    } catch (e) { toast(e.message, 'error'); }
  } }, 'Save');
  const keep = h('button.secondary.keep-time', { type: 'button', onclick: () => { when.remove(); save.remove(); keep.replaceWith(btn); } }, 'Keep time');
  btn.replaceWith(when, save, keep);
  when.focus();
}
