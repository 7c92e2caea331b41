// The supervisor page: the plan view fed by the live stream (read-only: it sends nothing), the
// running session's as-built CSV and events loaded on start, a log of status and alarm changes,
// and the progress figures.

import { PlanView } from './plan-view.js';
import { LiveStream } from './stream.js';
import { LEVEL, clock, el, getJson, guided } from './util.js';

const parts = Object.fromEntries([...document.querySelectorAll('[data-part]')].map((e) => [e.dataset.part, e]));
const plan = new PlanView(document.getElementById('plan'));
const logList = document.getElementById('log');
const state = { fixes: 0, guided: 0, lastFix: null, log: [], asBuiltRows: 0, status: null, alarm: null, session: null };
window.digsight = { supervisor: state, plan };

const night = localStorage.getItem('digsight.palette') === 'night';
function setNight(on) {
  document.documentElement.dataset.palette = on ? 'night' : 'day';
  localStorage.setItem('digsight.palette', on ? 'night' : 'day');
  parts.night.setAttribute('aria-pressed', String(on));
  parts.night.textContent = on ? '☀ Day' : '☾ Night';
}
setNight(night);
parts.night.addEventListener('click', () => setNight(document.documentElement.dataset.palette !== 'night'));

function log(time, kind, text, level) {
  const entry = { time, kind, text, level };
  state.log.push(entry);
  const li = el('li', { 'data-kind': kind, 'data-level': level || null }, el('b', {}, clock(time)), ` ${text}`);
  logList.prepend(li);
  while (logList.children.length > 300) logList.lastChild.remove();
}

function renderFigures() {
  const f = plan.figures();
  const pct = (m) => (f.designLength > 0 ? ` (${((100 * m) / f.designLength).toFixed(0)} %)` : '');
  const rows = [
    ['design length', `${f.designLength.toFixed(1)} m`],
    ['measured', `${f.measured.toFixed(1)} m${pct(f.measured)}`],
    ['● within tolerance', `${f.onGrade.toFixed(1)} m${pct(f.onGrade)}`],
    ['▲ still above grade (CUT)', `${f.cut.toFixed(1)} m`],
    ['▼ over-dug (FILL)', `${f.fill.toFixed(1)} m`],
    ['over-dig volume (below grade)', `${f.overDigM3.toFixed(3)} m³`],
    ['Fixes received', `${state.fixes} (${state.guided} with teeth)`],
  ];
  document.getElementById('figures').replaceChildren(...rows.flatMap(([k, v]) => [el('dt', {}, k), el('dd', { 'data-figure': k }, v)]));
  state.figures = f;
}

let designName = null;
async function loadDesign() {
  const design = await getJson('/api/design').catch(() => null);
  if (design && design.design) {
    designName = design.design.name;
    plan.setDesign(design.design);
    parts.design.textContent = `design: ${design.design.name}`;
  }
}

function onFix(fix) {
  if (fix.design && designName !== null && fix.design.name !== designName) {
    designName = fix.design.name; // once: the switch is logged and the drawing reloaded
    log(fix.time, 'design', `• design switched to ${fix.design.name} (as-built restarted)`);
    loadDesign();
  }
  state.fixes += 1;
  state.lastFix = fix;
  const reasons = (fix.reasons || []).map((r) => r.code).join(', ');
  if (fix.status !== state.status) {
    const icon = fix.status === 'ok' ? '✓' : fix.status === 'degraded' ? '◐' : '✖';
    log(fix.time, 'status', `${icon} status ${fix.status.toUpperCase()}${reasons ? ` (${reasons})` : ''} — frame ${fix.frame}`);
    state.status = fix.status;
  }
  if (guided(fix)) {
    state.guided += 1;
    const alarm = fix.alarm || 'clear';
    if (alarm !== state.alarm) {
      const u = (fix.utilities || [])[0];
      const l = LEVEL[alarm];
      log(fix.time, 'alarm', `${l.icon} alarm ${l.text}${u ? `: ${u.name}, clearance ${u.clearance_m.toFixed(2)} m (required ${u.required_m.toFixed(2)} m)` : ''}`, alarm);
      state.alarm = alarm;
    }
    plan.addFix(fix);
  }
  plan.setFix(fix);
  parts.now.textContent = `last Fix ${clock(fix.time)} · frame ${fix.frame}`;
  renderFigures();
}

async function start() {
  const [, utilities, sessions] = await Promise.all([
    loadDesign(),
    getJson('/api/utilities').catch(() => []),
    getJson('/api/sessions').catch(() => []),
  ]);
  plan.setUtilities(utilities);
  const running = sessions.find((s) => s.state === 'running');
  if (running) {
    state.session = running.id;
    try {
      const r = await fetch(`/api/sessions/${running.id}/as-built.csv`, { cache: 'no-store' });
      if (r.ok) state.asBuiltRows = plan.addCsv(await r.text());
      const events = await getJson(`/api/sessions/${running.id}/events`);
      for (const e of events) {
        const level = e.kind === 'alarm' ? (/→ (\w+)/.exec(e.message) || [])[1] : undefined;
        log(e.time, e.kind, `${e.kind === 'alarm' ? '⚠' : '•'} ${e.message}`, level);
      }
    } catch (e) {
      log(Date.now() / 1000, 'error', `could not load session ${running.id}: ${e.message}`);
    }
  }
  plan.render();
  renderFigures();
  new LiveStream('/api/stream?max_hz=10', {
    onFix,
    onState: (s, retry) => {
      parts.conn.dataset.ok = String(s === 'open');
      parts.conn.textContent = s === 'open' ? '✓ live' : s === 'connecting' ? '… connecting' : `✗ disconnected — retrying in ${(retry / 1000).toFixed(1)} s`;
      if (s !== 'connecting') log(Date.now() / 1000, 'connection', s === 'open' ? '✓ connected to the stream' : '✗ stream disconnected');
    },
  }).start();
}

start();
