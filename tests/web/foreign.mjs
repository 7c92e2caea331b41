// A foreign page against a server with no tokens (the cab's own loopback), in a real browser:
// DNS rebinding — a name of the attacker's made to resolve to the server's address
// (Chromium's --host-resolver-rules plays the attacker's DNS) — is refused, so the page never
// loads the views or reads the API; and a page of another origin cannot open the server's
// WebSocket, which the browser's same-origin rule would not stop.

import { args, check, run, sleep } from './lib.mjs';

const { base } = args();
const port = new URL(base).port;

run(async (browser) => {
  const page = await browser.context.newPage();
  page.on('pageerror', (e) => browser.errors.push(`foreign: page error: ${e.message}`));

  // The same server under the attacker's name: refused before any view or data is served.
  const rebound = `http://rebind.evil.example:${port}`;
  const response = await page.goto(`${rebound}/`);
  check(response.status() === 421, 'a request under a foreign host name is refused (421)', `HTTP ${response.status()}`);
  const body = await page.textContent('body');
  check(/does not answer to that name/.test(body) && !(await page.$('[data-part="value"]')), 'the refused page says why and shows no view', body.slice(0, 120));
  const api = await page.evaluate(async () => {
    const r = await fetch('/api/status');
    return r.status;
  });
  check(api === 421, 'the rebound page cannot read the API either', `HTTP ${api}`);

  // A page of another origin opens the server's WebSocket directly.
  await page.route('http://foreign.example/**', (route) =>
    route.fulfill({ status: 200, contentType: 'text/html', body: '<!doctype html><title>foreign</title><p>foreign page</p>' }));
  await page.goto('http://foreign.example/');
  const ws = base.replace(/^http/, 'ws') + '/api/stream';
  const outcome = await page.evaluate((url) => new Promise((resolve) => {
    const socket = new WebSocket(url);
    const done = (what) => { try { socket.close(); } catch (e) { /* closed */ } resolve(what); };
    socket.onmessage = () => done('message');
    socket.onerror = () => done('error');
    socket.onclose = () => done('closed');
    setTimeout(() => done('timeout'), 8000);
  }), ws);
  check(outcome === 'error' || outcome === 'closed', 'a foreign page cannot open the stream (the Origin check)', outcome);

  // The server's own page still can.
  await page.goto(`${base}/`);
  const own = await page.evaluate((url) => new Promise((resolve) => {
    const socket = new WebSocket(url);
    socket.onmessage = () => { socket.close(); resolve('message'); };
    socket.onerror = () => resolve('error');
    setTimeout(() => resolve('timeout'), 15000);
  }), ws);
  check(own === 'message', 'the server\'s own page opens the stream', own);
  await sleep(100);
  await page.close();
}, ['--host-resolver-rules=MAP rebind.evil.example 127.0.0.1']);
