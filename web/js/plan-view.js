// The plan view (north up, project frame x east, y north, metres): the design's alignment and
// extents, the utilities coloured by alarm level with text labels, the machine (teeth, pin,
// heading) and the as-built trench, binned along the alignment and coloured by cut/fill (with
// ▲ ● ▼ icons). Used by the supervisor page and the review page.

import { BAND, LEVEL, TEETH, points, stationOffset, svg } from './util.js';

/** Length of an as-built bin along the alignment, m. */
export const BIN_M = 0.5;

export class PlanView {
  constructor(svgEl) {
    this.svg = svgEl;
    this.design = null;
    this.utilities = [];
    this.levels = new Map(); // utility name -> level from the last Fix
    this.fix = null;
    this.bins = new Map(); // bin index -> {minDelta, label, n, time}
    this.W = 1000;
    this.H = 1000;
  }

  setDesign(drawing) {
    this.design = drawing;
    this.bins.clear();
    this.fitBounds();
    this.render();
  }

  setUtilities(list) {
    this.utilities = list || [];
    this.render();
  }

  fitBounds() {
    const xs = [];
    const ys = [];
    const d = this.design;
    if (d) {
      for (const p of d.centreline || []) { xs.push(p.x); ys.push(p.y); }
      for (const e of d.edges || []) for (const p of e.points) { xs.push(p[0]); ys.push(p[1]); }
    }
    if (!xs.length) { xs.push(-10, 10); ys.push(-10, 10); }
    let x0 = Math.min(...xs); let x1 = Math.max(...xs);
    let y0 = Math.min(...ys); let y1 = Math.max(...ys);
    const span = Math.max(x1 - x0, y1 - y0) + 6; // square, 3 m around
    const cx = (x0 + x1) / 2; const cy = (y0 + y1) / 2;
    x0 = cx - span / 2; x1 = cx + span / 2; y0 = cy - span / 2; y1 = cy + span / 2;
    this.bounds = { x0, x1, y0, y1 };
    this.k = this.W / span;
  }

  /** Screen (SVG user units) of a plan point. */
  toScreen(x, y) {
    const b = this.bounds;
    return [(x - b.x0) * this.k, (b.y1 - y) * this.k];
  }

  tolerance() {
    return (this.design && this.design.tolerance) || { above: 0.03, below: 0.03 };
  }

  bottomWidth() {
    const d = this.design;
    const l = d && (d.edges || []).find((e) => e.name === 'bottom left');
    const r = d && (d.edges || []).find((e) => e.name === 'bottom right');
    if (l && r && l.points.length && r.points.length) {
      const [a, b] = [l.points[0], r.points[0]];
      return Math.hypot(a[0] - b[0], a[1] - b[1]);
    }
    return 1.0;
  }

  /** One as-built point: a tooth at plan (x, y) with its Δ (m), at capture time `time`. */
  addAsBuilt(x, y, delta, time) {
    if (!this.design || !Number.isFinite(delta)) return;
    const so = stationOffset(this.design.centreline, x, y);
    if (!so) return;
    const [s0, s1] = this.design.station_range || [so.station, so.station];
    if (so.station < s0 || so.station > s1) return;
    const i = Math.floor((so.station - s0) / BIN_M);
    const bin = this.bins.get(i);
    if (!bin || delta < bin.minDelta) {
      const tol = this.tolerance();
      const label = delta > tol.above ? 'CUT' : delta < -tol.below ? 'FILL' : 'ON_GRADE';
      this.bins.set(i, { minDelta: delta, label, n: (bin ? bin.n : 0) + 1, time });
    } else {
      bin.n += 1;
    }
  }

  /** The as-built of a Fix: each tooth with a cut/fill. */
  addFix(fix) {
    if (!fix || !fix.teeth) return;
    for (const c of fix.cut_fill || []) {
      const p = fix.teeth[c.tooth] && fix.teeth[c.tooth].position;
      if (p) this.addAsBuilt(p[0], p[1], c.delta_m, fix.time);
    }
  }

  /** The rows of `/api/sessions/{id}/as-built.csv`, up to capture time `until` (s, epoch). */
  addCsv(text, until = Infinity) {
    const lines = text.trim().split('\n');
    const head = lines.shift().split(',');
    const col = Object.fromEntries(head.map((h, i) => [h, i]));
    let n = 0;
    for (const line of lines) {
      const v = line.split(',');
      const time = Number(v[col.time]);
      if (time > until) continue;
      for (const t of TEETH) {
        const d = v[col[`${t}_delta_m`]];
        if (d === '' || d === undefined) continue;
        this.addAsBuilt(Number(v[col[`${t}_x`]]), Number(v[col[`${t}_y`]]), Number(d), time);
      }
      n += 1;
    }
    return n;
  }

  /**
   * Progress figures from the as-built bins (README "Web views"): lengths measured, on grade,
   * still above grade, over-dug; the over-dig volume Σ L_bin · w_bottom · max(0, −Δ_min).
   */
  figures() {
    const d = this.design;
    const range = d && d.station_range ? d.station_range[1] - d.station_range[0] : 0;
    let onGrade = 0; let cut = 0; let fill = 0; let volume = 0;
    const w = this.bottomWidth();
    for (const b of this.bins.values()) {
      if (b.label === 'ON_GRADE') onGrade += BIN_M;
      else if (b.label === 'CUT') cut += BIN_M;
      else fill += BIN_M;
      volume += BIN_M * w * Math.max(0, -b.minDelta);
    }
    return { designLength: range, measured: onGrade + cut + fill, onGrade, cut, fill, overDigM3: volume, bottomWidth: w, bins: this.bins.size };
  }

  setFix(fix) {
    // Without teeth the last known position stays, drawn faded and labelled "no fix".
    if (fix && !fix.teeth && this.fix && this.fix.teeth) fix = { ...this.fix, status: 'no_fix' };
    this.fix = fix;
    for (const u of (fix && fix.utilities) || []) this.levels.set(u.name, u.level);
    this.render();
  }

  render() {
    const g = this.svg;
    if (!this.bounds) this.fitBounds();
    g.setAttribute('viewBox', `0 0 ${this.W} ${this.H}`);
    g.replaceChildren();
    const P = (x, y) => this.toScreen(x, y);
    const clip = svg('clipPath', { id: 'plan-clip' });
    clip.append(svg('rect', { x: 0, y: 0, width: this.W, height: this.H }));
    const defs = svg('defs');
    defs.append(clip);
    g.append(defs);
    const root = svg('g', { 'clip-path': 'url(#plan-clip)' });
    g.append(root);
    const d = this.design;
    // as-built bins under everything else
    if (d && d.centreline && d.centreline.length >= 2) {
      const w = this.bottomWidth();
      const layer = svg('g', { id: 'plan-asbuilt' });
      const [s0] = d.station_range || [d.centreline[0].station];
      for (const [i, b] of [...this.bins.entries()].sort((a, c) => a[0] - c[0])) {
        const sa = s0 + i * BIN_M;
        const a = this.pointAt(sa);
        const c = this.pointAt(sa + BIN_M);
        if (!a || !c) continue;
        const nx = -a.uy * w / 2; const ny = a.ux * w / 2;
        const poly = [P(a.x + nx, a.y + ny), P(c.x + nx, c.y + ny), P(c.x - nx, c.y - ny), P(a.x - nx, a.y - ny)];
        layer.append(svg('polygon', { class: `asbuilt-bin band-${b.label}`, points: points(poly), 'data-delta-m': b.minDelta.toFixed(3) }));
        const m = P((a.x + c.x) / 2, (a.y + c.y) / 2);
        layer.append(svg('text', { class: 'asbuilt-icon', x: m[0], y: m[1] + 5, 'text-anchor': 'middle', 'font-size': 14 }, BAND[b.label].icon));
      }
      root.append(layer);
    }
    if (d) {
      for (const e of d.edges || []) {
        root.append(svg('polyline', { class: `plan-edge ${e.name.startsWith('top') ? 'top' : 'bottom'}`, 'data-name': e.name, points: points(e.points.map((p) => P(p[0], p[1]))) }));
      }
      root.append(svg('polyline', { id: 'plan-alignment', class: 'plan-alignment', points: points((d.centreline || []).map((p) => P(p.x, p.y))) }));
      const first = d.centreline && d.centreline[0];
      if (first) {
        const [x, y] = P(first.x, first.y);
        root.append(svg('text', { class: 'label', x: x + 8, y: y + 18 }, `station ${first.station.toFixed(0)} m`));
      }
    }
    for (const u of this.utilities) {
      const level = this.levels.get(u.name) || 'clear';
      const l = LEVEL[level];
      const grp = svg('g', { class: 'plan-utility-group', 'data-name': u.name, 'data-level': level });
      grp.append(svg('polyline', { class: 'plan-utility', 'data-level': level, points: points(u.points.map((p) => P(p[0], p[1]))) }));
      // the label where the utility is inside the view, nearest the design's middle
      const inside = u.points.map((p) => P(p[0], p[1])).filter(([x, y]) => x > 20 && x < this.W - 200 && y > 20 && y < this.H - 20);
      const mid = inside.length ? inside[Math.floor(inside.length / 2)] : this.clipLabel(u);
      if (mid) grp.append(svg('text', { class: 'plan-utility-label', x: mid[0] + 6, y: mid[1] - 8 }, `${l.icon} ${u.name} (${u.kind}) ${l.text}`));
      root.append(grp);
    }
    this.renderMachine(root);
    this.renderFurniture(g);
  }

  clipLabel(u) {
    // the point of the utility nearest the view's centre, pulled inside
    let best = null;
    for (let i = 0; i + 1 < u.points.length; i++) {
      for (let t = 0; t <= 1; t += 0.05) {
        const x = u.points[i][0] + t * (u.points[i + 1][0] - u.points[i][0]);
        const y = u.points[i][1] + t * (u.points[i + 1][1] - u.points[i][1]);
        const [sx, sy] = this.toScreen(x, y);
        if (sx > 10 && sx < this.W - 250 && sy > 20 && sy < this.H - 10) {
          const dd = (sx - this.W / 2) ** 2 + (sy - this.H / 2) ** 2;
          if (!best || dd < best.dd) best = { dd, p: [sx, sy] };
        }
      }
    }
    return best && best.p;
  }

  /** The centreline point (and direction) at a station. */
  pointAt(station) {
    const c = this.design.centreline;
    for (let i = 0; i + 1 < c.length; i++) {
      if (station >= c[i].station && station <= c[i + 1].station) {
        const t = (station - c[i].station) / ((c[i + 1].station - c[i].station) || 1);
        const dx = c[i + 1].x - c[i].x; const dy = c[i + 1].y - c[i].y;
        const len = Math.hypot(dx, dy) || 1;
        return { x: c[i].x + t * dx, y: c[i].y + t * dy, ux: dx / len, uy: dy / len };
      }
    }
    return null;
  }

  renderMachine(root) {
    const fix = this.fix;
    if (!fix || !fix.teeth) return;
    const g = svg('g', { id: 'machine', 'data-guided': String(fix.status !== 'no_fix'), 'data-frame': fix.frame });
    const [L, C, R] = TEETH.map((t) => fix.teeth[t].position);
    // heading: perpendicular to the cutting edge (left → right), the operator's forward
    const fx = -(R[1] - L[1]); const fy = R[0] - L[0];
    const n = Math.hypot(fx, fy) || 1;
    const heading = (Math.atan2(fx / n, fy / n) * 180) / Math.PI; // clockwise from north
    g.dataset.x = C[0].toFixed(3);
    g.dataset.y = C[1].toFixed(3);
    g.dataset.headingDeg = ((heading + 360) % 360).toFixed(1);
    const [lx, ly] = this.toScreen(L[0], L[1]);
    const [rx, ry] = this.toScreen(R[0], R[1]);
    const [cx, cy] = this.toScreen(C[0], C[1]);
    const [hx, hy] = this.toScreen(C[0] + (1.5 * fx) / n, C[1] + (1.5 * fy) / n);
    g.append(svg('line', { id: 'machine-heading', class: 'machine-heading', x1: cx, y1: cy, x2: hx, y2: hy, 'marker-end': 'url(#arrow)' }));
    g.append(svg('line', { id: 'machine-edge', class: 'machine-edge', x1: lx, y1: ly, x2: rx, y2: ry }));
    for (const [t, [x, y]] of [['left', [lx, ly]], ['centre', [cx, cy]], ['right', [rx, ry]]]) {
      g.append(svg('circle', { id: `machine-${t}`, class: 'machine-tooth', cx: x, cy: y, r: t === 'centre' ? 9 : 6 }));
    }
    if (fix.pin) {
      const [px, py] = this.toScreen(fix.pin.position[0], fix.pin.position[1]);
      g.append(svg('line', { class: 'bucket', x1: px, y1: py, x2: cx, y2: cy }));
      g.append(svg('circle', { id: 'machine-pin', class: 'machine-pin', cx: px, cy: py, r: 8 }));
    }
    g.append(svg('text', { class: 'machine-label', x: cx + 14, y: cy + 26 }, `bucket ${fix.status === 'no_fix' ? '(no fix)' : ''}`));
    root.append(g);
  }

  renderFurniture(g) {
    const defs = g.querySelector('defs');
    const marker = svg('marker', { id: 'arrow', viewBox: '0 0 10 10', refX: 8, refY: 5, markerWidth: 6, markerHeight: 6, orient: 'auto-start-reverse' });
    marker.append(svg('path', { d: 'M 0 0 L 10 5 L 0 10 z', class: 'arrowhead' }));
    defs.append(marker);
    // north arrow and a 5 m scale bar
    g.append(svg('text', { class: 'label', x: this.W - 40, y: 40, 'text-anchor': 'middle' }, 'N ↑'));
    const len = 5 * this.k;
    g.append(svg('line', { class: 'scalebar', x1: this.W - 30 - len, x2: this.W - 30, y1: this.H - 30, y2: this.H - 30 }));
    g.append(svg('text', { class: 'tick', x: this.W - 30 - len / 2, y: this.H - 38, 'text-anchor': 'middle' }, '5 m'));
  }
}
