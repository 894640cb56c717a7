// The review page in a real headless Chromium (Debian's /usr/bin/chromium), driven by
// playwright-core: log in as a reviewer, filter the queue, open an episode, see its
// overlay image, reject it with a reason, find the decision in the audit trail.
// Usage: node review_page.mjs BASE_URL TOKEN SCREENSHOT.png
import { chromium } from "playwright-core";

const [base, token, screenshot] = process.argv.slice(2);
if (!base || !token || !screenshot) {
  console.error("usage: node review_page.mjs BASE_URL TOKEN SCREENSHOT.png");
  process.exit(2);
}
const browser = await chromium.launch({
  executablePath: process.env.CHROMIUM || "/usr/bin/chromium",
  args: ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"],
});
const result = {};
try {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1000 } });
  const errors = [];
  page.on("pageerror", (e) => errors.push(String(e)));
  await page.goto(base + "/");
  // Before logging in only the login form shows (not the queue panel).
  await page.waitForSelector("#login:not([hidden])");
  result.app_visible_at_login = await page.locator("#app").isVisible();
  await page.fill("#token", token);
  await page.click("#login-form button[type=submit]");
  await page.waitForSelector("#queue tr.row");
  result.queue_before = await page.locator("#queue tr.row").count();
  await page.waitForFunction(() => document.getElementById("labelling").textContent.length > 0);
  result.labelling = await page.textContent("#labelling");
  await page.selectOption("select[name=part_class]", "lid");
  await page.click("#filters button[type=submit]");
  await page.waitForFunction(() => [...document.querySelectorAll("#queue tr.row td:nth-child(2)")]
    .every((td) => td.textContent === "lid") && document.querySelectorAll("#queue tr.row").length > 0);
  result.queue_lids = await page.locator("#queue tr.row").count();
  await page.locator("#queue tr.row").first().click();
  await page.waitForSelector("#episode:not([hidden])");
  result.episode = await page.textContent("#ep-title");
  // Move the scrubber to a frame with the hand on the part and a mask, and wait for its
  // preview. The hard world's frames vary from run to run (the demo plays in real time), and
  // some held frames have no mask (the other hand crosses the part, black surfaces lose
  // depth): try positions through the opening until one shows both.
  const overlayOf = () => page.locator("#frame").evaluate((img) => {
    const c = document.createElement("canvas");
    c.width = img.naturalWidth; c.height = img.naturalHeight;
    const g = c.getContext("2d"); g.drawImage(img, 0, 0);
    const d = g.getImageData(0, 0, c.width, c.height).data;
    let red = 0, yellow = 0;
    for (let i = 0; i < d.length; i += 4) {
      if (d[i] > 180 && d[i + 1] < 80 && d[i + 2] < 80) red++;
      if (d[i] > 200 && d[i + 1] > 180 && d[i + 2] < 60) yellow++;
    }
    return { red, yellow };
  });
  result.overlay_tries = [];
  for (const at of [0.3, 0.35, 0.4, 0.25, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7]) {
    const before = await page.locator("#frame").evaluate((img) => img.src);
    await page.locator("#scrub").evaluate((el, at) => { el.value = Math.floor(el.max * at); el.dispatchEvent(new Event("input")); }, at);
    await page.waitForFunction((before) => {
      const img = document.getElementById("frame");
      return img.complete && img.naturalWidth > 0 && img.src.startsWith("blob:") && img.src !== before;
    }, before);
    // The preview and the frame's state are both in: the state names the frame's contact.
    await page.waitForFunction(() => document.getElementById("frame-state").textContent.length > 0);
    const overlay = await overlayOf();
    const state = await page.textContent("#frame-state");
    result.overlay_tries.push({ at, ...overlay, state });
    result.overlay_pixels = overlay;
    if (overlay.yellow > 50 && state.startsWith("held (confidence")) break;
  }
  result.frame_size = await page.locator("#frame").evaluate((img) => [img.naturalWidth, img.naturalHeight]);
  result.checks = await page.locator("#checks li").count();
  result.check_texts = await page.locator("#checks li").allTextContents();
  // The contact strip under the thumbnails: one cell per frame, coloured by its state.
  await page.waitForFunction(() => document.querySelectorAll("#contact span").length > 0);
  result.contact_cells = await page.locator("#contact").evaluate((el) => {
    const n = { held: 0, carried: 0, no_p: 0, unlabelled: 0 };
    for (const c of el.children) for (const k of Object.keys(n)) if (c.classList.contains(k)) n[k]++;
    return n;
  });
  result.frame_state = await page.textContent("#frame-state");
  // `r` without a reason asks for one and focuses the field without typing into it;
  // the reason typed, Enter rejects.
  await page.locator("#frame").click();
  await page.keyboard.press("r");
  await page.waitForFunction(() => document.activeElement === document.getElementById("reason"));
  result.reason_after_r = await page.inputValue("#reason");
  result.error_after_r = await page.textContent("#error");
  await page.keyboard.type("lid slips out of the hand");
  await page.keyboard.press("Enter");
  try {
    await page.waitForFunction(() => [...document.querySelectorAll("#audit li")]
      .some((li) => li.textContent.includes("→ rejected (lid slips out of the hand)")));
  } catch (e) {
    // Say what the page shows instead: its error line, the audit trail, the episode line.
    const shown = {
      error: await page.textContent("#error"),
      audit: await page.locator("#audit li").allTextContents(),
      meta: await page.textContent("#ep-meta"),
      page_errors: errors,
    };
    throw new Error(`no rejection in the audit trail: ${JSON.stringify(shown)}: ${e.message}`);
  }
  result.audit = await page.locator("#audit li").allTextContents();
  result.meta = await page.textContent("#ep-meta");
  await page.locator("#episode").screenshot({ path: screenshot });
  result.page_errors = errors;
  console.log(JSON.stringify(result));
} finally {
  await browser.close();
}
