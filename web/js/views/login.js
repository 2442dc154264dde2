import { post } from '../api.js';
import { h, problemBox } from '../util.js';
import { signedIn, navigate } from '../app.js';

export async function render(main, { app }) {
  const problem = problemBox();
  // Why the last session ended, once (an idle logout).
  const note = app.loginNote ? h('p.note#login-note', { role: 'status' }, app.loginNote) : null;
  app.loginNote = null;
  const user = h('input#username', { name: 'username', autocomplete: 'username', required: true, autofocus: true });
  const pass = h('input#password', { name: 'password', type: 'password', autocomplete: 'current-password', required: true });
  const form = h('form.card.login', {
    onsubmit: async (ev) => {
      ev.preventDefault();
      problem.show(null);
      try {
        const r = await post('/auth/login', { username: user.value.trim(), password: pass.value });
        await signedIn(r.user);
        navigate('#/today');
      } catch (e) {
        // A wrong name or password is a bare 401; a rate limit (429) explains itself.
        problem.show(e.status === 401 ? new Error('Wrong user name or password.') : e);
        pass.select();
      }
    },
  },
  h('h1', 'Carpal'),
  h('p.muted', 'Wrist rehabilitation sessions'),
  note,
  h('label', { for: 'username' }, 'User name'), user,
  h('label', { for: 'password' }, 'Password'), pass,
  problem,
  h('button.primary', { type: 'submit' }, 'Sign in'));
  main.append(form);
  user.focus();
}
