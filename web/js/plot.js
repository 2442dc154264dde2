// uPlot helpers: one look for every plot, sized to its container.
import uPlot from '../vendor/uPlot.esm.js';

// uPlot's style sheet comes with it, before app.css (whose rules refine it): the views without
// plots load neither.
await new Promise((resolve) => {
  const link = document.createElement('link');
  link.rel = 'stylesheet';
  link.href = '/vendor/uPlot.min.css';
  link.onload = resolve;
  link.onerror = resolve;
  document.head.insertBefore(link, document.querySelector('link[href="/css/app.css"]'));
});

export const COLORS = { FE: '#0b61d8', AA: '#c2410c', PS: '#15803d', ref: '#111827', band: 'rgba(220,38,38,0.10)', bound: '#dc2626' };

// A plot in `el`. series: [{label, stroke, dash, width, fill}], first is x.
// minSpan: the y range is at least this wide (a flat joint is not drawn as noise filling the plot).
// compact: no legend and no x-axis label (the view gives the key once), for small plots.
export function plot(el, { title, xLabel = 's', yLabel = '', series, bands, height = 220, time = false, points = false, data, minSpan = 0, compact = false }) {
  const width = Math.max(240, el.clientWidth || 400);
  const opts = {
    title,
    width,
    height,
    scales: {
      // A time axis over one date (or one day) spans a day either side. uPlot widens a single
      // date by 86400 / ms, 1000 days for timestamps in seconds: the data's own extent decides.
      x: time ? { time, range: (u, lo, hi) => {
        const xs = u.data[0];
        const [a, b] = xs.length ? [xs[0], xs[xs.length - 1]] : [lo, hi];
        return b - a < 86400 ? [a - 86400, b + 86400] : [lo, hi];
      } } : { time },
      y: {
        range: (u, lo, hi) => {
          if (lo === null || hi === null || !Number.isFinite(lo) || !Number.isFinite(hi)) return [-1, 1];
          const pad = Math.max((hi - lo) * 0.05, 1e-9);
          let [a, b] = [lo - pad, hi + pad];
          if (b - a < minSpan) { const m = (a + b) / 2; a = m - minSpan / 2; b = m + minSpan / 2; }
          return [a, b];
        },
      },
    },
    legend: { show: !compact, live: false },
    cursor: { drag: { x: true, y: false } },
    axes: [
      compact ? { stroke: '#374151', grid: { stroke: '#e5e7eb' }, font: '14px system-ui', size: 30 }
        : { label: xLabel, stroke: '#374151', grid: { stroke: '#e5e7eb' }, font: '14px system-ui', labelFont: '14px system-ui' },
      { label: yLabel, stroke: '#374151', grid: { stroke: '#e5e7eb' }, font: '14px system-ui', labelFont: '14px system-ui', size: 60 },
    ],
    series: [{ label: xLabel }, ...series.map((s) => ({
      label: s.label,
      stroke: s.stroke,
      width: s.width ?? 2,
      dash: s.dash,
      fill: s.fill,
      points: { show: points },
      spanGaps: false,
    }))],
    bands,
  };
  const u = new uPlot(opts, data || [[], ...series.map(() => [])], el);
  // A screen reader gets the plot as words: what it shows and its key numbers, kept up to date
  // (at most once a second for a live plot).
  el.setAttribute('role', 'figure');
  el.setAttribute('aria-label', title);
  const summary = document.createElement('p');
  summary.className = 'sr-only plot-summary';
  el.append(summary);
  const say = () => { summary.textContent = describe(title, xLabel, yLabel, time, series, u.data); };
  let said = 0;
  let later = 0;
  const setData = u.setData.bind(u);
  u.setData = (d, resetScales) => {
    setData(d, resetScales);
    const wait = said + 1000 - Date.now();
    if (wait <= 0) { said = Date.now(); say(); } else if (!later) later = setTimeout(() => { later = 0; said = Date.now(); say(); }, wait);
  };
  say();
  const ro = new ResizeObserver(() => {
    const w = Math.max(240, el.clientWidth);
    // The height as it is now (a view may have fitted it to the screen).
    if (Math.abs(w - u.width) > 2) u.setSize({ width: w, height: u.height });
  });
  ro.observe(el);
  u.dispose = () => { ro.disconnect(); clearTimeout(later); u.destroy(); };
  return u;
}

// A flat line at v (a gap throughout for a null v).
export const constant = (x, v) => { if (v == null) return new Array(x.length).fill(null); const a = new Float64Array(x.length); a.fill(v); return a; };

// "FE: θ and θd over 20 s: θ from −18.2 to 3.1 deg; θd from −20.0 to 20.0 deg." A constant
// series (a bound) is its value; one with no value is left out.
export function describe(title, xLabel, yLabel, time, series, data) {
  const x = data?.[0] || [];
  const xs = [...x].filter(Number.isFinite);
  if (!xs.length) return `${title}: no data yet.`;
  const unit = yLabel === '°' ? ' deg' : yLabel ? ` ${yLabel}` : '';
  const fmt = (v, span) => v.toFixed(span >= 10 ? 1 : span >= 1 ? 2 : 3).replace('-', '−');
  const over = time
    ? `from ${new Date(xs[0] * 1000).toLocaleDateString()} to ${new Date(xs[xs.length - 1] * 1000).toLocaleDateString()}`
    : xLabel === 's' ? `over ${fmt(xs[xs.length - 1] - xs[0], 10)} s` : `over ${xLabel} ${xs[0]} to ${xs[xs.length - 1]}`;
  const parts = [];
  series.forEach((s, i) => {
    let lo = Infinity;
    let hi = -Infinity;
    for (const v of data[i + 1] || []) if (v !== null && Number.isFinite(v)) { if (v < lo) lo = v; if (v > hi) hi = v; }
    if (lo > hi) return;
    const span = hi - lo;
    parts.push(span === 0 ? `${s.label} ${fmt(lo, Math.abs(lo))}${unit}` : `${s.label} from ${fmt(lo, span)} to ${fmt(hi, span)}${unit}`);
  });
  return `${title} ${over}: ${parts.length ? parts.join('; ') : 'no values'}.`;
}
