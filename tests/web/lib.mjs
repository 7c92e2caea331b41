// What every browser test needs: Debian's Chromium through Playwright's core library (no
// browser download), pages whose console errors and page errors are collected (and must stay
// empty), the Fixes a page received on its WebSocket, screenshots, and checks that report.

import { chromium } from 'playwright-core';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

export const CHROMIUM = process.env.DIGSIGHT_CHROMIUM || '/usr/bin/chromium';

export function args() {
  const [base, shots] = process.argv.slice(2);
  if (!base || !shots) {
    console.error('usage: node SCRIPT.mjs BASE_URL SCREENSHOT_DIR');
    process.exit(2);
  }
  fs.mkdirSync(shots, { recursive: true });
  return { base: base.replace(/\/$/, ''), shots };
}

export async function launch(extraArgs = []) {
  const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), 'digsight-chromium-'));
  const context = await chromium.launchPersistentContext(userDataDir, {
    executablePath: CHROMIUM,
    headless: true,
    args: [
      '--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
      '--disable-background-networking', '--disable-component-update', '--disable-sync',
      '--autoplay-policy=no-user-gesture-required',
      ...extraArgs,
    ],
    viewport: { width: 1280, height: 800 },
    hasTouch: true,
  });
  const errors = [];
  const close = async () => {
    await context.close();
    fs.rmSync(userDataDir, { recursive: true, force: true });
  };
  return { context, errors, close };
}

/**
 * A page of the context at a size, whose console errors and page errors go into `errors`, and
 * whose received WebSocket messages are kept with the time they arrived (Date.now(), ms).
 */
export async function open(browser, url, { width = 1280, height = 800, name = 'page' } = {}) {
  const page = await browser.context.newPage();
  await page.setViewportSize({ width, height });
  const received = [];
  page.on('console', (m) => {
    if (m.type() === 'error') browser.errors.push(`${name}: console error: ${m.text()}`);
  });
  page.on('pageerror', (e) => browser.errors.push(`${name}: page error: ${e.message}`));
  page.on('websocket', (ws) => {
    ws.on('framereceived', (f) => {
      const at = Date.now();
      try {
        const message = JSON.parse(f.payload);
        // The clock's pongs are not Fixes.
        if (!('pong' in message)) received.push({ at, fix: message, url: ws.url() });
      } catch (e) {
        /* not JSON */
      }
    });
  });
  await page.goto(url);
  return { page, received };
}

export async function shot(page, shots, name) {
  const file = path.join(shots, `${name}.png`);
  await page.screenshot({ path: file });
  console.log(`screenshot ${file}`);
  return file;
}

let failures = 0;
let passes = 0;

/** A check: prints it, counts it; the script fails at the end if any failed. */
export function check(ok, what, detail = '') {
  if (ok) passes += 1;
  else failures += 1;
  console.log(`${ok ? 'ok  ' : 'FAIL'} ${what}${detail ? ` — ${detail}` : ''}`);
  return ok;
}

export function finish(browser) {
  check(browser.errors.length === 0, 'no console errors and no page errors', browser.errors.join(' | '));
  console.log(`${passes} passed, ${failures} failed`);
  return failures === 0 ? 0 : 1;
}

/** Δ as the views show it (web/js/util.js signedCm), with an ASCII minus. */
export function signedCm(m) {
  const v = Math.round(m * 1000) / 10;
  if (v === 0) return '0.0';
  const text = Math.abs(v) >= 100 ? Math.abs(Math.round(m * 100)).toFixed(0) : Math.abs(v).toFixed(1);
  return (v > 0 ? '+' : '-') + text;
}

export const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

export async function getJson(base, p) {
  const r = await fetch(base + p);
  if (!r.ok) throw new Error(`${p}: HTTP ${r.status}`);
  return r.json();
}

/** Runs `main`, always closing the browser; exits with the checks' verdict. */
export async function run(main, extraArgs = []) {
  const browser = await launch(extraArgs);
  let code = 1;
  try {
    await main(browser);
    code = finish(browser);
  } catch (e) {
    console.log(`FAIL ${e.stack || e}`);
    for (const err of browser.errors) console.log(`     ${err}`);
    console.log(`${passes} passed, ${failures + 1} failed`);
  } finally {
    await browser.close().catch(() => {});
  }
  process.exit(code);
}
