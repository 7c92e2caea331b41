// The live WebSocket of Fixes, reconnecting by itself (back-off 0.25 s doubling to 4 s), and the
// replay WebSocket of a recorded session. Both hand each parsed Fix to `onFix` with the time it
// was received (performance.now(), ms).

export class LiveStream {
  /**
   * @param {string} path e.g. '/api/stream'
   * @param {{onFix: Function, onState: Function}} handlers onState(state, detail):
   *   'connecting', 'open', 'disconnected' (detail: the retry delay, ms)
   */
  constructor(path, { onFix, onState }) {
    this.path = path;
    this.onFix = onFix;
    this.onState = onState || (() => {});
    this.delay = 250;
    this.ws = null;
    this.stopped = false;
    this.reconnects = 0;
    this.timer = null;
  }

  url() {
    const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
    return `${scheme}://${location.host}${this.path}`;
  }

  start() {
    this.stopped = false;
    this.connect();
    return this;
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    if (this.ws) this.ws.close();
  }

  connect() {
    this.onState('connecting');
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch (e) {
      this.retry();
      return;
    }
    this.ws = ws;
    ws.onopen = () => {
      this.delay = 250;
      this.onState('open');
    };
    ws.onmessage = (e) => {
      const at = performance.now();
      let fix;
      try {
        fix = JSON.parse(e.data);
      } catch (err) {
        return;
      }
      this.onFix(fix, at);
    };
    ws.onerror = () => {}; // onclose follows; the state says it
    ws.onclose = () => {
      if (this.ws === ws) this.ws = null;
      if (!this.stopped) this.retry();
    };
  }

  retry() {
    const wait = this.delay;
    this.delay = Math.min(this.delay * 2, 4000);
    this.reconnects += 1;
    this.onState('disconnected', wait);
    clearTimeout(this.timer);
    this.timer = setTimeout(() => this.connect(), wait);
  }
}

/** A recorded session's Fixes, paced by the server (`speed`), from `from` s into the session. */
export class ReplayStream {
  constructor(id, { from = 0, speed = 1, onFix, onEnd }) {
    const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
    const q = `speed=${encodeURIComponent(speed)}&from=${encodeURIComponent(Math.max(0, from))}`;
    this.ws = new WebSocket(`${scheme}://${location.host}/api/sessions/${encodeURIComponent(id)}/replay?${q}`);
    this.closedByUs = false;
    this.ws.onmessage = (e) => {
      try {
        onFix(JSON.parse(e.data), performance.now());
      } catch (err) {
        /* not a Fix */
      }
    };
    this.ws.onerror = () => {};
    this.ws.onclose = () => {
      if (!this.closedByUs && onEnd) onEnd();
    };
  }

  close() {
    this.closedByUs = true;
    this.ws.close();
  }
}
