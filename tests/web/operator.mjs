// The operator view against the real server (a looped frame folder at 10 Hz, a gas main placed
// near the bucket's path, the 250 ms stale limit): the number shown is the Fix received; the
// tooth selector; the alarm shows and sounds when the clearance falls below the caution level,
// and mute silences it; the client's own staleness check (the stream frozen, the socket still
// open) says NO GUIDANCE within 500 ms; a dropped connection says so and reconnects by itself;
// touch targets; night palette; screenshots at tablet and desktop sizes.

import { args, check, getJson, open, run, shot, signedCm, sleep } from './lib.mjs';

const { base, shots } = args();

/** What the page shows, read in one go. */
function shown(page) {
  return page.evaluate(() => {
    const op = document.querySelector('.op');
    const q = (p) => op.querySelector(`[data-part="${p}"]`);
    return {
      guidance: op.dataset.guidance,
      frame: op.dataset.frame === undefined ? null : Number(op.dataset.frame),
      tooth: window.digsight.operator.tooth,
      value: q('value').textContent,
      label: q('label').textContent.trim(),
      sigma: q('sigma').textContent,
      level: q('utility').dataset.level,
      levelText: q('utility').textContent,
      audio: { ...window.digsight.audio },
    };
  });
}

/** The guided Fix of that frame among those the page received on its stream. */
function received(list, frame) {
  for (let i = list.length - 1; i >= 0; i--) {
    const f = list[i].fix;
    if (f.frame === frame && f.status !== 'no_fix' && f.teeth) return list[i];
  }
  return null;
}

async function compareNumbers(page, list, times, what) {
  let matched = 0;
  const details = [];
  for (let i = 0; i < times; i++) {
    const s = await shown(page);
    if (s.guidance !== 'none' && s.frame !== null) {
      let r = received(list, s.frame);
      if (!r) {
        await sleep(100); // the browser's report of the frame may trail the page's drawing of it
        r = received(list, s.frame);
      }
      const c = r && r.fix.cut_fill.find((x) => x.tooth === s.tooth);
      const want = c ? signedCm(c.delta_m) : '(no such Fix received)';
      const got = s.value.replace('−', '-');
      const label = c ? { CUT: 'CUT', FILL: 'FILL', ON_GRADE: 'ON GRADE' }[c.label] : '?';
      const ok = got === want && s.label.endsWith(label) && s.sigma.includes((Math.round(c.sigma_m * 1000) / 10).toFixed(1));
      if (ok) matched += 1;
      details.push(`frame ${s.frame} ${s.tooth}: shown ${got} cm ${s.label} ${s.sigma}, Fix Δ ${c ? c.delta_m.toFixed(4) : '?'} m → ${want}${ok ? '' : ' MISMATCH'}`);
      if (!ok) check(false, `${what}: the number shown equals the Fix`, details[details.length - 1]);
    }
    await sleep(170);
  }
  for (const d of details.slice(0, 4)) console.log(`     ${d}`);
  return { matched, samples: details.length };
}

run(async (browser) => {
  const status = await getJson(base, '/api/status');
  const limitMs = status.max_fix_age_s * 1000;
  console.log(`server: ${status.pipeline.source}, stale limit ${limitMs} ms`);

  // ---- landscape tablet: the number is the Fix's ----
  const { page, received: list } = await open(browser, `${base}/`, { width: 1280, height: 800, name: 'landscape' });
  await page.waitForFunction(() => window.digsight && window.digsight.operator.guidance !== 'none', null, { timeout: 20000 });
  const centre = await compareNumbers(page, list, 6, 'centre tooth');
  check(centre.matched >= 3 && centre.matched === centre.samples, 'the operator view shows the Fix received (centre tooth)', `${centre.matched} of ${centre.samples} samples`);

  // touch targets
  const small = await page.evaluate(() => [...document.querySelectorAll('button')]
    .filter((b) => b.offsetParent !== null)
    .map((b) => ({ t: b.textContent.trim(), r: b.getBoundingClientRect() }))
    .filter(({ r }) => r.width < 48 || r.height < 48)
    .map(({ t, r }) => `${t} ${r.width.toFixed(0)}×${r.height.toFixed(0)}`));
  check(small.length === 0, 'every button is at least 48×48 px', small.join(', '));

  // the tooth selector (a tap)
  await page.tap('[data-tooth="left"]');
  await page.waitForFunction(() => window.digsight.operator.tooth === 'left');
  await sleep(300);
  const left = await compareNumbers(page, list, 4, 'left tooth');
  check(left.matched >= 2 && left.matched === left.samples, 'after choosing the left tooth the number is the left tooth\'s', `${left.matched} of ${left.samples}`);
  await page.tap('[data-tooth="centre"]');
  await shot(page, shots, 'operator-1280x800');

  // ---- the alarm: shows and sounds when the clearance falls below the caution level ----
  // Watch what the page shows every 40 ms until the alarm sounds.
  const seen = [];
  const t0 = Date.now();
  let sounding = null;
  let clearBefore = false;
  while (Date.now() - t0 < 20000) {
    const s = await shown(page);
    seen.push(s);
    if (s.guidance !== 'none' && s.level === 'clear' && !s.audio.playing) clearBefore = true;
    if (clearBefore && s.guidance !== 'none' && s.level !== 'clear' && s.audio.playing) {
      sounding = s;
      break;
    }
    await sleep(40);
  }
  console.log(`     ${seen.length} samples: ${seen.filter((s) => s.guidance !== 'none' && s.level === 'clear').length} clear, ${seen.filter((s) => s.guidance !== 'none' && s.level && s.level !== 'clear').length} alarm, ${seen.filter((s) => s.guidance === 'none').length} no guidance`);
  check(clearBefore, 'while the utility is clear, the view says CLEAR and no sound plays');
  check(!!sounding, 'the alarm shows and sounds when the clearance falls below the caution level',
    sounding ? `frame ${sounding.frame}: "${sounding.levelText}", Web Audio ${sounding.audio.contextState}, playing ${sounding.audio.playing}` : 'never');
  if (sounding) {
    const r = received(list, sounding.frame);
    const u = r && r.fix.utilities[0];
    check(!!u && u.level === sounding.level && u.level !== 'clear' && u.clearance_m < u.required_m + 1.0,
      'the level shown is the Fix\'s, with the clearance below the caution level',
      u ? `${u.name}: clearance ${u.clearance_m.toFixed(3)} m, required ${u.required_m} m, level ${u.level}` : 'no Fix');
    check(/CAUTION|STOP/.test(sounding.levelText) && /clearance \d+\.\d\d m/.test(sounding.levelText), 'the alarm is said in words with the clearance in metres', sounding.levelText);
    await shot(page, shots, 'operator-alarm-1280x800');
    await page.tap('[data-part="mute"]');
    const muted = await page.evaluate(() => ({ ...window.digsight.audio }));
    check(muted.muted && !muted.playing, 'mute silences the alarm', JSON.stringify(muted));
    await page.tap('[data-part="mute"]');
  }

  // ---- night palette ----
  await page.tap('[data-part="night"]');
  check(await page.evaluate(() => document.documentElement.dataset.palette === 'night'), 'the night palette is switched on');
  await page.waitForFunction(() => window.digsight.operator.guidance !== 'none', null, { timeout: 10000 });
  await shot(page, shots, 'operator-night-1280x800');
  await page.tap('[data-part="night"]');

  // ---- portrait tablet and desktop ----
  for (const [w, h] of [[800, 1280], [1920, 1080]]) {
    const { page: p, received: l } = await open(browser, `${base}/`, { width: w, height: h, name: `${w}x${h}` });
    await p.waitForFunction(() => window.digsight && window.digsight.operator.guidance !== 'none', null, { timeout: 20000 });
    const n = await compareNumbers(p, l, 2, `${w}×${h}`);
    check(n.matched === n.samples && n.samples > 0, `at ${w}×${h} the number is the Fix's`, `${n.matched} of ${n.samples}`);
    const overflow = await p.evaluate(() => document.documentElement.scrollWidth > innerWidth + 1);
    check(!overflow, `at ${w}×${h} nothing runs off the side`);
    await shot(p, shots, `operator-${w}x${h}`);
    await p.close();
  }

  // ---- the client's own check: the stream goes silent, the socket stays open ----
  const frozen = await browser.context.newPage();
  frozen.on('console', (m) => m.type() === 'error' && browser.errors.push(`frozen: console error: ${m.text()}`));
  frozen.on('pageerror', (e) => browser.errors.push(`frozen: page error: ${e.message}`));
  let freeze = false;
  let lastForwarded = null;
  let connections = 0;
  let dropNow = null;
  await frozen.routeWebSocket(/\/api\/stream/, (ws) => {
    connections += 1;
    const server = ws.connectToServer();
    server.onMessage((m) => {
      if (freeze) return;
      try {
        const v = JSON.parse(m);
        if (v.status && v.status !== 'no_fix') lastForwarded = Date.now();
      } catch (e) { /* */ }
      ws.send(m);
    });
    dropNow = () => ws.close({ code: 1000, reason: 'test drops the connection' });
  });
  await frozen.goto(`${base}/`);
  await frozen.waitForFunction(() => window.digsight && window.digsight.operator.guidance !== 'none', null, { timeout: 20000 });
  await sleep(300);
  await frozen.waitForFunction(() => window.digsight.operator.guidance !== 'none', null, { timeout: 10000 });
  freeze = true;
  const frozeAt = Date.now();
  await frozen.waitForFunction(() => window.digsight.operator.guidance === 'none', null, { timeout: 5000, polling: 10 });
  const st = await frozen.evaluate(() => ({ since: window.digsight.operator.noGuidanceSinceEpochMs, reasons: window.digsight.operator.reasons, value: document.querySelector('[data-part="value"]').textContent, visible: getComputedStyle(document.querySelector('.op-noguidance')).display }));
  const after = st.since - lastForwarded;
  console.log(`     stream frozen ${frozeAt - lastForwarded} ms after the last Fix; NO GUIDANCE ${after} ms after it (${st.reasons.map((r) => r.message).join('; ')})`);
  check(after < 500 && after >= 0, 'the stream silent (socket open): NO GUIDANCE within 500 ms of the last Fix, measured on the client', `${after} ms`);
  check(st.value === '' && st.visible === 'flex' && st.reasons.some((r) => r.code === 'stale'), 'no number is left on the view, and the reason is said', JSON.stringify(st.reasons));
  await shot(frozen, shots, 'operator-no-guidance-stale-1280x800');

  // ---- the connection dropped: says so, reconnects by itself ----
  freeze = false;
  await frozen.waitForFunction(() => window.digsight.operator.guidance !== 'none', null, { timeout: 10000 });
  dropNow();
  await frozen.waitForFunction(() => window.digsight.operator.reasons.some((r) => r.code === 'disconnected'), null, { timeout: 5000, polling: 10 });
  const dropped = await frozen.evaluate(() => document.querySelector('[data-part="status"]').textContent);
  check(/NO GUIDANCE/.test(dropped) && /DISCONNECTED/.test(dropped), 'a dropped connection says NO GUIDANCE and DISCONNECTED', dropped);
  await shot(frozen, shots, 'operator-disconnected-1280x800');
  await frozen.waitForFunction(() => window.digsight.operator.guidance !== 'none', null, { timeout: 10000 });
  check(connections >= 2, 'the view reconnected by itself and shows guidance again', `${connections} connections`);
  await frozen.close();

  // ---- the network delays every message 600 ms: Fixes keep coming, each stamped fresh when
  // sent; only the server's clock, learnt over the stream, shows how old they are ----
  const late = await browser.context.newPage();
  late.on('console', (m) => m.type() === 'error' && browser.errors.push(`late: console error: ${m.text()}`));
  late.on('pageerror', (e) => browser.errors.push(`late: page error: ${e.message}`));
  let delayMs = 0;
  let lastDue = 0;
  let delivered = 0;
  await late.routeWebSocket(/\/api\/stream/, (ws) => {
    const server = ws.connectToServer();
    server.onMessage((m) => {
      // In order, as a congested link delivers them.
      const due = Math.max(Date.now() + delayMs, lastDue);
      lastDue = due;
      setTimeout(() => {
        ws.send(m);
        if (!m.includes('"pong"')) delivered += 1;
      }, due - Date.now());
    });
  });
  await late.goto(`${base}/`);
  await late.waitForFunction(() => window.digsight && window.digsight.operator.guidance !== 'none', null, { timeout: 20000 });
  await sleep(2500); // a pong or two: the server's clock is known
  delayMs = 600;
  const delayedAt = Date.now();
  await late.waitForFunction(() => window.digsight.operator.guidance === 'none', null, { timeout: 5000, polling: 10 });
  const deliveredBefore = delivered;
  let guidedSamples = 0;
  let reasons = [];
  for (let i = 0; i < 25; i += 1) {
    await sleep(100);
    const s = await late.evaluate(() => ({ g: window.digsight.operator.guidance, r: window.digsight.operator.reasons }));
    if (s.g !== 'none') guidedSamples += 1;
    reasons = s.r;
  }
  const arrived = delivered - deliveredBefore;
  console.log(`     delay on at +0 ms; over the next 2.5 s ${arrived} Fixes and notices arrived 600 ms late (2 in flight at a time: the page acknowledges each); guidance shown in ${guidedSamples} of 25 samples (${reasons.map((r) => r.message).join('; ')})`);
  check(guidedSamples === 0 && arrived >= 5, 'Fixes arriving 600 ms late (limit 250 ms) keep NO GUIDANCE up, though each looks fresh by its age_s', `${guidedSamples} samples showed guidance, ${arrived} arrived`);
  check(reasons.some((r) => r.code === 'stale'), 'the reason is stale', JSON.stringify(reasons));
  await shot(late, shots, 'operator-no-guidance-late-network-1280x800');
  delayMs = 0;
  await late.waitForFunction(() => window.digsight.operator.guidance !== 'none', null, { timeout: 10000 });
  check(true, 'guidance returns by itself when the delay ends', `${Date.now() - delayedAt} ms after the delay began`);
  await late.close();
  await page.close();
});
