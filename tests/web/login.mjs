// Access in the browser (README, "Access"), against a server started with a viewer and an
// operator token: a view opened without a token goes to the login page; a wrong token is refused
// there with the reason; the viewer token logs in, the browser goes back to the view it asked
// for, and that view's WebSocket stream runs on the cookie alone (a WebSocket cannot carry a
// header); the cookie holds a login id, never the token, and is invisible to scripts; a login
// goes back only to a view of this server, whatever `next` a link carries. The token comes in
// DIGSIGHT_TEST_VIEWER_TOKEN.

import { args, check, run, shot, sleep } from './lib.mjs';

const { base, shots } = args();
const token = process.env.DIGSIGHT_TEST_VIEWER_TOKEN;
if (!token) throw new Error('DIGSIGHT_TEST_VIEWER_TOKEN is not set');

run(async (browser) => {
  const page = await browser.context.newPage();
  page.on('console', (m) => {
    // The refused login is a 401 the page reports itself; the browser logs the status too.
    if (m.type() === 'error' && !/401/.test(m.text())) browser.errors.push(`login: console error: ${m.text()}`);
  });
  page.on('pageerror', (e) => browser.errors.push(`login: page error: ${e.message}`));

  await page.goto(`${base}/supervisor/`);
  const at = new URL(page.url());
  check(at.pathname === '/login/' && at.searchParams.get('next') === '/supervisor/', 'a view opened without a token goes to the login page, and says where it came from', page.url());

  await page.fill('#token', 'not-the-viewer-token-0000');
  await page.click('button[type="submit"]');
  await page.waitForSelector('#login-error:not([hidden])', { timeout: 5000 });
  const refused = await page.textContent('#login-error');
  check(/not valid/.test(refused) && new URL(page.url()).pathname === '/login/', 'a wrong token is refused on the page, with the reason', refused);
  await shot(page, shots, 'login-refused-1280x800');

  await page.fill('#token', token);
  await Promise.all([page.waitForURL(`${base}/supervisor/`, { timeout: 10000 }), page.click('button[type="submit"]')]);
  check(true, 'the viewer token logs in and the browser goes back to the supervisor view');
  const cookies = await browser.context.cookies(base);
  const c = cookies.find((x) => x.name === 'digsight_login');
  check(c && c.httpOnly && c.sameSite === 'Strict', 'the cookie is HttpOnly and SameSite=Strict', JSON.stringify(c && { httpOnly: c.httpOnly, sameSite: c.sameSite }));
  check(c && /^[0-9a-f]{64}$/.test(c.value) && !cookies.some((x) => x.value.includes(token)), 'the cookie holds a random login id, never the token (other ports of the host receive it too)');
  check(!(await page.evaluate(() => document.cookie)).includes('digsight_login'), 'scripts on the page cannot read it');

  // The operator view: its stream (WebSocket) runs on the cookie.
  await page.goto(`${base}/`);
  // The value read in the same turn as the state that shows it (a loaded machine can turn the
  // view to NO GUIDANCE between two reads).
  const shown = await page.waitForFunction(() => {
    const s = window.digsight && window.digsight.operator;
    return s && s.guidance !== 'none' ? s.valueCm : null;
  }, null, { timeout: 20000 });
  const value = await shown.jsonValue();
  check(/\d/.test(value), 'the operator view shows guidance from a stream opened on the cookie', `${value} cm`);
  await shot(page, shots, 'login-then-operator-1280x800');

  // A link's `next` that browsers would turn into another site (they drop tabs and newlines):
  // the form and the QR link both stay on this server.
  for (const next of ['/%09/evil.example/', '/%0a/evil.example/', '//evil.example/', 'https://evil.example/', '/%5Cevil.example']) {
    await page.goto(`${base}/login/?next=${next}`);
    await page.fill('#token', token);
    await Promise.all([page.waitForURL((u) => u.pathname === '/', { timeout: 10000 }), page.click('button[type="submit"]')]);
    check(new URL(page.url()).origin === base, `the login form with next=${next} stays on this server`, page.url());
    await page.goto(`${base}/api/login?token=${encodeURIComponent(token)}&next=${next}`);
    check(new URL(page.url()).origin === base && new URL(page.url()).pathname === '/', `the login link with next=${next} lands on the operator view`, page.url());
  }

  // Logging out: the next view asks for the token again. From the login page, which holds no
  // stream: a view's live stream would try to reconnect once the login ends, and the browser
  // logs that refused handshake as a console error (a race with the next navigation).
  await page.goto(`${base}/login/`);
  await page.evaluate(() => fetch('/api/logout', { method: 'POST' }));
  await sleep(100);
  await page.goto(`${base}/review/`);
  check(new URL(page.url()).pathname === '/login/', 'after logging out a view asks for the token again', page.url());
  await page.close();
});
