// The supervisor view against the real server: it draws the alignment, the design's extents,
// the utilities with their labels and the machine where the Fix puts it; the as-built and the
// log fill in; two views at once both follow the stream (read-only). Screenshots.

import { args, check, getJson, open, run, shot, sleep } from './lib.mjs';

const { base, shots } = args();

function parsePoints(text) {
  return text.trim().split(/\s+/).map((p) => p.split(',').map(Number));
}

run(async (browser) => {
  const design = (await getJson(base, '/api/design')).design;
  const utilities = await getJson(base, '/api/utilities');
  const { page, received } = await open(browser, `${base}/supervisor/`, { width: 1920, height: 1080, name: 'supervisor' });
  const second = await open(browser, `${base}/supervisor/`, { width: 1280, height: 800, name: 'supervisor-2' });
  await page.waitForSelector('#machine', { timeout: 20000 });
  await sleep(1500); // a few Fixes of as-built
  const drawn = await page.evaluate(() => {
    const a = document.querySelector('#plan-alignment');
    const m = document.querySelector('#machine');
    const c = document.querySelector('#machine-centre');
    return {
      alignment: a && a.getAttribute('points'),
      edges: [...document.querySelectorAll('.plan-edge')].map((e) => e.dataset.name),
      utilities: [...document.querySelectorAll('.plan-utility-group')].map((g) => ({ name: g.dataset.name, level: g.dataset.level, label: g.textContent })),
      machine: m && { frame: Number(m.dataset.frame), x: Number(m.dataset.x), y: Number(m.dataset.y), heading: Number(m.dataset.headingDeg), cx: Number(c.getAttribute('cx')), cy: Number(c.getAttribute('cy')), arrow: !!document.querySelector('#machine-heading'), pin: !!document.querySelector('#machine-pin') },
      bins: document.querySelectorAll('.asbuilt-bin').length,
      log: [...document.querySelectorAll('#log li')].map((l) => l.textContent),
      figures: document.querySelector('#figures').textContent,
    };
  });
  const pts = drawn.alignment ? parsePoints(drawn.alignment) : [];
  check(pts.length === design.centreline.length && pts.length >= 2, 'the alignment is drawn (#plan-alignment)', `${pts.length} points of ${design.centreline.length}`);
  check(drawn.edges.length === design.edges.length, 'the design extents are drawn', drawn.edges.join(', '));
  const names = utilities.map((u) => u.name);
  check(names.every((n) => drawn.utilities.some((u) => u.name === n && u.label.includes(n) && /CLEAR|CAUTION|STOP/.test(u.label))),
    'every utility is drawn with a text label and its level', drawn.utilities.map((u) => `${u.label}`).join(' | '));

  // The machine where the Fix puts it: the plan's scale from the drawn alignment (north up).
  const m = drawn.machine;
  check(!!m && m.arrow && m.pin, 'the machine is drawn: teeth, pin and heading arrow');
  const fixOf = received.map((r) => r.fix).filter((f) => f.frame === m.frame && f.teeth).pop();
  if (check(!!fixOf, 'the machine drawn is of a Fix the view received', `frame ${m.frame}`)) {
    const [c0, c1] = [design.centreline[0], design.centreline[design.centreline.length - 1]];
    const [p0, p1] = [pts[0], pts[pts.length - 1]];
    const k = Math.hypot(p1[0] - p0[0], p1[1] - p0[1]) / Math.hypot(c1.x - c0.x, c1.y - c0.y);
    const [x, y] = fixOf.teeth.centre.position;
    const want = [p0[0] + (x - c0.x) * k, p0[1] - (y - c0.y) * k];
    const off = Math.hypot(want[0] - m.cx, want[1] - m.cy);
    check(off < 1.0, 'the centre tooth is drawn at the Fix\'s position', `drawn (${m.cx.toFixed(1)}, ${m.cy.toFixed(1)}), from the Fix (${want[0].toFixed(1)}, ${want[1].toFixed(1)}): ${off.toFixed(2)} units = ${(off / k * 100).toFixed(1)} cm; Fix (${x.toFixed(3)}, ${y.toFixed(3)}), heading ${m.heading}°`);
    check(Math.abs(m.x - x) < 0.001 && Math.abs(m.y - y) < 0.001, 'the machine\'s position is the Fix\'s', `(${m.x}, ${m.y})`);
  }
  check(drawn.bins > 0, 'the as-built trench is drawn, binned along the alignment', `${drawn.bins} bins`);
  check(drawn.log.length > 0, 'the log has the stream\'s events', drawn.log.slice(0, 3).join(' | '));
  check(/within tolerance/.test(drawn.figures) && /over-dig volume/.test(drawn.figures), 'the progress figures are shown', drawn.figures.replace(/\s+/g, ' ').slice(0, 200));

  const sv = await page.evaluate(() => ({ session: window.digsight.supervisor.session, rows: window.digsight.supervisor.asBuiltRows }));
  check(!!sv.session && sv.rows > 0, 'on start the running session\'s as-built CSV was loaded', `session ${sv.session}: ${sv.rows} rows`);
  const other = await second.page.evaluate(() => window.digsight.supervisor.fixes);
  check(other > 0, 'a second supervisor view at the same time follows the stream too', `${other} Fixes`);
  await shot(page, shots, 'supervisor-1920x1080');
  await shot(second.page, shots, 'supervisor-1280x800');
  await second.page.setViewportSize({ width: 800, height: 1280 });
  await sleep(300);
  await shot(second.page, shots, 'supervisor-800x1280');
  await page.close();
  await second.page.close();
});
