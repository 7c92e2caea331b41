// The operator's guidance view (the cab tablet), as one component: the live page (/) drives it
// from /api/stream, the review page from a recorded session. It never shows a number that is not
// from a valid, current Fix: without one the whole view says NO GUIDANCE with the reasons.

import {
  BAND, LEVEL, TEETH, cm, cutFillOf, el, guided, points, profileAt, scale, signedCm,
  stationOffset, svg, ticks,
} from './util.js';

const TEMPLATE = `
<header class="op-bar">
  <div class="op-status" data-part="status" role="status" aria-live="polite">connecting…</div>
  <div class="op-teeth" role="group" aria-label="tooth graded">
    <button type="button" data-tooth="left" aria-pressed="false">◧ LEFT</button>
    <button type="button" data-tooth="centre" aria-pressed="true">■ CENTRE</button>
    <button type="button" data-tooth="right" aria-pressed="false">◨ RIGHT</button>
  </div>
  <div class="op-buttons">
    <button type="button" data-part="mute" aria-pressed="false">♪ Sound on</button>
    <button type="button" data-part="night" aria-pressed="false">☾ Night</button>
  </div>
</header>
<div class="op-main">
  <section class="op-number op-guided" aria-label="cut/fill">
    <div class="op-label" data-part="label"></div>
    <div class="op-value"><span data-part="value" class="op-digits"></span><span class="op-unit">cm</span></div>
    <div class="op-sigma" data-part="sigma"></div>
    <div class="op-sign">Δ = z<sub>tooth</sub> − z<sub>design</sub> · <b>+</b> above grade = CUT · <b>−</b> below = FILL</div>
    <div class="op-toothname" data-part="toothname"></div>
  </section>
  <section class="op-lightbar op-guided" aria-label="light bar" data-part="lightbar">
    <div class="lb-cell" data-band="CUT"><span class="lb-icon">▲</span> CUT<small data-part="tol-above"></small></div>
    <div class="lb-cell" data-band="ON_GRADE"><span class="lb-icon">●</span> ON GRADE<small data-part="tol-band"></small></div>
    <div class="lb-cell" data-band="FILL"><span class="lb-icon">▼</span> FILL<small data-part="tol-below"></small></div>
  </section>
  <section class="op-profile op-guided">
    <h2>Profile along the alignment <small>(station m → · elevation m ↑ · band ±3σ)</small></h2>
    <svg data-part="profile" class="op-profile-svg" viewBox="0 0 600 250" preserveAspectRatio="xMidYMid meet" role="img" aria-label="profile"></svg>
  </section>
  <section class="op-section op-guided">
    <h2>Cross-section <small data-part="section-title"></small></h2>
    <svg data-part="section" class="op-section-svg" viewBox="0 0 600 250" preserveAspectRatio="xMidYMid meet" role="img" aria-label="cross-section"></svg>
  </section>
  <section class="op-utility op-guided" data-part="utility" aria-label="nearest utility"></section>
  <div class="op-noguidance" data-part="noguidance" role="alert">
    <div class="ng-title">✖ NO GUIDANCE</div>
    <ul class="ng-reasons" data-part="reasons"></ul>
    <p class="ng-note">No number is shown until a valid, current fix arrives.</p>
  </div>
</div>
<footer class="op-health" data-part="health" aria-label="health"></footer>
`;

export class OperatorView {
  /**
   * @param {HTMLElement} root
   * @param {{mode: 'live'|'replay', audio: import('./alarm.js').AlarmSound|null}} options
   */
  constructor(root, { mode = 'live', audio = null } = {}) {
    this.root = root;
    this.mode = mode;
    this.audio = audio;
    root.classList.add('op');
    root.innerHTML = TEMPLATE;
    this.parts = {};
    for (const e of root.querySelectorAll('[data-part]')) this.parts[e.dataset.part] = e;
    this.design = null;
    this.maxAgeS = 0.25;
    this.connection = mode === 'live' ? 'connecting' : 'open';
    this.retryMs = 0;
    this.last = null; // {fix, at}
    this.trail = [];
    this.tooth = localStorage.getItem('digsight.tooth') || 'centre';
    this.status = null; // /api/status
    this.fixTimes = [];
    // What the tests read (window.digsight.operator).
    this.state = {
      guidance: 'none', frame: null, sequence: null, tooth: this.tooth, valueCm: null,
      label: null, reasons: [], lastGuidedEpochMs: null, noGuidanceSinceEpochMs: Date.now(),
      lastFixEpochMs: null, fixes: 0,
    };
    for (const b of root.querySelectorAll('[data-tooth]')) {
      b.addEventListener('click', () => this.selectTooth(b.dataset.tooth));
    }
    this.parts.mute.addEventListener('click', () => {
      if (this.audio) this.audio.toggleMute();
      this.renderMute();
    });
    this.parts.night.addEventListener('click', () => this.setNight(!this.night));
    this.setNight(localStorage.getItem('digsight.palette') === 'night');
    if (mode !== 'live') root.querySelector('.op-buttons').classList.add('op-replay');
    this.markTooth();
    this.renderNoGuidance([{ code: 'no_fix', message: mode === 'live' ? 'connecting to the server…' : 'no Fix yet' }]);
    if (mode === 'live') this.timer = setInterval(() => this.tick(), 50);
  }

  setDesign(drawing) {
    this.design = drawing;
    this.evaluate();
  }

  setMaxAge(seconds) {
    if (seconds > 0) this.maxAgeS = seconds;
  }

  setConnection(state, retryMs = 0) {
    this.connection = state;
    this.retryMs = retryMs;
    this.evaluate();
  }

  setStatus(status) {
    this.status = status;
    if (status && status.max_fix_age_s) this.setMaxAge(status.max_fix_age_s);
    this.renderHealth();
  }

  setNight(on) {
    this.night = on;
    document.documentElement.dataset.palette = on ? 'night' : 'day';
    localStorage.setItem('digsight.palette', on ? 'night' : 'day');
    this.parts.night.setAttribute('aria-pressed', String(on));
    this.parts.night.textContent = on ? '☀ Day' : '☾ Night';
  }

  selectTooth(tooth) {
    if (!TEETH.includes(tooth)) return;
    this.tooth = tooth;
    localStorage.setItem('digsight.tooth', tooth);
    this.trail = [];
    this.markTooth();
    this.evaluate();
  }

  markTooth() {
    for (const b of this.root.querySelectorAll('[data-tooth]')) {
      b.setAttribute('aria-pressed', String(b.dataset.tooth === this.tooth));
    }
    this.state.tooth = this.tooth;
  }

  /**
   * A Fix from the stream (live) or the recording (replay), received at `at` (performance.now()),
   * with the live stream's ServerClock if there is one.
   */
  showFix(fix, at = performance.now(), clock = null) {
    this.last = { fix, at, clock };
    this.state.fixes += 1;
    this.state.lastFixEpochMs = Date.now();
    if (guided(fix)) {
      this.fixTimes.push(at);
      while (this.fixTimes.length > 20) this.fixTimes.shift();
      const tooth = fix.teeth[this.tooth];
      const c = cutFillOf(fix, this.tooth);
      if (tooth) {
        this.trail.push({ p: tooth.position, sigma: c ? c.sigma_m : tooth.sigma_z });
        while (this.trail.length > 80) this.trail.shift();
      }
    }
    this.evaluate();
  }

  /** The client's own staleness check: never trust that the next message will come. */
  tick() {
    if (this.state.guidance !== 'none' && this.reasonsNow().length) this.evaluate();
    this.renderAge();
  }

  /**
   * The Fix's age now: its age when sent plus the time since it arrived, or — once the server's
   * clock is known — its age from its capture time, if that is more: a Fix that waited in the
   * network's buffers arrives looking fresh by the first measure only.
   */
  ageS() {
    if (!this.last) return null;
    const sinceSent = (this.last.fix.age_s || 0) + (performance.now() - this.last.at) / 1000;
    const sinceCapture = this.last.clock ? this.last.clock.ageOf(this.last.fix.time) : null;
    return sinceCapture === null ? sinceSent : Math.max(sinceSent, sinceCapture);
  }

  reasonsNow() {
    const reasons = [];
    if (this.mode === 'live' && this.connection !== 'open') {
      reasons.push({
        code: 'disconnected',
        message: this.connection === 'disconnected'
          ? `no connection to the server — reconnecting in ${(this.retryMs / 1000).toFixed(1)} s`
          : 'connecting to the server…',
      });
    }
    const fix = this.last && this.last.fix;
    if (!fix) {
      if (!reasons.length) reasons.push({ code: 'no_fix', message: 'no Fix received yet' });
      return reasons;
    }
    if (!guided(fix)) {
      const given = (fix.reasons || []).map((r) => ({ code: r.code, message: r.message }));
      reasons.push(...(given.length ? given : [{ code: 'no_fix', message: 'the server has no fix' }]));
      return reasons;
    }
    if (this.mode === 'live') {
      const age = this.ageS();
      if (age > this.maxAgeS) {
        reasons.push({
          code: 'stale',
          message: `no valid fix for ${Math.round(age * 1000)} ms (limit ${Math.round(this.maxAgeS * 1000)} ms, measured on this tablet)`,
        });
      }
    }
    if (!cutFillOf(fix, this.tooth)) {
      const why = (fix.reasons || []).map((r) => r.message).join('; ');
      reasons.push({ code: 'no_design', message: `no cut/fill for the ${this.tooth} tooth${why ? ` (${why})` : ''}` });
    }
    return reasons;
  }

  evaluate() {
    const reasons = this.reasonsNow();
    if (reasons.length) this.renderNoGuidance(reasons);
    else this.renderGuided(this.last.fix);
    this.renderHealth();
  }

  renderStatusLine(text, cls) {
    const s = this.parts.status;
    s.textContent = text;
    s.dataset.state = cls;
  }

  renderNoGuidance(reasons) {
    const was = this.state.guidance;
    this.root.dataset.guidance = 'none';
    // No number anywhere: the guided parts are emptied, not only hidden.
    for (const k of ['label', 'value', 'sigma', 'toothname', 'utility', 'tol-above', 'tol-band', 'tol-below', 'section-title']) {
      this.parts[k].replaceChildren();
    }
    for (const cell of this.parts.lightbar.children) cell.classList.remove('lit');
    delete this.parts.utility.dataset.level;
    this.parts.profile.replaceChildren();
    this.parts.section.replaceChildren();
    delete this.root.dataset.frame;
    delete this.root.dataset.valueCm;
    const list = this.parts.reasons;
    list.replaceChildren(...reasons.map((r) => el('li', { 'data-code': r.code }, el('b', {}, r.code.replace(/_/g, ' ')), ': ', r.message)));
    const conn = this.mode === 'live' && this.connection !== 'open' ? ' · ⚡ DISCONNECTED' : '';
    this.renderStatusLine(`✖ NO GUIDANCE${conn}`, 'none');
    if (was !== 'none') this.state.noGuidanceSinceEpochMs = Date.now();
    Object.assign(this.state, { guidance: 'none', frame: null, sequence: null, valueCm: null, label: null, reasons });
    if (this.audio) this.audio.setLevel('clear');
    this.renderMute();
  }

  renderGuided(fix) {
    const c = cutFillOf(fix, this.tooth);
    const band = BAND[c.label] || BAND.ON_GRADE;
    const status = fix.status === 'ok' ? 'ok' : 'degraded';
    this.root.dataset.guidance = status;
    this.root.dataset.band = c.label;
    this.root.dataset.frame = String(fix.frame);
    this.root.dataset.sequence = String(fix.sequence);
    const value = signedCm(c.delta_m);
    this.root.dataset.valueCm = value.replace('−', '-');
    this.parts.label.replaceChildren(el('span', { class: 'op-icon' }, band.icon), ` ${band.text}`);
    this.parts.label.dataset.band = c.label;
    this.parts.value.textContent = value;
    this.parts.sigma.textContent = `± ${cm(c.sigma_m)} cm (1σ)`;
    this.parts.toothname.textContent = `${this.tooth} tooth · ${band.hint}`;
    const tol = this.tolerance(fix);
    this.parts['tol-above'].textContent = `above +${cm(tol.above)} cm`;
    this.parts['tol-band'].textContent = `+${cm(tol.above)} / −${cm(tol.below)} cm`;
    this.parts['tol-below'].textContent = `below −${cm(tol.below)} cm`;
    for (const cell of this.parts.lightbar.children) {
      const lit = cell.dataset.band === c.label;
      cell.classList.toggle('lit', lit);
      cell.setAttribute('aria-current', String(lit));
    }
    const reasons = (fix.reasons || []).map((r) => r.code.replace(/_/g, ' '));
    this.renderStatusLine(status === 'ok' ? '✓ GUIDANCE' : `◐ DEGRADED: ${reasons.join(', ')}`, status);
    this.renderProfile(fix);
    this.renderSection(fix);
    this.renderUtility(fix);
    Object.assign(this.state, {
      guidance: status, frame: fix.frame, sequence: fix.sequence, valueCm: value.replace('−', '-'),
      label: c.label, reasons: fix.reasons || [], lastGuidedEpochMs: Date.now(),
    });
  }

  tolerance(fix) {
    if (fix && fix.design) return { above: fix.design.tolerance_above_m, below: fix.design.tolerance_below_m };
    if (this.design && this.design.tolerance) return this.design.tolerance;
    return { above: 0.03, below: 0.03 };
  }

  renderUtility(fix) {
    const u = (fix.utilities || [])[0];
    const box = this.parts.utility;
    const level = fix.alarm || 'clear';
    box.dataset.level = level;
    if (this.audio) this.audio.setLevel(level);
    this.renderMute();
    if (!u) {
      box.replaceChildren(el('div', { class: 'ut-level', 'data-level': 'clear' }, '✓ CLEAR'), el('div', { class: 'ut-name' }, 'no utility in the site file'));
      return;
    }
    const l = LEVEL[u.level] || LEVEL.clear;
    box.replaceChildren(
      el('div', { class: 'ut-level', 'data-level': u.level }, `${l.icon} ${l.text}`),
      el('div', { class: 'ut-name' }, `${u.name} `, el('small', {}, `(${u.kind})`)),
      el('div', { class: 'ut-clear' }, 'clearance ', el('b', { 'data-part': 'clearance' }, `${u.clearance_m.toFixed(2)} m`), ` · required ${u.required_m.toFixed(2)} m`),
      el('div', { class: 'ut-detail' }, `distance ${u.surface_distance_m.toFixed(2)} m − uncertainty buffer ${u.buffer_m.toFixed(2)} m (3σ)`),
    );
  }

  renderMute() {
    const b = this.parts.mute;
    const a = this.audio && this.audio.state;
    if (!a) {
      b.hidden = true;
      return;
    }
    b.setAttribute('aria-pressed', String(a.muted));
    b.textContent = a.muted ? '✕ Muted' : a.level === 'clear' ? '♪ Sound on' : '♪ Mute alarm';
  }

  renderAge() {
    const age = this.parts.health.querySelector('[data-part="fix-age"]');
    if (!age) return;
    const a = this.ageS();
    age.textContent = a === null ? 'fix age —' : `fix age ${Math.round(a * 1000)} ms (limit ${Math.round(this.maxAgeS * 1000)} ms)`;
    age.dataset.ok = String(a !== null && a <= this.maxAgeS);
  }

  renderHealth() {
    const h = this.parts.health;
    const items = [];
    const s = this.status;
    if (this.mode === 'live') {
      const conn = this.connection === 'open' ? '✓ connected' : this.connection === 'connecting' ? '… connecting' : '✗ disconnected';
      items.push(el('span', { class: 'hl', 'data-ok': String(this.connection === 'open') }, conn));
    }
    if (s && s.pipeline) {
      for (const c of s.pipeline.cameras || []) {
        items.push(el('span', { class: 'hl', 'data-ok': String(c.delivering), 'data-camera': c.name, title: c.reason || '' },
          `${c.delivering ? '✓' : '✗'} camera ${c.name}${c.delivering ? '' : `: ${c.reason || 'not delivering'}`}`));
      }
      items.push(el('span', { class: 'hl' }, `fix rate ${s.pipeline.estimate_rate_hz.toFixed(1)} Hz`));
      items.push(el('span', { class: 'hl' }, `latency ${Math.round(s.pipeline.latency_ms)} ms`));
    } else if (this.mode === 'live' && this.fixTimes.length > 1) {
      const span = (this.fixTimes[this.fixTimes.length - 1] - this.fixTimes[0]) / 1000;
      items.push(el('span', { class: 'hl' }, `fix rate ${((this.fixTimes.length - 1) / span).toFixed(1)} Hz`));
    }
    const fix = this.last && this.last.fix;
    if (fix) {
      const notSeen = (fix.reasons || []).filter((r) => r.code === 'marker_not_seen' || r.code === 'camera_down');
      const tags = fix.observations || 0;
      const seen = notSeen.length === 0 && tags > 0;
      const rms = fix.rms_reprojection_px ? `, ${fix.rms_reprojection_px.toFixed(2)} px RMS` : '';
      items.push(el('span', { class: 'hl', 'data-ok': String(seen) },
        notSeen.length ? `✗ ${notSeen.map((r) => r.message).join('; ')}`
          : seen ? `✓ markers seen (${tags} tags${rms})` : '✗ no tag sightings'));
    }
    if (this.mode === 'live') items.push(el('span', { class: 'hl', 'data-part': 'fix-age' }));
    else if (fix) items.push(el('span', { class: 'hl' }, `frame ${fix.frame}`));
    h.replaceChildren(...items);
    this.renderAge();
  }

  // ---- drawings ----

  renderProfile(fix) {
    const g = this.parts.profile;
    g.replaceChildren();
    const W = 600; const H = 250; const L = 56; const R = 10; const T = 10; const B = 34;
    const tooth = fix.teeth[this.tooth];
    const d = this.design;
    const so = d ? stationOffset(d.centreline, tooth.position[0], tooth.position[1]) : null;
    const s0 = so ? so.station : fix.design ? fix.design.station : 0;
    const zd = (d && profileAt(d.profile, s0)) ?? (fix.design ? fix.design.design_elevation : tooth.position[2]);
    const c = cutFillOf(fix, this.tooth);
    const sigma = c ? c.sigma_m : tooth.sigma_z;
    const tz = tooth.position[2];
    const zlo = Math.min(zd, tz - 3 * sigma) - 0.25;
    const zhi = Math.max(zd, tz + 3 * sigma) + 0.25;
    const sx = scale(s0 - 5, s0 + 5, L, W - R);
    const sy = scale(zlo, zhi, H - B, T);
    const clip = `clip-${Math.random().toString(36).slice(2)}`;
    const defs = svg('defs');
    const clipPath = svg('clipPath', { id: clip });
    clipPath.append(svg('rect', { x: L, y: T, width: W - L - R, height: H - T - B }));
    defs.append(clipPath);
    g.append(defs);
    // axes and ticks
    g.append(svg('rect', { class: 'plot-frame', x: L, y: T, width: W - L - R, height: H - T - B }));
    for (const t of ticks(s0 - 5, s0 + 5, 5)) {
      g.append(svg('line', { class: 'grid', x1: sx(t), x2: sx(t), y1: T, y2: H - B }));
      g.append(svg('text', { class: 'tick', x: sx(t), y: H - B + 16, 'text-anchor': 'middle' }, `${t.toFixed(0)}`));
    }
    for (const t of ticks(zlo, zhi, 4)) {
      g.append(svg('line', { class: 'grid', x1: L, x2: W - R, y1: sy(t), y2: sy(t) }));
      g.append(svg('text', { class: 'tick', x: L - 4, y: sy(t) + 4, 'text-anchor': 'end' }, t.toFixed(2)));
    }
    g.append(svg('text', { class: 'axis', x: W - R, y: H - 4, 'text-anchor': 'end' }, 'station (m)'));
    g.append(svg('text', { class: 'axis', x: 4, y: H - 4 }, 'z (m) ↑'));
    const plot = svg('g', { 'clip-path': `url(#${clip})` });
    g.append(plot);
    if (d && d.profile && d.profile.length) {
      const tol = this.tolerance(fix);
      const prof = d.profile.filter(([s]) => s >= s0 - 7 && s <= s0 + 7);
      if (prof.length >= 2) {
        const upper = prof.map(([s, z]) => [sx(s), sy(z + tol.above)]);
        const lower = prof.map(([s, z]) => [sx(s), sy(z - tol.below)]).reverse();
        plot.append(svg('polygon', { class: 'tol-band', points: points(upper.concat(lower)) }));
        plot.append(svg('polyline', { class: 'design-line', id: 'op-design-profile', points: points(prof.map(([s, z]) => [sx(s), sy(z)])) }));
      }
    }
    // the trail of this tooth with its ±3σ band
    const trail = this.trail
      .map((t) => ({ so: d ? stationOffset(d.centreline, t.p[0], t.p[1]) : null, z: t.p[2], sigma: t.sigma }))
      .filter((t) => t.so);
    if (trail.length >= 2) {
      const up = trail.map((t) => [sx(t.so.station), sy(t.z + 3 * t.sigma)]);
      const down = trail.map((t) => [sx(t.so.station), sy(t.z - 3 * t.sigma)]).reverse();
      plot.append(svg('polygon', { class: 'sigma-band', points: points(up.concat(down)) }));
      plot.append(svg('polyline', { class: 'trail', points: points(trail.map((t) => [sx(t.so.station), sy(t.z)])) }));
    }
    // the bucket: pin → teeth, at its pose
    if (fix.pin && d) {
      const pso = stationOffset(d.centreline, fix.pin.position[0], fix.pin.position[1]);
      if (pso) {
        plot.append(svg('line', { class: 'bucket', x1: sx(pso.station), y1: sy(fix.pin.position[2]), x2: sx(s0), y2: sy(tz) }));
        plot.append(svg('circle', { class: 'pin', cx: sx(pso.station), cy: sy(fix.pin.position[2]), r: 6 }));
      }
    }
    plot.append(svg('line', { class: 'sigma-bar', x1: sx(s0), x2: sx(s0), y1: sy(tz - 3 * sigma), y2: sy(tz + 3 * sigma) }));
    plot.append(svg('circle', { class: `tooth band-${c ? c.label : 'none'}`, id: 'op-profile-tooth', cx: sx(s0), cy: sy(tz), r: 7 }));
    plot.append(svg('text', { class: 'label', x: sx(s0) + 10, y: sy(tz) - 8 }, `${this.tooth} tooth ${c ? signedCm(c.delta_m) + ' cm' : ''}`));
  }

  renderSection(fix) {
    const g = this.parts.section;
    g.replaceChildren();
    const W = 600; const H = 250; const M = 36;
    const d = this.design;
    const tooth = fix.teeth[this.tooth];
    const so = d ? stationOffset(d.centreline, tooth.position[0], tooth.position[1]) : null;
    this.parts['section-title'].textContent = so
      ? `at station ${so.station.toFixed(1)} m, looking up-station (left ← → right, m)`
      : '(no design alignment)';
    if (!so) return;
    // The section from the design's edges: each edge's point nearest the centreline there.
    const section = [];
    for (const e of d.edges || []) {
      let best = null;
      for (const p of e.points) {
        const dd = (p[0] - so.x) ** 2 + (p[1] - so.y) ** 2;
        if (!best || dd < best.dd) best = { dd, p };
      }
      if (!best) continue;
      const o = stationOffset(d.centreline, best.p[0], best.p[1]);
      if (o) section.push({ name: e.name, offset: o.offset, z: best.p[2] });
    }
    section.sort((a, b) => b.offset - a.offset);
    const teeth = TEETH.map((t) => {
      const p = fix.teeth[t].position;
      const o = stationOffset(d.centreline, p[0], p[1]);
      return { t, offset: o ? o.offset : 0, z: p[2], sigma: fix.teeth[t].sigma_z };
    });
    const os = section.map((s) => s.offset).concat(teeth.map((t) => t.offset));
    const zs = section.map((s) => s.z).concat(teeth.flatMap((t) => [t.z - 3 * t.sigma, t.z + 3 * t.sigma]));
    if (so.z !== null) zs.push(so.z);
    const omin = Math.min(...os) - 0.3; const omax = Math.max(...os) + 0.3;
    const zmin = Math.min(...zs) - 0.2; const zmax = Math.max(...zs) + 0.2;
    const k = Math.min((W - 2 * M) / (omax - omin), (H - 2 * M) / (zmax - zmin)); // equal scales
    const cx = W / 2; const cy = H / 2;
    const om = (omax + omin) / 2; const zm = (zmax + zmin) / 2;
    const X = (o) => cx - (o - om) * k; // + offset (left) drawn on the left
    const Y = (z) => cy - (z - zm) * k;
    g.append(svg('rect', { class: 'plot-frame', x: 1, y: 1, width: W - 2, height: H - 2 }));
    if (section.length >= 2) {
      const tol = this.tolerance(fix);
      const bottom = section.filter((s) => s.name.startsWith('bottom'));
      if (bottom.length === 2) {
        const [bl, br] = bottom;
        g.append(svg('polygon', { class: 'tol-band', points: points([[X(bl.offset), Y(bl.z + tol.above)], [X(br.offset), Y(br.z + tol.above)], [X(br.offset), Y(br.z - tol.below)], [X(bl.offset), Y(bl.z - tol.below)]]) }));
      }
      g.append(svg('polyline', { class: 'design-line', id: 'op-design-section', points: points(section.map((s) => [X(s.offset), Y(s.z)])) }));
    }
    g.append(svg('line', { class: 'cutting-edge', x1: X(teeth[0].offset), y1: Y(teeth[0].z), x2: X(teeth[2].offset), y2: Y(teeth[2].z) }));
    for (const t of teeth) {
      const c = cutFillOf(fix, t.t);
      g.append(svg('line', { class: 'sigma-bar', x1: X(t.offset), x2: X(t.offset), y1: Y(t.z - 3 * t.sigma), y2: Y(t.z + 3 * t.sigma) }));
      g.append(svg('circle', { class: `tooth band-${c ? c.label : 'none'}${t.t === this.tooth ? ' selected' : ''}`, cx: X(t.offset), cy: Y(t.z), r: t.t === this.tooth ? 8 : 5 }));
      g.append(svg('text', { class: 'label', x: X(t.offset), y: Y(t.z) - 12, 'text-anchor': 'middle' }, t.t[0].toUpperCase()));
    }
    // scale bar: 0.5 m
    g.append(svg('line', { class: 'scalebar', x1: W - M - 0.5 * k, x2: W - M, y1: H - 12, y2: H - 12 }));
    g.append(svg('text', { class: 'tick', x: W - M - 0.25 * k, y: H - 16, 'text-anchor': 'middle' }, '0.5 m'));
  }
}
