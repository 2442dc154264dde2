// Streams GET /sessions/{id}/samples.csv (every sample at full rate, possibly hundreds of MB)
// and decimates it while reading, min/max per column of the plot, so the page draws the whole
// session with bounded memory and never blocks its main thread (the E-STOP stays live).

const JOINTS = ['FE', 'AA', 'PS'];
const FIELDS = ['theta_d_deg', 'theta_deg', 'e1_deg', 'u_bar'];

onmessage = async (ev) => {
  const { url, total, columns } = ev.data;
  try {
    const res = await fetch(url, { credentials: 'same-origin' });
    if (!res.ok) {
      let detail = `HTTP ${res.status}`;
      try { detail = (await res.json()).detail || detail; } catch { /* not a problem document */ }
      postMessage({ type: 'error', status: res.status, detail });
      return;
    }
    const per = Math.max(1, Math.ceil(total / columns));
    const names = ['t_s', ...FIELDS.flatMap((f) => JOINTS.map((j) => `${f}_${j}`))];
    const n = names.length;
    let idx = null;
    const out = names.map(() => []);
    const lo = new Float64Array(n); const hi = new Float64Array(n);
    const loAt = new Int32Array(n); const hiAt = new Int32Array(n);
    let inBucket = 0; let firstT = 0; let lastT = 0; let rows = 0;
    const flush = () => {
      if (!inBucket) return;
      out[0].push(firstT, lastT);
      for (let c = 1; c < n; c++) {
        const up = loAt[c] <= hiAt[c];
        out[c].push(up ? lo[c] : hi[c], up ? hi[c] : lo[c]);
      }
      inBucket = 0;
    };
    const line = (s) => {
      if (!s || s[0] === '#') return; // the file's first line is a comment
      const f = s.split(',');
      if (!idx) {
        idx = names.map((nm) => f.indexOf(nm));
        if (idx.some((i) => i < 0)) throw new Error('samples.csv lacks a column');
        return;
      }
      rows++;
      if (inBucket === 0) {
        firstT = +f[idx[0]];
        lo.fill(Infinity); hi.fill(-Infinity);
      }
      lastT = +f[idx[0]];
      for (let c = 1; c < n; c++) {
        const v = +f[idx[c]];
        if (v < lo[c]) { lo[c] = v; loAt[c] = inBucket; }
        if (v > hi[c]) { hi[c] = v; hiAt[c] = inBucket; }
      }
      if (++inBucket === per) flush();
    };
    const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
    let rest = '';
    let lastProgress = 0;
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      const chunk = rest + value;
      let start = 0;
      for (let i = chunk.indexOf('\n'); i >= 0; i = chunk.indexOf('\n', start)) {
        line(chunk.slice(start, i));
        start = i + 1;
      }
      rest = chunk.slice(start);
      if (rows - lastProgress > 50000) { lastProgress = rows; postMessage({ type: 'progress', rows }); }
    }
    line(rest);
    flush();
    const cols = out.map((a) => Float64Array.from(a));
    postMessage({ type: 'done', rows, cols }, cols.map((a) => a.buffer));
  } catch (e) {
    postMessage({ type: 'error', detail: e.message });
  }
};
