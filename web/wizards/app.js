// The calibration wizards page: a list of wizards (#/) and one session step by step (#/s/<id>).
// Data: GET /api/wizards (catalog), POST /api/wizards/sessions (start), WS /ws/wizards/<id> (the session
// document whenever it changes, ~5 Hz; GET polling when the socket is gone), POST .../compute, .../accept,
// .../reject, .../resume, .../cancel, .../advance. SI units from the API become display units here only.
import { drawBars, drawCoverage, drawHistogram, drawSphere, drawTrace } from "./draw.js";
import { applyRoles, session } from "../session.js";

let me = null; // the signed-in principal: the author of what is accepted here

const $ = (id) => document.getElementById(id);
const ENDED = ["accepted", "rejected", "cancelled"];
const RAD2DEG = 180 / Math.PI;

let catalog = null;
let current = null; // { id, ws, poll, doc, figsKey, jobT0, consoleTimer }

// ------------------------------------------------------------------------------------------ helpers
function h(tag, attrs = {}, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v == null || v === false) continue;
    if (k === "class") e.className = v;
    else if (k === "text") e.textContent = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) if (c != null) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
}
function setText(id, text) { const e = $(id); if (e && e.textContent !== text) e.textContent = text; }
function show(id, on) { const e = $(id); if (e) e.hidden = !on; }
function message(text, isError = false) { const m = $("msg"); m.textContent = text || ""; m.className = isError ? "err" : ""; }

function detailText(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) return detail.map((d) => `${(d.loc || []).filter((x) => x !== "body").join(".")}: ${d.msg}`).join("; ");
  return JSON.stringify(detail);
}

async function api(method, path, body) {
  const opts = { method, headers: {} };
  if (body !== undefined) { opts.headers["Content-Type"] = "application/json"; opts.body = JSON.stringify(body); }
  const r = await fetch(path, opts);
  let data = null;
  try { data = await r.json(); } catch { data = null; }
  if (!r.ok) {
    const err = new Error(data && data.detail ? detailText(data.detail) : `${r.status} ${r.statusText}`);
    err.status = r.status;
    throw err;
  }
  return data;
}

function num(v, digits = 4) {
  if (v == null || !Number.isFinite(v)) return "-";
  if (v === 0) return "0";
  const a = Math.abs(v);
  if (a >= 1e5 || a < 1e-3) return v.toExponential(digits - 1).replace(/\.?0+e/, "e");
  return Number(v.toPrecision(digits)).toString();
}

// a JSON value of a rig field or quality entry: number, vector or matrix
function valueNode(v) {
  if (Array.isArray(v) && v.length && Array.isArray(v[0])) {
    return h("span", { class: "matrix" }, v.map((row) => h("span", { class: "row" }, `[${row.map((x) => num(x, 6)).join(", ")}]`)));
  }
  if (Array.isArray(v)) return h("span", { class: "vec" }, `[${v.map((x) => (typeof x === "number" ? num(x, 6) : String(x))).join(", ")}]`);
  if (typeof v === "number") return h("span", {}, num(v, 6));
  if (v == null) return h("span", { class: "muted" }, "-");
  return h("span", {}, String(v));
}

// quality keys carry their unit (rms_px, residual_rms_m_s2, std_bias_m_s2_max, ...)
const UNITS = [["_px", "px"], ["_m_s2_rtHz", "m/s²/√Hz"], ["_m_s3_rtHz", "m/s³/√Hz"], ["_rad_s_rtHz", "rad/s/√Hz"],
  ["_rad_s2_rtHz", "rad/s²/√Hz"], ["_m_s2", "m/s²"], ["_rad_s", "rad/s"], ["_deg", "deg"], ["_rad", "rad"], ["_mm", "mm"],
  ["_rad_s2", "rad/s²"], ["_ms", "ms"], ["_m", "m"], ["_s", "s"]];
function unitOf(key) {
  const k = key.replace(/_(max|mean|min)$/, "");
  for (const [suffix, u] of UNITS) if (k.endsWith(suffix)) return u;
  return "";
}

function kindTarget(doc) {
  if (doc.index == null) return "";
  const info = catalog && catalog.kinds.find((k) => k.kind === doc.kind);
  const name = info ? indexLabel(info.index_name) : "camera";
  return `${name} ${doc.index}`;
}

function indexLabel(indexName) {
  return { unit: "sensor unit", tool: "tool", camera: "camera" }[indexName] || indexName;
}

// ------------------------------------------------------------------------------------------ routing
function route() {
  const m = location.hash.match(/^#\/s\/([a-z0-9-]+)$/);
  closeSession();
  if (m) openSession(m[1]);
  else showList();
}
window.addEventListener("hashchange", route);

async function loadCatalog() {
  catalog = await api("GET", "/api/wizards");
  const src = $("src-badge");
  if (catalog.simulated) {
    src.textContent = `simulator${catalog.scenario ? ": " + catalog.scenario : ""}`;
    src.className = "badge warn";
  } else {
    src.textContent = catalog.mode === "device" ? "real device" : (catalog.mode || "stopped");
    src.className = catalog.mode ? "badge ok" : "badge off";
  }
  return catalog;
}

// ------------------------------------------------------------------------------------------ list view
async function showList() {
  show("view-session", false);
  show("view-list", true);
  document.title = "oitrack calibration wizards";
  // the cards of an earlier visit go first: a choice made on them (index, options) while the
  // catalog reloads would be lost when the fresh cards replace them
  $("kind-cards").replaceChildren();
  try {
    await loadCatalog();
  } catch (e) { message(`cannot read the wizards: ${e.message}`, true); return; }
  $("list-source").textContent = catalog.simulated
    ? `The console runs on the built-in simulator (now: ${catalog.scenario}). Each wizard switches the simulator to the motion it needs and says so.`
    : `The console reads a real device (${catalog.mode || "stopped"}). Follow each step's instructions with the Sensor Unit or the LED target.`;
  $("list-db").textContent = catalog.database
    ? `Accepted results are saved as new versions of rig "${catalog.rig}" in ${catalog.database} and activated; the console switches to them.`
    : "No calibration database (start the console with --db FILE): results can be computed and reviewed, not saved.";
  const cards = $("kind-cards");
  cards.replaceChildren(...catalog.kinds.map(kindCard));
  if (me) applyRoles(me, cards);
  try {
    const sessions = (await api("GET", "/api/wizards/sessions")).items;
    show("card-recent", sessions.length > 0);
    $("recent").tBodies[0].replaceChildren(...sessions.map((s) => h("tr", {},
      h("td", {}, h("a", { href: `#/s/${s.id}` }, s.id)), h("td", {}, `${s.title} ${kindTarget(s)}`),
      h("td", {}, h("span", { class: `state state-${s.state}` }, s.state)), h("td", {}, s.created_utc.replace("T", " ").slice(0, 19)),
      h("td", {}, s.saved ? `version ${s.saved.number}` : ""))));
  } catch { /* the list is a convenience */ }
}

function kindCard(k) {
  const idxSel = k.index_name
    ? h("label", {}, `${indexLabel(k.index_name)} `,
      h("select", { id: `idx-${k.kind}` }, k.index_choices.map((i) => h("option", { value: i, selected: i === k.default_index }, String(i)))))
    : null;
  const opts = h("details", { class: "opts" }, h("summary", {}, "Options"),
    h("div", { class: "opt-grid" }, k.options.map((o) => h("label", { title: o.description },
      h("span", {}, o.name.replaceAll("_", " ")),
      o.choices
        ? h("select", { id: `opt-${k.kind}-${o.name}` }, o.choices.map((c) => h("option", { value: c, selected: c === o.default }, c)))
        : h("input", { id: `opt-${k.kind}-${o.name}`, type: "number", min: o.min, max: o.max, step: o.type === "int" ? 1 : "any",
          placeholder: String(o.default) }),
      h("small", {}, o.description)))));
  const sim = catalog.simulated ? h("p", { class: "note" }, `simulator: ${k.scenarios.join(" → ")}`) : null;
  const action = k.active_session
    ? h("a", { class: "button primary", href: `#/s/${k.active_session}`, id: `open-${k.kind}` }, "Open the running session")
    : h("button", { class: "primary", id: `start-${k.kind}`, "data-needs": "calibrator", onclick: () => startWizard(k) },
      "Start");
  return h("section", { class: "card kind", id: `kind-${k.kind}` },
    h("h2", {}, k.title, h("small", {}, k.kind)),
    h("p", {}, k.description),
    h("p", { class: "note" }, `${k.steps.length} step${k.steps.length > 1 ? "s" : ""}: ${k.steps.map((s) => s.title).join(" → ")}`),
    h("p", { class: "note fields" }, `determines ${k.fields.join(", ")}`),
    sim, opts, h("div", { class: "controls" }, idxSel, action));
}

async function startWizard(k) {
  const body = { kind: k.kind };
  const idx = $(`idx-${k.kind}`);
  if (idx) body.index = Number(idx.value);
  const options = {};
  for (const o of k.options) {
    const e = $(`opt-${k.kind}-${o.name}`);
    if (!e) continue;
    if (o.choices) { if (e.value !== String(o.default)) options[o.name] = e.value; }
    else if (e.value !== "") options[o.name] = Number(e.value);
  }
  if (Object.keys(options).length) body.options = options;
  try {
    const doc = await api("POST", "/api/wizards/sessions", body);
    message("");
    location.hash = `#/s/${doc.id}`;
  } catch (e) { message(`cannot start the ${k.title} wizard: ${e.message}`, true); }
}

// ------------------------------------------------------------------------------------------ session view
function closeSession() {
  if (!current) return;
  if (current.ws) { current.ws.onclose = null; current.ws.close(); }
  clearInterval(current.poll);
  clearInterval(current.jobTimer);
  clearInterval(current.consoleTimer);
  current = null;
}

async function openSession(id) {
  show("view-list", false);
  show("view-session", true);
  current = { id, ws: null, poll: null, doc: null, figsKey: null, reviewKey: null, jobT0: null, jobTimer: null, consoleTimer: null };
  for (const id of ["saved", "saved-console", "r-quality", "s-stats", "s-figs"]) $(id).replaceChildren();
  for (const id of ["history", "r-diff"]) $(id).tBodies[0].replaceChildren();
  $("in-note").value = "";
  message("");
  if (!catalog) { try { await loadCatalog(); } catch { /* shown below */ } }
  try {
    render(await api("GET", `/api/wizards/sessions/${id}`));
  } catch (e) { message(`session ${id}: ${e.message}`, true); return; }
  connect(id);
}

function connect(id) {
  if (!current || current.id !== id || (current.doc && ENDED.includes(current.doc.state))) return;
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/ws/wizards/${id}?rate_hz=5`);
  current.ws = ws;
  ws.onmessage = (ev) => { if (current && current.id === id) render(JSON.parse(ev.data)); };
  ws.onclose = () => { // the session ended, or the socket broke: poll instead while it runs
    if (!current || current.id !== id || (current.doc && ENDED.includes(current.doc.state))) return;
    current.ws = null;
    clearInterval(current.poll);
    current.poll = setInterval(async () => {
      try { render(await api("GET", `/api/wizards/sessions/${id}`)); } catch (e) { message(e.message, true); }
      if (current && current.doc && ENDED.includes(current.doc.state)) clearInterval(current.poll);
    }, 500);
  };
}

async function act(path, body, what) {
  if (!current) return null;
  try {
    const out = await api("POST", `/api/wizards/sessions/${current.id}/${path}`, body);
    message("");
    const doc = out && out.session ? out.session : out;
    if (doc && doc.id) render(doc);
    return out;
  } catch (e) {
    message(`${what}: ${e.message}`, true);
    if (current) try { render(await api("GET", `/api/wizards/sessions/${current.id}`)); } catch { /* keep the old view */ }
    return null;
  }
}

$("btn-next").addEventListener("click", () => act("advance", { force: false }, "cannot go on"));
$("btn-compute").addEventListener("click", () => act("compute", undefined, "cannot compute"));
$("btn-resume").addEventListener("click", () => act("resume", undefined, "cannot resume"));
$("btn-cancel").addEventListener("click", () => act("cancel", undefined, "cannot cancel"));
$("btn-reject").addEventListener("click", () => act("reject", undefined, "cannot reject"));
$("btn-accept").addEventListener("click", async () => {
  // the author is the signed-in principal (the server takes it from the session); `against` is the
  // active version this review was computed against: the server refuses (409) if another one is active now
  const body = { note: $("in-note").value.trim() };
  if (current && current.against !== undefined) body.against = current.against;
  await act("accept", body, "cannot save"); // render() shows the version
});

function render(doc) {
  if (!current || doc.id !== current.id) return;
  const prev = current.doc;
  current.doc = doc;
  const p = doc.progress || {};
  document.title = `${doc.title} - oitrack wizards`;
  setText("s-title", doc.title);
  setText("s-target", [kindTarget(doc), doc.id].filter(Boolean).join(" · "));
  const st = $("s-state");
  st.textContent = doc.state;
  st.className = `badge state-badge-${doc.state}`;
  setText("s-desc", doc.description);
  setText("s-source", doc.source ? doc.source.message : "");
  if (doc.source && doc.source.simulated && doc.source.scenario) setText("src-badge", `simulator: ${doc.source.scenario}`);
  $("s-source").className = `source ${doc.source && doc.source.simulated ? "sim" : "device"}`;
  $("s-notes").replaceChildren(...doc.notes.map((n) => h("li", {}, n)));

  // steps and instructions
  setText("s-stepno", `${(p.step_index ?? 0) + 1} of ${p.n_steps ?? doc.steps.length}`);
  setText("s-steptitle", p.title || "");
  $("s-steps").replaceChildren(...doc.steps.map((s, i) => h("li", {
    class: i === p.step_index ? "current" : (i < p.step_index ? "done" : "") }, s.title)));
  setText("s-instructions", p.instructions || "");
  setText("s-hint", p.hint ? `→ ${p.hint}` : "");

  // live data
  setText("s-duration", p.duration_s != null ? `${num(p.duration_s, 3)} s of data` : "");
  const blobs = Object.entries(p.blobs_seen || {});
  $("s-blobs").replaceChildren(...(blobs.length ? blobs.map(([c, n]) => h("span", { class: `blob ${n ? "seen" : "none"}`, id: `blobs-${c}` },
    `camera ${c}: ${n} blob${n === 1 ? "" : "s"}`)) : [h("span", { class: "blob none" }, "no camera frame yet")]));
  setText("s-imu", String(p.imu_samples ?? "-"));
  setText("s-cam", String(p.camera_frames ?? "-"));
  const res = p.residual;
  if (res && res.value != null) {
    const deg = res.unit === "rad/s";
    setText("s-residual", deg ? `${num(res.value * RAD2DEG, 3)} deg/s` : `${num(res.value, 3)} ${res.unit.replace("^2", "²")}`);
    setText("s-residual-note", `${res.name}: ${res.description} (${res.n})`);
  } else {
    setText("s-residual", "-");
    setText("s-residual-note", res ? res.description : "no live residual for this wizard: see the review after computing");
  }
  const warns = [...(p.warnings || [])];
  const live = doc.live || {};
  if (doc.state === "collecting" && live.settling) warns.unshift("the simulator is moving to the new scenario: these frames are skipped");
  if (doc.state === "collecting" && live.stalled) warns.unshift(live.seconds_since_last_frame == null
    ? "no frame from the device yet: is it running? (console: Device, start)"
    : `no frame from the device for ${num(live.seconds_since_last_frame, 2)} s: is it running?`);
  if (live.dropped) warns.push(`${live.dropped} frames lost: the wizard could not keep up`);
  $("s-warnings").replaceChildren(...warns.map((w) => h("li", {}, w)));

  // progress, refusal, actions
  const frac = Math.round(100 * (p.fraction || 0));
  setText("s-fraction", `${frac} %`);
  $("s-bar-fill").style.width = `${frac}%`;
  $("s-bar-fill").className = `fill ${p.ready ? "ready" : ""}`;
  const reason = $("s-reason");
  const collecting = doc.state === "collecting";
  if (doc.state === "failed") {
    reason.className = "reason bad";
    reason.textContent = `The calibration was refused: ${doc.job.reason}. Collect more data (or different poses) and compute again.`;
  } else if (!collecting) {
    reason.className = "reason";
    reason.textContent = doc.state === "computing" ? "Collection stopped; computing." : `Collection stopped (${doc.state}).`;
  } else if (p.ready) {
    reason.className = "reason ok";
    reason.textContent = frac < 100
      ? "Ready to compute (the minimum is there). A full bar gives a better calibration; the fit may still refuse."
      : "Ready to compute: enough data.";
  } else {
    reason.className = "reason warn";
    reason.textContent = `Cannot compute yet: ${p.reason}`;
  }
  const lastStep = (p.step_index ?? 0) >= (p.n_steps ?? 1) - 1;
  show("btn-next", collecting && !lastStep);
  show("btn-compute", collecting && lastStep);
  $("btn-compute").disabled = !p.ready;
  $("btn-compute").title = p.ready ? "" : p.reason || "";
  show("btn-resume", doc.state === "failed" || doc.state === "review");
  show("btn-cancel", !ENDED.includes(doc.state));
  show("s-job", doc.state === "computing");
  if (doc.state === "computing") {
    if (!current.jobT0) {
      current.jobT0 = performance.now() - 1000 * (doc.job.elapsed_s || 0);
      current.jobTimer = setInterval(() => {
        if (current && current.jobT0) setText("s-job-text", `Computing ... ${((performance.now() - current.jobT0) / 1000).toFixed(1)} s`);
      }, 100);
    }
  } else if (current.jobT0) { current.jobT0 = null; clearInterval(current.jobTimer); }

  renderFeedback(doc);
  renderReview(doc);
  if (doc.state === "accepted" && doc.saved && !(prev && prev.state === "accepted")) showSaved(doc.saved, doc.history_url);
  show("card-saved", doc.state === "accepted");
  if (ENDED.includes(doc.state) && !(prev && ENDED.includes(prev.state))) loadCatalog().catch(() => {}); // the badge
  if (ENDED.includes(doc.state) && doc.state !== "accepted") {
    message(doc.state === "rejected" ? "Rejected: nothing was saved." : "Cancelled: nothing was saved.");
  }
}

// ------------------------------------------------------------------------------------------ feedback per kind
function fig(id, caption, cls = "") {
  return h("figure", { class: cls }, h("figcaption", {}, caption), h("canvas", { id }));
}
function stat(label, value, cls = "") { return h("div", { class: `stat ${cls}` }, h("span", { class: "v" }, value), h("span", { class: "l" }, label)); }

function renderFeedback(doc) {
  const p = doc.progress || {};
  const fb = p.feedback || {};
  const kind = doc.kind;
  const key = `${kind}:${p.step}`;
  const figs = $("s-figs");
  if (current.figsKey !== key) {
    current.figsKey = key;
    let parts = [];
    if (kind === "camera" || kind === "stereo") {
      parts = [fig("fig-coverage", "where the target's LEDs fell in the image (camera 0 for stereo)", "wide"),
        fig("fig-tilt", "target tilt of the accepted views (deg): frontal views alone cannot give the focal length")];
    } else if (kind === "pivot" || kind === "pivot_unit") {
      parts = [fig("fig-rates", "rotation about the tip (deg): spread = RMS about the least-turned axis; dashed: enough", "wide")];
    } else if (kind === "marker_body" && p.step === "motion") {
      parts = [fig("fig-rates", "RMS angular rate about each body axis (rad/s); dashed: brisk enough", "wide")];
    } else if (kind === "noise") {
      parts = [fig("fig-rest", "time at rest against what each density needs (s)", "wide")];
    } else if (kind === "time_offset") {
      parts = [fig("fig-offset", "live time-offset estimate (rate match) and its ±1σ band against seconds of motion", "wide")];
      current.offsetTrace = [];
    } else {
      parts = [fig("fig-sphere", "orientations held: gravity direction in body axes (equal-area, both hemispheres)", "wide")];
    }
    figs.replaceChildren(...parts);
  }
  const stats = [];
  if (kind === "camera" || kind === "stereo") {
    const cov = fb.coverage || {};
    if (kind === "camera") {
      stats.push(stat("views", `${fb.n_views ?? 0} / ${fb.target_views ?? "-"}`), stat("tilted ≥ 15°", String(fb.n_tilted ?? 0)));
    } else {
      stats.push(stat("poses in both cameras", `${fb.n_pairs ?? 0} / ${fb.target_pairs ?? "-"}`));
    }
    stats.push(stat("refused (same pose)", String(fb.n_refused ?? 0)),
      stat("image cells covered", `${Math.round(100 * (cov.fraction_cells_covered || 0))} %`));
    const hold = typeof fb.holding_s === "number" ? fb.holding_s : Math.max(0, ...Object.values(fb.holding_s || { 0: 0 }));
    stats.push(stat("holding still", `${num(hold, 2)} s`));
    const d = fb.last_decision;
    if (d) stats.push(stat("last view", d.accepted == null ? d.reason : (d.accepted ? "accepted" : `refused: ${d.reason}`),
      d.accepted === false ? "bad wide" : "wide"));
    setText("s-feedback-sub", "image coverage and tilt");
    drawCoverage($("fig-coverage"), cov.grid_counts);
    drawHistogram($("fig-tilt"), cov.tilt_bins_deg || [], cov.tilt_hist || [], { xlabel: "tilt (deg)", good: [20, 60] });
  } else if (kind === "noise") {
    stats.push(stat("at rest", `${num(fb.rest_s, 3)} s`), stat("white noise needs", `${num(fb.white_noise_s, 3)} s`, fb.white_ready ? "ok" : ""),
      stat("bias walk needs", `${num((fb.bias_walk_s || 0) / 60, 3)} min`, fb.bias_walk_ready ? "ok" : ""));
    setText("s-feedback-sub", "time at rest");
    drawBars($("fig-rest"), [fb.rest_s || 0, fb.white_noise_s || 0, fb.bias_walk_s || 0], ["at rest", "white noise", "bias walk"], { unit: "s", digits: 0 });
  } else if (kind === "time_offset") {
    const est = fb.estimate_ms, sd = fb.sigma_ms;
    stats.push(stat("estimate", est == null ? "-" : `${num(est, 4)} ms`, "wide"),
      stat("uncertainty (1σ)", sd == null ? "-" : `${num(sd, 2)} ms`, sd != null && sd <= (doc.options.max_sigma_ms || 0.5) ? "ok" : ""),
      stat("motion in view", `${num(fb.motion_s, 3)} s / ${num(doc.options.target_motion_s, 3)} s`),
      stat("angular acceleration RMS", fb.angular_accel_rms_rad_s2 == null ? "-" : `${num(fb.angular_accel_rms_rad_s2, 2)} rad/s²`,
        (fb.angular_accel_rms_rad_s2 || 0) < 2 ? "bad" : "ok"),
      stat("rig's offset now", `${num(fb.current_offset_ms, 3)} ms`));
    if (fb.reason) stats.push(stat("rate match", fb.reason, "wide"));
    setText("s-feedback-sub", "camera latency (compute refines it with the filter's likelihood)");
    const tr = current.offsetTrace || (current.offsetTrace = []);
    if (est != null && sd != null && (!tr.length || tr[tr.length - 1][0] !== fb.motion_s)) tr.push([fb.motion_s, est, sd]);
    drawTrace($("fig-offset"), tr, { xlabel: "seconds of motion in view", unit: "ms" });
  } else if (kind === "pivot" || kind === "pivot_unit") {
    const spread = fb.spread_deg || 0;
    stats.push(stat("body", String(fb.body ?? "")), stat("live poses", `${fb.live_poses ?? 0} of ${fb.live_tried ?? 0} exposures`),
      stat("rotation spread", `${num(spread, 3)} deg / ${num(doc.options.target_spread_deg, 3)} deg`, spread < doc.options.min_spread_deg ? "bad" : "ok"),
      stat("largest tilt", `${num(fb.max_angle_deg || 0, 3)} deg`),
      stat("RMS residual", fb.rms_residual_mm == null ? "-" : `${num(fb.rms_residual_mm, 3)} mm`, (fb.rms_residual_mm || 0) > 5 ? "bad" : ""));
    setText("s-feedback-sub", "rotation about the tip");
    drawBars($("fig-rates"), [spread, fb.max_angle_deg || 0], ["spread", "largest tilt"], { target: doc.options.min_spread_deg, unit: "deg" });
  } else if (kind === "marker_body" && p.step === "motion") {
    const r = fb.rms_rate_B_rad_s || [0, 0, 0];
    stats.push(stat("motion", `${num(fb.motion_s, 3)} s`), stat("peak rate", `${num((fb.peak_rate_rad_s || 0) * RAD2DEG, 3)} deg/s`),
      stat("frames with every marker", `${Math.round(100 * (fb.markers_visible_fraction || 0))} %`));
    setText("s-feedback-sub", "excitation of the motion step");
    drawBars($("fig-rates"), r, ["x_B", "y_B", "z_B"], { target: doc.options.min_rate_rad_s, unit: "rad/s" });
  } else {
    const f = kind === "marker_body" ? (fb.static || {}) : fb;
    if (kind === "accel") {
      stats.push(stat("distinct orientations", String(f.n_distinct_orientations ?? 0)),
        stat("spread (min eigenvalue)", num(f.direction_min_eig, 3), (f.direction_min_eig || 0) < 0.04 ? "bad" : "ok"),
        stat("quasi-static", `${Math.round(100 * (f.quasi_static_fraction || 0))} %`), stat("0.1 s blocks", String(f.n_blocks ?? 0)));
    } else {
      stats.push(stat("rest periods", String(f.n_intervals ?? 0)), stat("orientations", `${f.n_orientations ?? 0}${f.min_orientations ? " / " + f.min_orientations : ""}`));
      if (f.static_s != null) stats.push(stat("at rest", `${num(f.static_s, 3)} s / ${num(f.target_static_s, 3)} s`));
      if (f.n_intervals_with_markers != null) stats.push(stat("with every marker in view", String(f.n_intervals_with_markers)));
      if (f.moving != null) stats.push(stat("now", f.moving ? "moving" : "still", f.moving ? "bad" : "ok"));
    }
    setText("s-feedback-sub", "orientations");
    drawSphere($("fig-sphere"), f.directions_B || [], { coverage: f.sphere_coverage });
  }
  $("s-stats").replaceChildren(...stats);
}

// ------------------------------------------------------------------------------------------ review and saving
function renderReview(doc) {
  const rv = doc.review;
  show("card-review", !!rv && (doc.state === "review" || doc.state === "accepted"));
  show("r-actions", doc.state === "review");
  const key = rv ? JSON.stringify(rv) : null;
  if (!rv || key === current.reviewKey) return;
  current.reviewKey = key;
  setText("r-against", "against the active calibration");
  setText("r-author", me ? `saved as ${me.name} (${me.role})` : "");
  api("GET", `/api/wizards/sessions/${doc.id}/review`).then((full) => {
    const av = full.active_version;
    current.against = av ? av.id : null;
    const stale = $("r-stale");
    stale.hidden = !full.stale;
    if (full.stale) {
      const now = full.active_now;
      stale.textContent = `Another version is active now (${now ? `version ${now.number} by ${now.author}` : "none"}): `
        + "accepting would be refused; collect more and compute again.";
    }
    setText("r-against", av ? `against the active version ${av.number} (by ${av.author || "?"}, ${av.created_utc.slice(0, 16).replace("T", " ")})`
      : "against the rig's values (no stored version of this target yet)");
  }).catch(() => { /* header only */ });
  const rows = rv.diff.map((d) => h("tr", { class: d.changed ? "changed" : "" },
    h("th", {}, d.field), h("td", {}, valueNode(d.old)), h("td", {}, valueNode(d.new)),
    h("td", {}, d.angle_deg != null ? `${num(d.angle_deg, 3)} deg` : num(d.max_abs_change, 3))));
  $("r-diff").tBodies[0].replaceChildren(...rows);
  const q = rv.quality || {};
  const items = [];
  for (const [k, v] of Object.entries(q)) {
    if (Array.isArray(v) && v.length > 8) continue;
    const u = unitOf(k);
    items.push(h("dt", {}, k), h("dd", { id: `q-${k}` }, valueNode(v), u ? ` ${u}` : ""));
  }
  $("r-quality").replaceChildren(...items);
}

function showSaved(v, historyUrl) {
  const el = $("saved");
  const what = v.versions && v.versions.length > 1
    ? v.versions.map((x) => `version ${x.number} of ${x.kind}[${x.index}] (id ${x.id})`).join(", ")
    : `version ${v.number} of ${v.kind}${v.index ? `[${v.index}]` : ""} (id ${v.id})`;
  el.replaceChildren(`Saved as ${what} for rig "${v.rig}", `,
    h("b", {}, v.active ? "active" : "not active"), `; rig generation ${v.generation}. `,
    h("a", { href: historyUrl, target: "_blank", rel: "noopener", id: "link-history" }, "history (JSON)"), " · ",
    h("a", { href: "/api/calibrations", target: "_blank", rel: "noopener" }, "all calibrations"), " · ",
    h("a", { href: "#/" }, "back to the wizards"));
  show("card-saved", true);
  api("GET", historyUrl).then((hist) => {
    $("history").tBodies[0].replaceChildren(...hist.items.map((it) => h("tr", { class: it.id === v.id ? "changed" : "" },
      h("td", {}, String(it.number)), h("td", {}, it.created_utc.slice(0, 19).replace("T", " ")), h("td", {}, it.author),
      h("td", {}, it.note), h("td", {}, Object.entries(it.quality || {}).filter(([, x]) => typeof x === "number").slice(0, 2)
        .map(([k, x]) => `${k} ${num(x, 3)}`).join(", ")), h("td", {}, it.active ? "active" : ""))));
  }).catch(() => { /* the link stays */ });
  // the console reloads the rig when it sees the store's new generation
  setText("saved-console", "");
  if (current) {
    clearInterval(current.consoleTimer);
    const t0 = performance.now();
    const check = async () => {
      try {
        const st = await api("GET", "/api/status");
        if (st.rig.origin.endsWith(`@${v.generation}`)) {
          setText("saved-console", `The console now uses it (rig ${st.rig.origin}).`);
          clearInterval(current && current.consoleTimer);
        } else if (performance.now() - t0 > 15000) {
          setText("saved-console", `The console still runs on ${st.rig.origin} (a rig file, or no database watcher).`);
          clearInterval(current && current.consoleTimer);
        } else setText("saved-console", "Waiting for the console to load the new calibration ...");
      } catch { /* try again */ }
    };
    check();
    current.consoleTimer = setInterval(check, 500);
  }
}

me = await session();
route();
