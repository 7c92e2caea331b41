// The review view against a real recorded session: the list of sessions; scrubbing the
// timeline (a click on it, and a value set on it) shows the Fix recorded at that moment; play
// and pause; the alarm list jumps to its moment; the downloads answer. Screenshots.

import { args, check, getJson, open, run, shot, signedCm, sleep } from './lib.mjs';

const { base, shots } = args();

/** The recorded Fix the view must show at `t` s into the session: the last at or before it. */
function expectedAt(all, start, t) {
  let best = null;
  for (const f of all) if (f.time - start <= t + 1e-9) best = f;
  return best;
}

async function shownNow(page) {
  return page.evaluate(() => ({
    frame: window.digsight.operator.frame,
    guidance: window.digsight.operator.guidance,
    value: document.querySelector('#operator [data-part="value"]').textContent.replace('−', '-'),
    level: document.querySelector('#operator [data-part="utility"]').dataset.level,
    shown: window.digsight.review.shown,
    position: window.digsight.review.position,
    slider: document.querySelector('#timeline').valueAsNumber,
    seeks: window.digsight.review.seeks,
  }));
}

async function scrubbed(page, before) {
  await page.waitForFunction((n) => window.digsight.review.seeks > n, before, { timeout: 5000 });
  return shownNow(page);
}

function compare(all, start, s, what) {
  const want = expectedAt(all, start, s.slider);
  const c = want && want.cut_fill && want.cut_fill.find((x) => x.tooth === 'centre');
  const ok = want && want.teeth && c
    ? s.shown.frame === want.frame && s.value === signedCm(c.delta_m)
    : s.guidance === 'none';
  check(ok, `${what}: the view shows the Fix recorded at that time`,
    `timeline at ${s.slider.toFixed(2)} s → recorded frame ${want ? want.frame : '-'} (Δ ${c ? signedCm(c.delta_m) : '-'} cm); shown frame ${s.shown && s.shown.frame}, ${s.value || 'NO GUIDANCE'} cm`);
}

run(async (browser) => {
  const sessions = await getJson(base, '/api/sessions');
  check(sessions.length >= 1, 'the server lists its recorded session', sessions.map((s) => s.id).join(', '));
  const id = sessions[0].id;
  const all = await getJson(base, `/api/sessions/${id}/fixes`);
  console.log(`     session ${id}: ${all.count} Fixes over ${(all.end - all.start).toFixed(2)} s`);

  const { page } = await open(browser, `${base}/review/`, { width: 1920, height: 1080, name: 'review' });
  await page.waitForFunction(() => window.digsight && window.digsight.review.ready !== undefined || document.querySelectorAll('#sessions button').length > 0, null, { timeout: 10000 });
  const listed = await page.$$eval('#sessions button', (bs) => bs.map((b) => b.dataset.id));
  check(listed.includes(id), 'the review view lists the session');
  await page.click(`#sessions button[data-id="${id}"]`);
  await page.waitForFunction(() => window.digsight.review.seeks >= 1, null, { timeout: 10000 });

  // scrubbing: clicks on the timeline
  const box = await page.locator('#timeline').boundingBox();
  for (const at of [0.3, 0.75]) {
    const before = (await shownNow(page)).seeks;
    await page.mouse.click(box.x + box.width * at, box.y + box.height / 2);
    const s = await scrubbed(page, before);
    compare(all.fixes, all.start, s, `a click at ${Math.round(at * 100)} % of the timeline`);
  }
  // and exactly at a recorded Fix with teeth in the middle of the session
  const guided = all.fixes.filter((f) => f.teeth && f.cut_fill.length);
  const mid = guided[Math.floor(guided.length / 2)];
  {
    const before = (await shownNow(page)).seeks;
    await page.locator('#timeline').fill(String(mid.time - all.start + 0.001));
    const s = await scrubbed(page, before);
    compare(all.fixes, all.start, s, `the timeline set to frame ${mid.frame}'s time`);
    check(s.shown.frame === mid.frame, 'it is that very frame', `frame ${s.shown.frame}`);
  }
  await shot(page, shots, 'review-1920x1080');

  // play at 2× from 0.5 s, and pause
  {
    const before = (await shownNow(page)).seeks;
    await page.locator('#timeline').fill('0.5');
    await scrubbed(page, before);
  }
  await page.selectOption('#speed', '2');
  const p0 = (await shownNow(page)).position;
  await page.click('#play');
  await sleep(800);
  const playing = await page.evaluate(() => window.digsight.review.playing);
  await page.click('#play');
  const p1 = await shownNow(page);
  await sleep(400);
  const p2 = await shownNow(page);
  check(playing && p1.position > p0 + 0.8, 'play advances the timeline (2×)', `${p0.toFixed(2)} s → ${p1.position.toFixed(2)} s in 0.8 s`);
  check(Math.abs(p2.position - p1.position) < 1e-9 && !(await page.evaluate(() => window.digsight.review.playing)), 'pause holds it', `${p1.position.toFixed(2)} s, 0.4 s later ${p2.position.toFixed(2)} s`);
  compare(all.fixes, all.start, { ...p2, slider: p2.shown.position }, 'paused after play');

  // the alarm list jumps to its moment
  const alarms = await page.$$eval('#alarms button[data-kind="alarm"]', (bs) => bs.map((b) => ({ text: b.textContent, level: b.dataset.level })));
  if (check(alarms.length > 0, 'the alarm list has the session\'s alarm changes', alarms.map((a) => a.text).join(' | '))) {
    const index = Math.max(0, alarms.findIndex((a) => a.level !== 'clear'));
    const target = alarms[index];
    const frame = Number(/\(frame (\d+)\)/.exec(target.text)[1]);
    const before = (await shownNow(page)).seeks;
    await page.locator('#alarms button[data-kind="alarm"]').nth(index).click();
    const s = await scrubbed(page, before);
    check(s.shown.frame === frame && s.level === target.level, 'selecting an alarm shows its moment: that frame and that level',
      `alarm "${target.text}" → shown frame ${s.shown.frame}, level ${s.level}`);
    await shot(page, shots, 'review-alarm-1920x1080');
  }

  // downloads
  const links = await page.$$eval('#downloads a', (as) => as.map((a) => ({ kind: a.dataset.download, href: a.getAttribute('href') })));
  for (const l of links) {
    const r = await fetch(base + l.href);
    const body = Buffer.from(await r.arrayBuffer());
    const ok = r.status === 200 && (l.kind !== 'csv' || body.toString().startsWith('time,frame,status'))
      && (l.kind !== 'export' || (body[0] === 0x1f && body[1] === 0x8b));
    check(ok, `the ${l.kind} download answers`, `${l.href}: HTTP ${r.status}, ${body.length} bytes`);
  }
  check(links.length === 3, 'CSV, .rrd and the whole session can be downloaded');

  await page.setViewportSize({ width: 1280, height: 800 });
  await sleep(300);
  await shot(page, shots, 'review-1280x800');
  await page.close();
});
