// What each role may do (docs/api.md, Roles). The views only offer what the role may do; the
// server enforces it anyway.
const RULES = {
  editPatients: ['admin', 'therapist'],
  schedule: ['admin', 'therapist', 'scheduler'],
  run: ['admin', 'therapist'], // start, stop, reset the device
  export: ['admin', 'therapist', 'researcher'],
  lab: ['admin', 'researcher'], // the controller lab (simulation only)
  manageUsers: ['admin'],
};

export function can(user, action) {
  return !!user && (RULES[action] || []).includes(user.role);
}
