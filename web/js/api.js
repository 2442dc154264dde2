// Every request goes through here: same-origin, authenticated by the HttpOnly session cookie
// (no token is ever stored by the page). Errors become ApiError with the server's problem detail.

export class ApiError extends Error {
  constructor(status, problem) {
    super(problem?.detail || problem?.title || `HTTP ${status}`);
    this.status = status;
    this.problem = problem;
  }
}

let onUnauthenticated = () => {};
export function setUnauthenticatedHandler(f) { onUnauthenticated = f; }

export async function api(method, path, body) {
  const init = { method, credentials: 'same-origin', headers: { accept: 'application/json' } };
  if (body !== undefined) {
    init.headers['content-type'] = 'application/json';
    init.body = JSON.stringify(body);
  }
  const res = await fetch(`/api/v1${path}`, init);
  if (res.status === 204) return null;
  const type = res.headers.get('content-type') || '';
  const data = type.includes('json') ? await res.json().catch(() => null) : await res.text();
  if (!res.ok) {
    if (res.status === 401 && path !== '/auth/login') onUnauthenticated();
    throw new ApiError(res.status, typeof data === 'object' ? data : null);
  }
  return data;
}

export const get = (p) => api('GET', p);
export const post = (p, b) => api('POST', p, b === undefined ? {} : b);
export const patch = (p, b) => api('PATCH', p, b);
export const del = (p) => api('DELETE', p);

export const JOINTS = ['FE', 'AA', 'PS'];
export const JOINT_NAMES = { FE: 'flexion/extension', AA: 'abduction/adduction', PS: 'pronation/supination' };
// The hardware's range (docs/api.md, Patients): θ̄ per joint and θ̄v.
export const HW_THETA_MAX = { FE: 60, AA: 40, PS: 80 };
export const HW_OMEGA_MAX = 200;
// The ends of each joint's range, in anatomical terms (min, max).
export const RANGE_ENDS = { FE: ['flexion', 'extension'], AA: ['radial', 'ulnar'], PS: ['pronation', 'supination'] };

// A patient's safe range of joint j as text ("−20…2° · 60°/s"), or null without a range.
export function rangeText(limits, j) {
  if (!limits) return null;
  const [lo, hi] = limits.range_deg[j];
  // An accepted suggestion holds the measurement's decimals: a tenth of a degree is shown.
  const d = (x) => +x.toFixed(1);
  return `${d(lo)}…${d(hi)}° · ${d(limits.theta_v_max_deg_s[j])}°/s`;
}

// A length in minutes and seconds ("4 min 20 s").
export function lengthText(s) {
  s = Math.round(s);
  const m = Math.floor(s / 60);
  return m ? `${m} min${s % 60 ? ` ${s % 60} s` : ''}` : `${s} s`;
}
