// The operator page (/): the live stream into the operator view, /api/status polled for health
// and the stale limit, /api/design for the drawings (again when the design is switched).

import { AlarmSound } from './alarm.js';
import { OperatorView } from './operator-view.js';
import { LiveStream } from './stream.js';
import { getJson } from './util.js';

const audio = new AlarmSound();
const view = new OperatorView(document.getElementById('operator'), { mode: 'live', audio });
window.digsight = { operator: view.state, audio: audio.state, view };

let designName = null;
async function loadDesign() {
  try {
    const d = await getJson('/api/design');
    if (d.design && d.design.name !== designName) {
      designName = d.design.name;
      view.setDesign(d.design);
    }
  } catch (e) {
    /* shown by health: no design */
  }
}

async function pollStatus() {
  try {
    view.setStatus(await getJson('/api/status'));
  } catch (e) {
    view.setStatus(null);
  }
}

await Promise.all([loadDesign(), pollStatus()]);
new LiveStream(document.body.dataset.stream || '/api/stream', {
  onFix: (fix, at, clock) => {
    if (fix.design && fix.design.name !== designName) loadDesign();
    view.showFix(fix, at, clock);
  },
  onState: (state, retry) => view.setConnection(state, retry),
}).start();
setInterval(pollStatus, 1000);
