// Users (admin): who may sign in, with which role; per user a role to change, a password to
// reset and Remove; a form to add one. The server checks the name and password rules, refuses a
// taken name, and refuses changing your own role, removing yourself or the last admin; its
// detail is shown as is. A changed or removed user is signed out by the server.
import { get, post, patch, del } from '../api.js';
import { h, problemBox, toast } from '../util.js';
import { can } from '../roles.js';
import { navigate } from '../app.js';

const ROLES = [
  ['therapist', 'runs sessions: patients, scheduling, start, stop, reset'],
  ['scheduler', 'schedules sessions; never starts motion'],
  ['researcher', 'reads history, exports samples, compares controllers'],
  ['admin', 'everything, including users and the audit log'],
];

export async function render(main, { app }) {
  if (!can(app.user, 'manageUsers')) {
    main.append(h('p.problem', 'Only an admin manages users.'));
    return;
  }
  const users = await get('/users');
  const problem = problemBox();
  const username = h('input#new-username', { required: true, maxLength: 64, autocomplete: 'off', pattern: '[A-Za-z0-9._-]+' });
  const password = h('input#new-password', { type: 'password', required: true, minLength: 8, autocomplete: 'new-password' });
  const role = h('select#new-role', ROLES.map(([r]) => h('option', { value: r }, r)));
  const roleNote = h('p.muted.desc');
  const describe = () => { roleNote.textContent = ROLES.find(([r]) => r === role.value)[1]; };
  role.addEventListener('change', describe);
  describe();
  const rowProblem = problemBox();
  rowProblem.id = 'users-problem';
  main.append(h('h1', 'Users'),
    h('table.list#users', h('thead', h('tr', h('th', 'User'), h('th', 'Role'), h('th', h('span.sr-only', 'Actions')))),
      h('tbody', users.map((u) => userRow(u, app.user, rowProblem)))),
    rowProblem,
    h('h2', 'New user'),
    h('form.card.user-form', {
      novalidate: true,
      onsubmit: async (ev) => {
        ev.preventDefault();
        problem.show(null);
        try {
          const name = username.value.trim();
          if (!/^[A-Za-z0-9._-]{1,64}$/.test(name)) throw new Error("username must be 1-64 letters, digits, '.', '_' or '-'");
          if ([...password.value].length < 8) throw new Error('password must have at least 8 characters');
          const u = await post('/users', { username: name, password: password.value, role: role.value });
          toast(`Added ${u.username} (${u.role})`);
          navigate('#/users');
        } catch (e) { problem.show(e); }
      },
    },
    h('label', { for: 'new-username' }, 'Name'), username,
    h('label', { for: 'new-password' }, 'Password (8 characters or more)'), password,
    h('label', { for: 'new-role' }, 'Role'), role, roleNote,
    problem,
    h('div.buttons', h('button.primary#add-user', { type: 'submit' }, 'Add user'))));
}

// One user: the role (a select; yours is shown, another admin can change it), Reset password
// and Remove (not for yourself).
function userRow(u, me, problem) {
  const self = u.id === me.id;
  const act = async (what, done) => {
    problem.show(null);
    try {
      await what();
      toast(done);
      navigate('#/users');
      return true;
    } catch (e) { problem.show(e); return false; }
  };
  const role = self ? h(`span.role.role-${u.role}`, { title: 'another admin can change your role' }, u.role) : h('select.user-role', {
    'aria-label': `Role of ${u.username}`,
    onchange: () => {
      if (!confirm(`Make ${u.username} ${role.value}? They will be signed out.`)) { role.value = u.role; return; }
      act(() => patch(`/users/${u.id}`, { role: role.value }), `${u.username} is now ${role.value}`)
        .then((ok) => { if (!ok) role.value = u.role; });
    },
  }, ROLES.map(([r]) => h('option', { value: r, selected: r === u.role }, r)));
  const reset = h('button.secondary.reset-password', { type: 'button', onclick: () => {
    const pw = h('input.new-password', { type: 'password', minLength: 8, autocomplete: 'new-password',
      'aria-label': `New password for ${u.username}`, placeholder: 'new password' });
    // Your own password only with your current one (the server asks for it).
    const current = self ? h('input.current-password', { type: 'password', autocomplete: 'current-password',
      'aria-label': 'Your current password', placeholder: 'current password' }) : null;
    const save = h('button.primary.save-password', { type: 'button', onclick: () => {
      if ([...pw.value].length < 8) { problem.show(new Error('password must have at least 8 characters')); return; }
      const body = self ? { password: pw.value, current_password: current.value } : { password: pw.value };
      act(() => patch(`/users/${u.id}`, body), self ? 'New password set; sign in again' : `New password for ${u.username}; they sign in again`);
    } }, 'Save');
    reset.replaceWith(...[current, pw, save].filter(Boolean));
    pw.focus();
  } }, 'Reset password');
  const remove = self ? null : h('button.danger-outline.remove-user', { type: 'button', onclick: () => {
    if (!confirm(`Remove ${u.username}? They can no longer sign in; their history stays.`)) return;
    act(() => del(`/users/${u.id}`), `Removed ${u.username}`);
  } }, 'Remove');
  return h('tr', { dataset: { user: u.username } },
    h('td', u.username, self ? h('span.muted', ' (you)') : null),
    h('td', role),
    h('td.actions', h('div', reset, remove)));
}
