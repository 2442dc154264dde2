// uPlot helpers: one look for every plot, sized to its container.
import uPlot from '../vendor/uPlot.esm.js';

export const COLORS = { FE: '#0b61d8', AA: '#c2410c', PS: '#15803d', ref: '#111827', band: 'rgba(220,38,38,0.10)', bound: '#dc2626' };

// A plot in `el`. series: [{label, stroke, dash, width, fill}], first is x.
// minSpan: the y range is at least this wide (a flat joint is not drawn as noise filling the plot).
export function plot(el, { title, xLabel = 's', yLabel = '', series, bands, height = 220, time = false, points = false, data, minSpan = 0 }) {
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
    legend: { live: false },
    cursor: { drag: { x: true, y: false } },
    axes: [
      { label: xLabel, stroke: '#374151', grid: { stroke: '#e5e7eb' }, font: '14px system-ui', labelFont: '14px system-ui' },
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
  const ro = new ResizeObserver(() => {
    const w = Math.max(240, el.clientWidth);
    if (Math.abs(w - u.width) > 2) u.setSize({ width: w, height });
  });
  ro.observe(el);
  u.dispose = () => { ro.disconnect(); u.destroy(); };
  return u;
}

// A flat line at v (a gap throughout for a null v).
export const constant = (x, v) => { if (v == null) return new Array(x.length).fill(null); const a = new Float64Array(x.length); a.fill(v); return a; };
