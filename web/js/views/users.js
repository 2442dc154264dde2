// Users (admin): who may sign in, with which role; a form to add one. The server checks the name
// and password rules and refuses a taken name; its detail is shown as is.
import { get, post } from '../api.js';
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
  main.append(h('h1', 'Users'),
    h('table.list#users', h('thead', h('tr', h('th', 'User'), h('th', 'Role'))),
      h('tbody', users.map((u) => h('tr', { dataset: { user: u.username } },
        h('td', u.username), h('td', h(`span.role.role-${u.role}`, u.role)))))),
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
