// The operator's tablet while viewers hold every WebSocket place the server gives them (the test
// opens them before this script runs, and checks that one more viewer is refused): logged in with
// the operator token, the operator view still gets its stream — the places kept for the
// operator's token — and shows guidance. The tokens come in DIGSIGHT_TEST_OPERATOR_TOKEN.

import { args, check, run, shot } from './lib.mjs';

const { base, shots } = args();
const token = process.env.DIGSIGHT_TEST_OPERATOR_TOKEN;
if (!token) throw new Error('DIGSIGHT_TEST_OPERATOR_TOKEN is not set');

run(async (browser) => {
  const page = await browser.context.newPage();
  page.on('pageerror', (e) => browser.errors.push(`lockout: page error: ${e.message}`));
  await page.goto(`${base}/login/?next=/`);
  await page.fill('#token', token);
  await Promise.all([page.waitForURL(`${base}/`, { timeout: 10000 }), page.click('button[type="submit"]')]);
  const cookies = await browser.context.cookies(base);
  check(cookies.some((c) => c.name === 'digsight_login'), 'the operator logs in on the tablet (a login cookie is set)');
  // The value read in the same turn as the state that shows it (a loaded machine can turn the
  // view to NO GUIDANCE between two reads).
  const shown = await page.waitForFunction(() => {
    const s = window.digsight && window.digsight.operator;
    return s && s.guidance !== 'none' ? s.valueCm : null;
  }, null, { timeout: 30000 });
  const value = await shown.jsonValue();
  check(/\d/.test(value), 'the operator view shows guidance while viewers hold every other place', `${value} cm`);
  await shot(page, shots, 'lockout-operator-1280x800');
  await page.close();
});
