// The clinic's robots (issue 15, docs/operations.md): every robot on this database, its state,
// patient and record, and its node, read twice a second from GET /robots (a node writes a
// change of its robot's state within 0.2 s, so a change shows within a second). The E-STOP of
// another robot is sent to this node, which relays it to the robot's node
// (POST /robots/{name}/estop); this node's own robot stops with the big E-STOP as everywhere.
// The live view of another robot is on its own node: the row links there.
import { get, post } from '../api.js';
import { h, toast } from '../util.js';

const STATE_WORDS = {
  idle: 'Idle',
  running: 'Running',
  estop: 'E-stop latched',
  faulted: 'Fault latched',
  stopped: 'Control stopped',
  offline: 'Offline (no heartbeat)',
};

export async function render(main) {
  main.append(
    h('h1', 'Robots'),
    h('p.hint', 'Every robot of this clinic and the computer (node) that drives it. A robot\'s live view opens on its own node.'),
  );
  const status = h('p.hint', { 'aria-live': 'polite' });
  const table = h('table.list.robots');
  main.append(table, status);
  const patients = new Map();

  async function estop(name) {
    try {
      const r = await post(`/robots/${encodeURIComponent(name)}/estop`);
      toast(`${name}: e-stop taken (${r.device.state})`, 'ok');
    } catch (e) {
      toast(`${name}: ${e.message}`, 'error');
    }
    refresh();
  }

  async function patientCode(id) {
    if (id == null) return '';
    if (!patients.has(id)) {
      try { patients.set(id, (await get(`/patients/${id}`)).code); } catch { patients.set(id, `#${id}`); }
    }
    return patients.get(id);
  }

  async function refresh() {
    let robots;
    try {
      robots = await get('/robots');
    } catch (e) {
      status.textContent = `Cannot read the robots: ${e.message}`;
      return;
    }
    const rows = [];
    for (const r of robots) {
      const code = await patientCode(r.patient_id);
      const record = r.session_id == null ? '—'
        : h('a', { href: r.this_node ? `#/live` : `${r.node_url}/#/live` }, `#${r.session_id}`);
      rows.push(h(`tr.robot-${r.state}`, { 'data-robot': r.name },
        h('th', { scope: 'row' }, r.name, r.this_node ? h('small', ' (this node)') : ''),
        h('td', h(`span.badge.status-${r.state === 'offline' ? 'interrupted' : r.state}`, STATE_WORDS[r.state] || r.state)),
        h('td', code || '—'),
        h('td', record),
        h('td', r.this_node ? 'here' : h('a', { href: `${r.node_url}/` }, r.node_url)),
        h('td', `${r.heartbeat_age_s.toFixed(1)} s ago`),
        h('td', r.this_node ? h('small', 'use the red E-STOP')
          : h('button.estop-other', { type: 'button', onclick: () => estop(r.name), 'aria-label': `E-stop ${r.name}` }, `E-stop ${r.name}`)),
      ));
    }
    table.replaceChildren(
      h('caption', `${robots.length} robot${robots.length === 1 ? '' : 's'}`),
      h('thead', h('tr', ...['Robot', 'State', 'Patient', 'Record', 'Node', 'Heartbeat', ''].map((t) => h('th', { scope: 'col' }, t)))),
      h('tbody', ...rows),
    );
    status.textContent = `Updated ${new Date().toLocaleTimeString()}`;
  }

  await refresh();
  const timer = setInterval(refresh, 500);
  return () => clearInterval(timer);
}
