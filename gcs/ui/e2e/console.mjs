// End-to-end test of the operator console in headless Chromium (Debian's package, driven by
// playwright-core). Run by tests/tests/console_e2e.rs, which starts two live `cairn mission
// --console` runs of the lost-girl scenario with the policy that waits for a human:
//   CAIRN_URL_APPROVE  the run where the operator approves Region -> Waterways
//   CAIRN_URL_REJECT   the run where the operator rejects it
//   CAIRN_SCREENSHOTS  folder for the screenshots (artifacts)
//   CAIRN_CHROMIUM     the browser (default /usr/bin/chromium)
//   CAIRN_OPERATOR / CAIRN_PASSWORD  the operator to sign in as
import { chromium } from 'playwright-core';
import fs from 'node:fs';
import os from 'node:os';
import path from 'node:path';

const env = (k, d) => process.env[k] ?? d;
const approveUrl = env('CAIRN_URL_APPROVE');
const rejectUrl = env('CAIRN_URL_REJECT');
const shots = env('CAIRN_SCREENSHOTS', path.join(os.tmpdir(), 'cairn-screenshots'));
const user = env('CAIRN_OPERATOR', 'ana');
const pass = env('CAIRN_PASSWORD');
if (!approveUrl || !rejectUrl || !pass) throw new Error('CAIRN_URL_APPROVE, CAIRN_URL_REJECT and CAIRN_PASSWORD are required');
fs.mkdirSync(shots, { recursive: true });

function check(cond, what) {
  if (!cond) throw new Error(`FAILED: ${what}`);
  console.log(`ok - ${what}`);
}

const profile = fs.mkdtempSync(path.join(os.tmpdir(), 'cairn-chromium-'));
const context = await chromium.launchPersistentContext(profile, {
  executablePath: env('CAIRN_CHROMIUM', '/usr/bin/chromium'),
  headless: true,
  viewport: { width: 1280, height: 800 },
  args: ['--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
context.setDefaultTimeout(30_000);

const json = (page, p) => page.evaluate(async (u) => (await fetch(u)).json(), p);
const waterways = async (page) => Number((await page.locator('[data-testid=belief-row][data-strategy=waterways] [data-testid=belief-value]').textContent()).replace('%', '').trim());
const tab = (page, name) => page.click(`#tabs [data-tab=${name}]`);

// Content-Security-Policy violations the page reports (the listener is installed before any
// of the page's own code runs).
await context.addInitScript(() => {
  window.__cspViolations = [];
  document.addEventListener('securitypolicyviolation', (e) => {
    window.__cspViolations.push(`${e.violatedDirective}: ${e.blockedURI || 'inline'}`);
  });
});
const cspViolations = (page) => page.evaluate(() => window.__cspViolations);

async function open(url) {
  const page = await context.newPage();
  page.on('pageerror', (e) => { throw new Error(`page error: ${e.message}`); });
  const resp = await page.goto(url);
  const csp = resp.headers()['content-security-policy'] || '';
  check(/script-src 'self'(;|$)/.test(csp) && csp.includes("frame-ancestors 'none'"), `the console is served with its CSP (${csp.slice(0, 40)}…)`);
  // The map draws the scenario's own vector features (no tiles).
  await page.waitForFunction(() => document.querySelectorAll('.leaflet-overlay-pane path').length > 20);
  return page;
}

async function pendingSwitch(page) {
  // Other clues may also wait for the human; this test is about the strategy switch.
  const card = page.locator('[data-testid=approval]').filter({ hasText: /region\s*→\s*waterways/i }).first();
  await card.waitFor({ state: 'visible', timeout: 60_000 });
  const title = await card.locator('[data-testid=approval-title]').textContent();
  check(/region\s*→\s*waterways/i.test(title), `pending approval is Region → Waterways ("${title.trim()}")`);
  const why = (await card.locator('[data-testid=approval-rationale]').textContent()).replace('Rationale:', '').trim();
  check(why.length > 20, `the approval shows its rationale ("${why.slice(0, 80)}…")`);
  return { card, id: await card.getAttribute('data-approval') };
}

async function signIn(page) {
  await page.fill('[data-testid=user]', user);
  await page.fill('[data-testid=pass]', pass);
  await page.click('[data-testid=signin-btn]');
  await page.locator('[data-testid=operator]').filter({ hasText: user }).waitFor();
  check(true, `signed in as ${user}`);
}

// ---- Run 1: approve ----
{
  const page = await open(approveUrl);
  const { card, id } = await pendingSwitch(page);
  check(await card.locator('[data-testid=approve-btn]').isDisabled(), 'approve is disabled before sign-in');
  const unauth = await page.evaluate(async (a) => (await fetch(`./api/approvals/${a}/decision`, {
    method: 'POST', headers: { 'content-type': 'application/json' }, body: JSON.stringify({ verdict: 'approve' }),
  })).status, id);
  check(unauth === 401 || unauth === 403, `an unauthenticated decision is refused (HTTP ${unauth})`);
  const still = await json(page, './api/approvals');
  check(still.some((a) => a.approval === id), `the approval is still pending after the refused request (${JSON.stringify(still.map((a) => a.request.question))})`);
  await page.screenshot({ path: path.join(shots, 'console-approval.png') });

  await signIn(page);
  await tab(page, 'belief');
  const before = await waterways(page);
  const revBefore = Number(await page.locator('[data-testid=belief-revision]').textContent());
  await tab(page, 'approvals');
  await card.locator('[data-testid=approval-note]').fill('hat matches the description');
  await card.locator('[data-testid=approve-btn]').click();
  await page.locator('[data-testid=message]').filter({ hasText: 'Decision recorded' }).waitFor();
  await page.locator(`[data-testid=approval][data-approval="${id}"]`).waitFor({ state: 'detached' });
  check(!(await json(page, './api/approvals')).some((a) => a.approval === id), 'approved; the switch no longer waits');

  await tab(page, 'belief');
  await page.waitForFunction((b) => {
    const el = document.querySelector('[data-testid=belief-row][data-strategy=waterways] [data-testid=belief-value]');
    return el && Number(el.textContent.replace('%', '')) > b;
  }, before);
  const after = await waterways(page);
  const revAfter = Number(await page.locator('[data-testid=belief-revision]').textContent());
  check(after > before && revAfter > revBefore, `belief panel changed: Waterways ${before} % → ${after} %, revision ${revBefore} → ${revAfter}`);
  await page.locator('[data-testid=active-strategy]').filter({ hasText: 'waterways' }).waitFor();
  check(true, 'the swarm now executes Waterways');

  // The mission continues: Waterways tasks are flown and mission time advances.
  const t0 = (await json(page, './api/state')).now_s;
  await page.waitForFunction(async () => {
    const s = await (await fetch('./api/state')).json();
    return s.tasks.some((t) => t.strategy === 'waterways' && t.phase === 'assigned');
  });
  await page.waitForTimeout(1500);
  const s1 = await json(page, './api/state');
  check(s1.now_s > t0, `mission time advances (${t0.toFixed(0)} s → ${s1.now_s.toFixed(0)} s)`);
  check(s1.tasks.some((t) => t.strategy === 'waterways' && t.phase === 'assigned'), 'Waterways tasks are assigned to drones');
  const droneIcons = await page.locator('.leaflet-marker-pane .drone-icon').count();
  check(droneIcons === 7, `7 drones drawn on the map (${droneIcons})`);

  await page.locator('[data-testid=belief-change]').first().click();
  await page.locator('[data-testid=belief-change-detail]').waitFor();
  const detail = await page.locator('[data-testid=belief-change-detail]').textContent();
  check(/γ = 0\.\d+/.test(detail) && detail.includes('before'), 'a belief change shows its γ and before/after');
  await page.screenshot({ path: path.join(shots, 'console-belief.png') });

  await tab(page, 'clues');
  await page.locator('[data-testid=clue-row]').first().waitFor();
  await page.locator('[data-testid=clue-row]').first().locator('button').click();
  await page.locator('[data-testid=inspector]').waitFor({ state: 'visible' });
  const stages = await page.locator('[data-testid=stage]').count();
  check(stages >= 5, `clue inspector shows the stage-by-stage trace (${stages} stages)`);
  check((await page.locator('[data-testid=inspector-ccv]').textContent()).trim().length > 0, 'clue inspector shows C_cv');
  await page.screenshot({ path: path.join(shots, 'console-inspector.png') });
  await page.click('[data-testid=inspector-close]');

  await tab(page, 'log');
  await page.locator('[data-testid=log-row]').first().waitFor();
  await page.check('[data-cat=approval]');
  await page.waitForFunction(() => {
    const rows = [...document.querySelectorAll('[data-testid=log-row]')];
    return rows.length > 0 && rows.every((r) => r.dataset.category === 'approval');
  });
  const log = await page.locator('[data-testid=log]').textContent();
  check(log.includes(`approved by ${user}`), 'the log records the decision with the operator');
  await page.screenshot({ path: path.join(shots, 'console-log.png') });
  await tab(page, 'approvals');
  await page.screenshot({ path: path.join(shots, 'console-main.png') });

  // The whole session ran under the CSP without a violation, and the browser enforces it:
  // an injected inline script does not run.
  const seen = await cspViolations(page);
  check(seen.length === 0, `no CSP violations while using the console (${JSON.stringify(seen)})`);
  const ran = await page.evaluate(() => {
    const s = document.createElement('script');
    s.textContent = 'window.__injected = true';
    document.body.appendChild(s);
    return window.__injected === true;
  });
  await page.waitForFunction(() => window.__cspViolations.length > 0);
  check(!ran && (await cspViolations(page)).some((v) => v.startsWith('script-src')), 'an injected inline script is blocked by the CSP');
  await page.close();
}

// ---- Run 2: reject ----
{
  const page = await open(rejectUrl);
  await signIn(page);
  const { card, id } = await pendingSwitch(page);
  const hatId = (await json(page, './api/approvals')).find((a) => a.approval === id).clue.clue;
  const b0 = await json(page, './api/belief');
  await card.locator('[data-testid=reject-btn]').click();
  await page.locator(`[data-testid=approval][data-approval="${id}"]`).waitFor({ state: 'detached' });
  await page.waitForTimeout(1000);
  const b1 = await json(page, './api/belief');
  const hat = (await json(page, './api/state')).clues.find((c) => c.clue === hatId);
  check(hat && hat.decision === 'ask_human', 'the rejected clue is the one that asked the human');
  const detail = await json(page, `./api/clues/${encodeURIComponent(hat.clue)}`);
  check(detail.belief_updates.length === 0, 'a rejected clue does not update the belief (no update from it)');
  check(Math.abs(b1.distribution.waterways - b0.distribution.waterways) < 0.02 || b1.distribution.waterways <= b0.distribution.waterways,
    `Waterways did not rise (${b0.distribution.waterways.toFixed(4)} → ${b1.distribution.waterways.toFixed(4)})`);
  check(b1.active_strategy === 'region', 'the swarm stays on Region');
  await tab(page, 'belief');
  await page.locator('[data-testid=active-strategy]').filter({ hasText: 'region' }).waitFor();
  const tl = await json(page, './api/timeline?category=approval');
  check(tl.some((e) => e.kind === 'approval_decided' && e.operator === user && e.verdict.verdict === 'reject' && e.approval === id), 'the rejection is recorded with the operator');
  const seen = await cspViolations(page);
  check(seen.length === 0, `no CSP violations in run 2 (${JSON.stringify(seen)})`);
  await page.close();
}

await context.close();
fs.rmSync(profile, { recursive: true, force: true });
console.log(`screenshots in ${shots}`);
