// Shared helpers of the web views: formatting (units and the cut/fill sign are always labelled),
// DOM and SVG construction, the design's station/offset of a plan point.

export const TEETH = ['left', 'centre', 'right'];

/**
 * Δ = z_tooth − z_design as the views show it: signed centimetres, one decimal (whole
 * centimetres from 100 cm on, where a millimetre means nothing and the digits must fit).
 */
export function signedCm(m) {
  const v = Math.round(m * 1000) / 10; // one decimal of a centimetre
  if (v === 0) return '0.0';
  const text = Math.abs(v) >= 100 ? Math.abs(Math.round(m * 100)).toFixed(0) : Math.abs(v).toFixed(1);
  return (v > 0 ? '+' : '−') + text;
}

/** Centimetres, one decimal, unsigned. */
export function cm(m) {
  return (Math.round(Math.abs(m) * 1000) / 10).toFixed(1);
}

/** Label text and icon of a cut/fill band (colour is never the only signal). */
export const BAND = {
  CUT: { text: 'CUT', icon: '▲', hint: 'above grade: dig more' },
  FILL: { text: 'FILL', icon: '▼', hint: 'below grade: over-dug' },
  ON_GRADE: { text: 'ON GRADE', icon: '●', hint: 'within tolerance' },
};

/** Alarm level text and icon. */
export const LEVEL = {
  clear: { text: 'CLEAR', icon: '✓' },
  caution: { text: 'CAUTION', icon: '⚠' },
  stop: { text: 'STOP', icon: '✖' },
};

/** A Fix with teeth (status ok or degraded). */
export function guided(fix) {
  return !!fix && fix.status !== 'no_fix' && !!fix.teeth;
}

export function cutFillOf(fix, tooth) {
  return (fix && fix.cut_fill || []).find((c) => c.tooth === tooth) || null;
}

/** An HTML element: el('div', {class: 'x', 'data-y': 1}, child, 'text', …). */
export function el(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith('on') && typeof v === 'function') e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? '' : String(v));
  }
  for (const c of children.flat()) if (c !== null && c !== undefined) e.append(c);
  return e;
}

const SVG_NS = 'http://www.w3.org/2000/svg';

/** An SVG element with attributes; text content via `text`. */
export function svg(tag, attrs = {}, text) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null) continue;
    e.setAttribute(k, String(v));
  }
  if (text !== undefined) e.textContent = text;
  return e;
}

export function points(list) {
  return list.map(([x, y]) => `${x.toFixed(1)},${y.toFixed(1)}`).join(' ');
}

/** A linear map from [d0, d1] to [r0, r1]. */
export function scale(d0, d1, r0, r1) {
  const k = (r1 - r0) / ((d1 - d0) || 1);
  return (v) => r0 + (v - d0) * k;
}

/** Round tick values covering [lo, hi], about `n` of them. */
export function ticks(lo, hi, n = 5) {
  const span = hi - lo;
  if (!(span > 0)) return [lo];
  const raw = span / n;
  const mag = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + 1e-9; v += step) out.push(Math.round(v / step) * step);
  return out;
}

/**
 * Station and offset (+ left looking up-station) of the plan point (x, y) on the design's
 * centreline (`/api/design` `centreline`: {station, x, y, z} every ≤ 1 m), with the centreline's
 * elevation there and the unit direction up-station. Null without a centreline.
 */
export function stationOffset(centreline, x, y) {
  if (!centreline || centreline.length < 2) return null;
  let best = null;
  for (let i = 0; i + 1 < centreline.length; i++) {
    const a = centreline[i];
    const b = centreline[i + 1];
    const dx = b.x - a.x;
    const dy = b.y - a.y;
    const len2 = dx * dx + dy * dy;
    if (len2 === 0) continue;
    const t = Math.max(0, Math.min(1, ((x - a.x) * dx + (y - a.y) * dy) / len2));
    const px = a.x + t * dx;
    const py = a.y + t * dy;
    const d2 = (x - px) ** 2 + (y - py) ** 2;
    if (!best || d2 < best.d2) {
      const len = Math.sqrt(len2);
      const ux = dx / len;
      const uy = dy / len;
      const za = a.z;
      const zb = b.z;
      best = {
        d2,
        station: a.station + t * (b.station - a.station),
        offset: -uy * (x - px) + ux * (y - py), // left normal (−uy, ux)
        z: za === null || zb === null ? null : za + t * (zb - za),
        x: px,
        y: py,
        ux,
        uy,
      };
    }
  }
  return best;
}

/** The profile's elevation at a station (`profile`: [[station, elevation], …]), or null. */
export function profileAt(profile, station) {
  if (!profile || profile.length === 0) return null;
  if (station < profile[0][0] || station > profile[profile.length - 1][0]) return null;
  for (let i = 0; i + 1 < profile.length; i++) {
    const [s0, z0] = profile[i];
    const [s1, z1] = profile[i + 1];
    if (station >= s0 && station <= s1) return s1 === s0 ? z0 : z0 + ((station - s0) / (s1 - s0)) * (z1 - z0);
  }
  return profile[profile.length - 1][1];
}

/** Time of day (UTC shown as local), hh:mm:ss. */
export function clock(epochS) {
  const d = new Date(epochS * 1000);
  return d.toLocaleTimeString([], { hour12: false });
}

export async function getJson(path) {
  const r = await fetch(path, { cache: 'no-store' });
  if (!r.ok) throw new Error(`${path}: HTTP ${r.status}`);
  return r.json();
}
