// When the Fixes stop (a frame folder of 8 s played out at 10 Hz, the 250 ms stale limit), the operator
// view says NO GUIDANCE within 500 ms of the last Fix it received, with the reason, and no
// number is left anywhere on it.

import { args, check, getJson, open, run, shot, sleep } from './lib.mjs';

const { base, shots } = args();

run(async (browser) => {
  const { page, received } = await open(browser, `${base}/`, { width: 1280, height: 800, name: 'operator' });
  const first = await page.waitForFunction(() => window.digsight && window.digsight.operator.guidance !== 'none' && window.digsight.operator.frame, null, { timeout: 20000 });
  console.log(`     guidance shown at frame ${await first.jsonValue()}`);
  // Until the source has ended and the stream has said so.
  const t0 = Date.now();
  for (;;) {
    const s = await getJson(base, '/api/status');
    if (s.pipeline.state !== 'running') break;
    if (Date.now() - t0 > 30000) throw new Error('the frame folder did not end within 30 s');
    await sleep(100);
  }
  await page.waitForFunction(() => window.digsight.operator.guidance === 'none', null, { timeout: 5000, polling: 10 });
  await sleep(600); // and it stays so
  const guided = received.filter((r) => r.fix.status !== 'no_fix' && r.fix.teeth);
  const last = guided[guided.length - 1];
  const st = await page.evaluate(() => {
    const op = window.digsight.operator;
    // Every part of the view that shows a measured or design value (the headings are fixed text).
    const guidedParts = [...document.querySelectorAll('.op-guided [data-part], .op-guided[data-part]')]
      .map((e) => e.textContent).join(' ');
    const drawn = document.querySelectorAll('.op-guided svg *').length;
    return {
      since: op.noGuidanceSinceEpochMs, guidance: op.guidance, reasons: op.reasons, lastGuided: op.lastGuidedEpochMs,
      title: document.querySelector('.ng-title').textContent,
      overlay: getComputedStyle(document.querySelector('.op-noguidance')).display,
      digits: /\d/.test(guidedParts) || drawn > 0, drawn, status: document.querySelector('[data-part="status"]').textContent,
    };
  });
  const after = st.since - last.at;
  const firstNotice = received.find((r) => r.at > last.at && r.fix.status === 'no_fix');
  console.log(`     ${guided.length} guided Fixes received, the last of frame ${last.fix.frame} (age ${(last.fix.age_s * 1000).toFixed(0)} ms when sent)`);
  console.log(`     NO GUIDANCE shown ${after} ms after the last Fix arrived; the server's first no_fix ${firstNotice ? `${firstNotice.at - last.at} ms after it (${firstNotice.fix.reasons.map((r) => r.message).join('; ')})` : 'never'}`);
  console.log(`     on the page's own clock: the last Fix shown, then NO GUIDANCE ${st.since - st.lastGuided} ms later`);
  console.log(`     reasons shown: ${st.reasons.map((r) => `${r.code}: ${r.message}`).join(' | ')}`);
  check(st.guidance === 'none' && after >= 0 && after < 500, 'NO GUIDANCE within 500 ms of the last Fix', `${after} ms`);
  check(st.overlay === 'flex' && /NO GUIDANCE/.test(st.title) && /NO GUIDANCE/.test(st.status), 'the whole view says NO GUIDANCE', st.status);
  check(!st.digits, 'no number is left on the view: the number, tolerances, utility and drawings are emptied', `${st.drawn} SVG elements`);
  check(st.reasons.some((r) => r.code === 'stale'), 'the reason (stale) is said');
  await shot(page, shots, 'operator-no-guidance-1280x800');
  await page.close();
});
