// The review page: pick a recorded session, then play it (the replay WebSocket, at a speed,
// from the timeline's position), pause, or scrub (the Fixes of /api/sessions/{id}/fixes up to
// that moment). The operator view and the plan view are the live views' own modules.

import { OperatorView } from './operator-view.js';
import { PlanView } from './plan-view.js';
import { ReplayStream } from './stream.js';
import { clock, el, getJson } from './util.js';

const $ = (id) => document.getElementById(id);
const operator = new OperatorView($('operator'), { mode: 'replay', audio: null });
const plan = new PlanView($('plan'));
const slider = $('timeline');
const state = { session: null, start: null, end: null, position: 0, playing: false, shown: null, events: [], seeks: 0 };
window.digsight = { review: state, operator: operator.state, plan };

let replay = null;
let csv = '';
let seekToken = 0;

function showTime() {
  const total = state.end !== null ? state.end - state.start : 0;
  $('time').textContent = `${state.position.toFixed(1)} s / ${total.toFixed(1)} s`;
}

function show(fix) {
  operator.showFix(fix);
  plan.setFix(fix);
  state.shown = { frame: fix.frame, time: fix.time, position: fix.time - state.start, status: fix.status };
  $('operator').dataset.shownFrame = String(fix.frame);
}

function rebuildAsBuilt(untilEpoch) {
  plan.bins.clear();
  if (csv) plan.addCsv(csv, untilEpoch);
}

/** Shows the last recorded Fix at or before `t` s into the session. */
async function seek(t) {
  const token = ++seekToken;
  state.position = Math.max(0, Math.min(t, state.end - state.start));
  slider.value = String(state.position);
  showTime();
  const id = state.session;
  const from = Math.max(0, state.position - 2);
  const r = await getJson(`/api/sessions/${id}/fixes?from=${from}&to=${state.position}`);
  if (token !== seekToken || id !== state.session) return; // a newer seek won
  const fix = r.fixes[r.fixes.length - 1];
  if (fix) show(fix);
  else {
    operator.showFix({ status: 'no_fix', frame: null, reasons: [{ code: 'no_fix', message: 'no Fix recorded in the 2 s before this moment' }], teeth: null });
    state.shown = { frame: null, time: null, position: state.position, status: 'no_fix' };
  }
  rebuildAsBuilt(state.start + state.position);
  plan.render();
  state.seeks += 1;
}

function pause() {
  if (replay) replay.close();
  replay = null;
  state.playing = false;
  $('play').textContent = '▶ Play';
  $('play').setAttribute('aria-pressed', 'false');
}

function play() {
  pause();
  if (state.end - state.start - state.position < 0.05) state.position = 0; // at the end: again
  rebuildAsBuilt(state.start + state.position);
  const id = state.session;
  replay = new ReplayStream(id, {
    from: state.position,
    speed: Number($('speed').value),
    onFix: (fix) => {
      if (id !== state.session) return;
      state.position = fix.time - state.start;
      slider.value = String(state.position);
      showTime();
      plan.addFix(fix);
      show(fix);
    },
    onEnd: () => pause(),
  });
  state.playing = true;
  $('play').textContent = '⏸ Pause';
  $('play').setAttribute('aria-pressed', 'true');
}

$('play').addEventListener('click', () => (state.playing ? pause() : play()));
$('speed').addEventListener('change', () => state.playing && play());
let scrubTimer = null;
slider.addEventListener('input', () => {
  const wasPlaying = state.playing;
  pause();
  state.position = slider.valueAsNumber;
  showTime();
  clearTimeout(scrubTimer);
  scrubTimer = setTimeout(() => seek(slider.valueAsNumber).then(() => wasPlaying && play()), 60);
});

async function jumpTo(event) {
  pause();
  const t = event.time - state.start;
  const frame = Number((/\(frame (\d+)\)/.exec(event.message) || [])[1]);
  if (Number.isFinite(frame)) {
    const r = await getJson(`/api/sessions/${state.session}/fixes?from=${Math.max(0, t - 5)}&to=${t + 1}`);
    const hit = r.fixes.find((f) => f.frame === frame);
    if (hit) return seek(hit.time - state.start);
  }
  return seek(t);
}

async function select(info) {
  pause();
  state.session = info.id;
  for (const b of document.querySelectorAll('#sessions button')) b.setAttribute('aria-pressed', String(b.dataset.id === info.id));
  const [head, events, design, utilities, csvText] = await Promise.all([
    getJson(`/api/sessions/${info.id}/fixes?from=0&to=0`),
    getJson(`/api/sessions/${info.id}/events`).catch(() => []),
    getJson('/api/design').catch(() => null),
    getJson('/api/utilities').catch(() => []),
    fetch(`/api/sessions/${info.id}/as-built.csv`, { cache: 'no-store' }).then((r) => (r.ok ? r.text() : '')),
  ]);
  state.start = head.start ?? info.start_time;
  state.end = head.end ?? state.start;
  state.count = head.count;
  csv = csvText;
  if (design && design.design) {
    plan.setDesign(design.design);
    operator.setDesign(design.design);
  }
  plan.setUtilities(utilities);
  slider.max = String(Math.max(0.001, state.end - state.start));
  $('player').hidden = false;
  $('title').textContent = `session ${info.id} · ${info.source} · ${head.count} Fixes · ${info.state}`;
  const base = `/api/sessions/${encodeURIComponent(info.id)}`;
  $('downloads').replaceChildren(
    el('a', { href: `${base}/as-built.csv`, download: `${info.id}-as-built.csv`, 'data-download': 'csv' }, '⬇ as-built CSV'),
    el('a', { href: `${base}/recording.rrd`, download: `${info.id}.rrd`, 'data-download': 'rrd' }, '⬇ Rerun recording (.rrd)'),
    el('a', { href: `${base}/export.tar.gz`, download: `${info.id}.tar.gz`, 'data-download': 'export' }, '⬇ whole session (.tar.gz)'),
  );
  state.events = events;
  $('alarms').replaceChildren(...events.filter((e) => e.kind !== 'start').map((e) => {
    const alarm = e.kind === 'alarm';
    const to = alarm ? (/→ (\w+)/.exec(e.message) || [])[1] : null;
    const icon = !alarm ? '•' : to === 'stop' ? '✖' : to === 'caution' ? '⚠' : '✓';
    return el('li', {}, el('button', {
      type: 'button', 'data-kind': e.kind, 'data-level': to,
      onclick: () => jumpTo(e),
    }, `${icon} ${(e.time - state.start).toFixed(1)} s (${clock(e.time)}) — ${e.message}`));
  }));
  await seek(0);
}

async function start() {
  const sessions = await getJson('/api/sessions');
  const list = $('sessions');
  if (!sessions.length) list.append(el('li', {}, 'no recorded sessions'));
  for (const s of sessions) {
    const duration = (s.end_time ?? Date.now() / 1000) - s.start_time;
    list.append(el('li', {}, el('button', { type: 'button', 'data-id': s.id, 'aria-pressed': 'false', onclick: () => select(s) },
      el('b', {}, s.id), el('br'), `${new Date(s.start_time * 1000).toLocaleString()} · ${duration.toFixed(0)} s · ${s.state}`, el('br'),
      el('small', {}, s.state === 'unreadable' ? `unreadable: ${s.reason ?? 'session.json'}` : `${s.source} · ${s.counts ? s.counts.fixes : '?'} Fixes`))));
  }
  const wanted = new URLSearchParams(location.search).get('session');
  const pick = sessions.find((s) => s.id === wanted);
  if (pick) await select(pick);
  state.ready = true;
}

start();
