// The live WebSocket of Fixes, reconnecting by itself (back-off 0.25 s doubling to 4 s), and the
// replay WebSocket of a recorded session. Both hand each parsed Fix to `onFix` with the time it
// was received (performance.now(), ms); the live one also with its ServerClock.

/** Messages the server may have in flight to this page before it waits for an ack. */
const ACK_WINDOW = 2;
/**
 * With no Fix or notice for this long on an open socket (the server sends one at least every
 * 200 ms), the connection is given up and made anew: a link that died without closing, or a
 * stream stuck on lost acks, heals itself instead of waiting minutes for TCP.
 */
const SILENCE_MS = 3000;
/** How often the live stream asks the server for its clock, and checks for silence. */
const PING_MS = 1000;
/** A clock sample is trusted this long (s): the two clocks drift apart by only ppm. */
const SAMPLE_LIFE_S = 60;

/**
 * The server's clock as seen from this tablet, learnt over the stream's own WebSocket the way
 * NTP does it: a ping carries our time t0, the pong the server's time S; with t3 our time at
 * the pong, the offset is S − (t0 + t3) / 2, good to ± (t3 − t0) / 2. The tightest sample of
 * the last minute is used. With it a Fix's age is measured from its capture time, so the time
 * it waited in a congested network's buffers counts — which `age_s`, stamped when the server
 * sent it, cannot see.
 */
export class ServerClock {
  constructor() {
    this.samples = [];
  }

  static localS() {
    return (performance.timeOrigin + performance.now()) / 1000;
  }

  ping() {
    return JSON.stringify({ ping: ServerClock.localS() });
  }

  /** A pong from the server; false if the message is not one. */
  pong(message) {
    if (!message || typeof message.pong !== 'number' || typeof message.server_time !== 'number') return false;
    const t3 = ServerClock.localS();
    const t0 = message.pong;
    if (!(t3 >= t0)) return true;
    this.samples.push({ at: t3, offset: message.server_time - (t0 + t3) / 2, halfRtt: (t3 - t0) / 2 });
    this.samples = this.samples.filter((x) => t3 - x.at < SAMPLE_LIFE_S);
    return true;
  }

  best() {
    const now = ServerClock.localS();
    let best = null;
    for (const x of this.samples) {
      if (now - x.at < SAMPLE_LIFE_S && (!best || x.halfRtt < best.halfRtt)) best = x;
    }
    return best;
  }

  /** The most a Fix captured at `time` (server clock, s) can be aged now (s); null before a pong. */
  ageOf(time) {
    const b = this.best();
    if (!b || typeof time !== 'number') return null;
    return ServerClock.localS() + b.offset - time + b.halfRtt;
  }
}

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
    this.clock = new ServerClock();
    this.pinger = null;
  }

  url() {
    const scheme = location.protocol === 'https:' ? 'wss' : 'ws';
    // Flow control: the server keeps at most ACK_WINDOW messages unacknowledged, so a busy
    // tablet skips Fixes rather than reading old ones out of its buffers.
    const sep = this.path.includes('?') ? '&' : '?';
    return `${scheme}://${location.host}${this.path}${sep}ack=${ACK_WINDOW}`;
  }

  start() {
    this.stopped = false;
    this.connect();
    return this;
  }

  stop() {
    this.stopped = true;
    clearTimeout(this.timer);
    clearInterval(this.pinger);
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
      this.lastHeard = performance.now();
      const ping = () => {
        if (ws.readyState !== WebSocket.OPEN) return;
        if (performance.now() - this.lastHeard > SILENCE_MS) {
          this.abandon(ws);
          return;
        }
        ws.send(this.clock.ping());
      };
      ping();
      clearInterval(this.pinger);
      this.pinger = setInterval(ping, PING_MS);
    };
    ws.onmessage = (e) => {
      const at = performance.now();
      let fix;
      try {
        fix = JSON.parse(e.data);
      } catch (err) {
        return;
      }
      if (this.clock.pong(fix)) return;
      this.lastHeard = at;
      this.onFix(fix, at, this.clock);
      // Taken (and drawn): the next may come.
      if (typeof fix.sequence === 'number' && ws.readyState === WebSocket.OPEN) {
        ws.send(JSON.stringify({ ack: fix.sequence }));
      }
    };
    ws.onerror = () => {}; // onclose follows; the state says it
    ws.onclose = () => {
      clearInterval(this.pinger);
      if (this.ws === ws) this.ws = null;
      if (!this.stopped) this.retry();
    };
  }

  /** Gives up a connection that has gone silent, without waiting for its closing handshake. */
  abandon(ws) {
    ws.onclose = null;
    ws.onmessage = null;
    clearInterval(this.pinger);
    try {
      ws.close();
    } catch (e) {
      /* already closing */
    }
    if (this.ws === ws) this.ws = null;
    if (!this.stopped) this.retry();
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
