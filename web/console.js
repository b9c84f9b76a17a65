// The console page: live numbers from WS /ws/pose, status from GET /api/status, controls by POST.
// SI units arrive from the API; this is the edge where they become mm and degrees.
import { StripChart } from "./plots.js";
import { can, session } from "./session.js";

let me = null; // the signed-in principal (GET /api/auth/me)

const $ = (id) => document.getElementById(id);
const WS_RATE_HZ = 50; // the page does not need 250 Hz
const NUM_EVERY_MS = 100; // numbers refresh (readable, not flickering)

const charts = {
  pos: new StripChart($("plot-pos"), { minSpan: 0.5, series: [
    { label: "x", color: "#d62728" }, { label: "y", color: "#2ca02c" }, { label: "z", color: "#1f77b4" }] }),
  ba: new StripChart($("plot-ba"), { minSpan: 1, series: [
    { label: "x", color: "#d62728" }, { label: "y", color: "#2ca02c" }, { label: "z", color: "#1f77b4" }] }),
  bw: new StripChart($("plot-bw"), { minSpan: 0.1, series: [
    { label: "x", color: "#d62728" }, { label: "y", color: "#2ca02c" }, { label: "z", color: "#1f77b4" }] }),
  nis: new StripChart($("plot-nis"), { minSpan: 1, series: [{ label: "NIS", color: "#333" }],
    bound: { label: "95 % bound", color: "#e69500" } }),
  // the online camera time offset (oitrack serve --estimate-time-offset): camera 0's (or the shared)
  // estimate with its +-2 sigma band; shown only when the estimates carry one
  td: new StripChart($("plot-td"), { minSpan: 0.2, series: [
    { label: "offset", color: "#9467bd" }, { label: "+2\u03c3", color: "#c5b0d5" },
    { label: "\u22122\u03c3", color: "#c5b0d5" }] }),
};

let posRef = null; // position plot: change since a reference (the first sample; again after a jump > 100 mm)
let lastNum = 0;
let wsCount = 0, wsCountT0 = performance.now(), wsRate = 0;
let lastPose = null;

function fmt(v, d = 2) { return Number.isFinite(v) ? v.toFixed(d) : "-"; }
function setText(id, text) { const el = $(id); if (el && el.textContent !== text) el.textContent = text; }
function message(text, isError = false) {
  const el = $("msg");
  el.textContent = text;
  el.className = isError ? "err" : "";
}

// roll-pitch-yaw (x-y-z, R = Rz(yaw) Ry(pitch) Rx(roll)) of a wxyz quaternion, degrees
function rpyDeg([w, x, y, z]) {
  const r = Math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y));
  const p = Math.asin(Math.max(-1, Math.min(1, 2 * (w * y - z * x))));
  const yw = Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z));
  return [r, p, yw].map((a) => (a * 180) / Math.PI);
}

function onPose(m) {
  wsCount++;
  lastPose = m;
  const p = m.p_C.map((v) => v * 1e3);
  if (!posRef || Math.hypot(p[0] - posRef[0], p[1] - posRef[1], p[2] - posRef[2]) > 100) {
    posRef = p;
    charts.pos.clear();
  }
  charts.pos.push(m.t_s, p.map((v, i) => v - posRef[i]));
  charts.ba.push(m.t_s, m.a_b_B_m_s2.map((v) => v * 1e3));
  charts.bw.push(m.t_s, m.w_b_B_rad_s.map((v) => v * 1e3));
  charts.nis.push(m.t_s, [m.nis], m.nis_bound);
  if (m.time_offset_s && m.time_offset_s.length) {
    const td = m.time_offset_s[0], sd = m.time_offset_std_s[0];
    if ($("fig-td").hidden) $("fig-td").hidden = false;
    if (td !== null && sd !== null) charts.td.push(m.t_s, [td * 1e3, (td + 2 * sd) * 1e3, (td - 2 * sd) * 1e3]);
  }
  const now = performance.now();
  if (now - lastNum >= NUM_EVERY_MS) {
    lastNum = now;
    showNumbers(m);
  }
}

function showNumbers(m) {
  const p = m.p_C.map((v) => v * 1e3), sp = m.sigma_p_m.map((v) => v * 1e3);
  const a = rpyDeg(m.q_BC), sa = m.sigma_theta_rad.map((v) => (v * 180) / Math.PI);
  const v = m.v_C.map((x) => x * 1e3);
  ["px", "py", "pz"].forEach((id, i) => setText(id, fmt(p[i], 2)));
  ["spx", "spy", "spz"].forEach((id, i) => setText(id, fmt(sp[i], 3)));
  ["ax", "ay", "az"].forEach((id, i) => setText(id, fmt(a[i], 2)));
  ["sax", "say", "saz"].forEach((id, i) => setText(id, fmt(sa[i], 3)));
  ["vx", "vy", "vz"].forEach((id, i) => setText(id, fmt(v[i], 1)));
  setText("pose-t", `t = ${m.t_s.toFixed(3)} s`);
  const st = $("f-status");
  st.textContent = m.fresh === false && m.reason ? `${m.status} (${m.reason})` : m.status;
  st.className = `status-${m.status}`;
  setText("f-nis", m.nis === null ? "- (no correction yet)"
    : `${fmt(m.nis, 2)} / ${fmt(m.nis_bound, 1)} (dof ${m.nis_dof})`);
  setText("f-markers", m.markers_used.length ? m.markers_used.join(" / ") + " per camera" : "-");
  if (m.time_offset_s && m.time_offset_s.length) {
    setText("f-td", m.time_offset_s.map((v, i) => `${fmt(v * 1e3, 2)} \u00b1 ${fmt(m.time_offset_std_s[i] * 1e3, 2)}`)
      .join(" / ") + " ms");
  }
  showBodies(m);
  const badge = $("track");
  badge.textContent = `${m.filter}: ${m.status}`;
  badge.className = "badge " + ({ tracking: "ok", coasting: "warn", initialising: "warn", stale: "warn",
    lost: "bad" }[m.status] || "off");
}

// ---- one row per body (GET /api/pose's "bodies" and "relative"), built once per rig --------------------
const STATE_CLASS = { tracking: "status-tracking", "partly hidden": "status-coasting", coasting: "status-coasting",
  missing: "status-lost", stale: "status-stale" };
function mm3(v) { return v && v.every((x) => x !== null) ? v.map((x) => (x * 1e3).toFixed(1)).join(", ") : "-"; }
function showBodies(m) {
  const bodies = m.bodies || [];
  const card = $("card-bodies");
  if (bodies.length < 2) { card.hidden = true; return; }
  card.hidden = false;
  setText("bodies-ref", m.reference ? `reference: ${m.reference}` : "no reference body");
  const tbody = $("bodies-rows");
  const key = bodies.map((b) => b.name).join("|");
  if (tbody.dataset.key !== key) {
    tbody.dataset.key = key;
    tbody.innerHTML = "";
    for (const b of bodies) {
      const tr = document.createElement("tr");
      tr.dataset.body = b.name;
      const th = document.createElement("th");
      th.textContent = b.name + (b.name === m.reference ? " (R)" : "");
      tr.appendChild(th);
      for (const f of ["state", "markers", "rms", "nis", "pc", "pr", "tip"]) {
        const td = document.createElement("td");
        td.dataset.f = f;
        tr.appendChild(td);
      }
      tbody.appendChild(tr);
    }
  }
  const rel = Object.fromEntries((m.relative || []).map((r) => [r.body, r]));
  for (const b of bodies) {
    const tr = tbody.querySelector(`tr[data-body="${CSS.escape(b.name)}"]`);
    const cell = (f) => tr.querySelector(`td[data-f="${f}"]`);
    const state = b.fresh === false ? b.status : b.state;
    const st = cell("state");
    if (st.textContent !== state) st.textContent = state;
    st.className = STATE_CLASS[state] || `status-${state}`;
    cell("markers").textContent = b.markers_used.length ? `${b.markers_used.join(" / ")} of ${b.n_markers}` : "-";
    cell("rms").textContent = `${fmt(b.rms_px, 2)} / ${fmt(b.rms_mm, 2)}`;
    cell("nis").textContent = b.nis === null ? "-" : `${fmt(b.nis, 1)} (dof ${b.nis_dof})`;
    cell("pc").textContent = mm3(b.p_C);
    const r = rel[b.name];
    cell("pr").textContent = r ? mm3(r.p_R) + (r.status !== "tracking" ? ` (${r.status})` : "") : "-";
    const tip = r && r.tip_R ? r.tip_R : b.tip_C;
    cell("tip").textContent = tip && tip.r95_mm !== null ? `${mm3(tip.p_m)} \u00b1 ${fmt(tip.r95_mm, 2)}` : "-";
  }
}

// freshness: when the data stops no pose comes, this message says so (and again on recovery)
function onFreshness(m) {
  const badge = $("track");
  if (!m.fresh) {
    badge.textContent = `${m.status}: ${m.reason}`;
    badge.className = "badge " + (m.state === "lost" ? "bad" : "warn");
    const st = $("f-status");
    st.textContent = `${m.status} (${m.reason})`;
    st.className = `status-${m.status}`;
    for (const td of document.querySelectorAll("#bodies-rows td[data-f='state']")) {
      td.textContent = m.status;  // every body: a pose older than its data is no body's tracking
      td.className = `status-${m.status}`;
    }
  } else if (lastPose) {
    showNumbers(lastPose);
  }
  if (m.recovered_after_ms != null) message(m.reason);
}

function drawLoop() {
  Object.values(charts).forEach((c) => c.draw());
  const now = performance.now();
  if (now - wsCountT0 >= 1000) {
    wsRate = (wsCount * 1000) / (now - wsCountT0);
    wsCount = 0;
    wsCountT0 = now;
    setText("f-ws", `${wsRate.toFixed(0)} /s (asked ${WS_RATE_HZ} Hz)`);
  }
  requestAnimationFrame(drawLoop);
}

// ---- websocket with reconnect --------------------------------------------------------------
let wsBackoff = 250;
function connectPose() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/ws/pose?rate_hz=${WS_RATE_HZ}`);
  ws.onopen = () => { wsBackoff = 250; };
  ws.onmessage = (ev) => {
    const data = JSON.parse(ev.data);
    // one object, or an array of them (oldest first) when this page fell behind
    for (const m of Array.isArray(data) ? data : [data]) {
      if (m.type === "pose") onPose(m);
      else if (m.type === "status") onFreshness(m);
      else if (m.type === "error") message(`websocket: ${m.detail}`, true);
    }
  };
  ws.onclose = () => {
    setTimeout(connectPose, wsBackoff);
    wsBackoff = Math.min(wsBackoff * 2, 4000);
  };
}

// ---- status polling --------------------------------------------------------------------------
let selectsFilled = false;
function fillSelect(sel, options, value) {
  sel.innerHTML = "";
  for (const o of options) {
    const opt = document.createElement("option");
    opt.value = o;
    opt.textContent = o;
    sel.appendChild(opt);
  }
  sel.value = value ?? "";
}

function kvList(obj) {
  const e = Object.entries(obj || {});
  return e.length ? e.map(([k, v]) => `${k} ${v}`).join(", ") : "-";
}

async function pollStatus() {
  try {
    const r = await fetch("/api/status");
    if (!r.ok) throw new Error(`status ${r.status}`);
    const s = await r.json();
    const d = s.device;
    const conn = $("conn");
    conn.textContent = d.mode ? `${d.mode}${d.connected ? " connected" : " not connected"}` : "device stopped";
    conn.className = "badge " + (d.mode && d.connected ? "ok" : d.mode ? "warn" : "off");
    setText("d-mode", d.mode ? d.mode + (s.simulator.active ? ` (scenario ${s.simulator.scenario})` : "") : "stopped");
    setText("d-url", d.url || "-");
    setText("d-frames", kvList(d.frames));
    setText("d-dropped", `${d.dropped_total} (${kvList(d.dropped)}); slow consumer ${d.dropped_slow_consumer}`);
    setText("d-gaps", kvList(d.seq_gaps));
    setText("d-reconnects", String(d.reconnects) + (d.last_error ? ` (last: ${d.last_error})` : ""));
    const c = s.clients;
    setText("d-clients", `${c.pose.length} pose, ${c.frames.length} frames; lost messages ${c.pose_dropped_total}`);
    setText("f-name", s.filter.name);
    const lag = s.lag_ms;
    setText("f-lag", lag.n ? `${fmt(lag.p50, 2)} ms median, ${fmt(lag.p99, 2)} ms p99` : "-");
    setText("f-rates", `${fmt(s.rates.imu_hz, 1)} / ${fmt(s.rates.camera_hz, 1)} / ${fmt(s.rates.estimate_hz, 1)} Hz`);
    if (!selectsFilled) {
      fillSelect($("sel-filter"), s.filter.available, s.filter.name);
      if (s.simulator.scenarios.length) fillSelect($("sel-scenario"), s.simulator.scenarios, s.simulator.scenario);
      else $("lbl-scenario").hidden = true;
      if (s.view3d_port) $("link-3d").href = "/view3d/"; // through the console, behind the same sign-in
      else $("link-3d").hidden = true;
      selectsFilled = true;
    }
    if (document.activeElement !== $("sel-filter")) $("sel-filter").value = s.filter.name;
    const rec = s.recording;
    setText("rec-state", rec.active ? `recording ${rec.id}: ${(rec.bytes / 1024).toFixed(1)} kB`
      : s.replay ? `replaying ${s.replay.id} at ${s.replay.speed}x: ${(100 * s.replay.progress).toFixed(0)} %`
        + (s.replay.finished ? " (finished)" : "") : "not recording");
    $("btn-replay-stop").hidden = !s.replay;
    showIgtl(s.igtl);
    if (!lastPose) {
      const badge = $("track");
      badge.textContent = `${s.filter.name}: no estimate`;
    }
  } catch (e) {
    const conn = $("conn");
    conn.textContent = "console unreachable";
    conn.className = "badge bad";
  }
}

function showIgtl(g) {
  const table = $("igtl-table");
  if (!g) {
    setText("igtl-addr", "off");
    table.hidden = true;
    return;
  }
  setText("igtl-addr", `${g.host}:${g.port}`);
  const dev = g.device_status;
  setText("igtl-state", `${dev ? `${dev.name} (${dev.text})` : "starting"}; `
    + `${g.send_valid_transforms_only ? "valid transforms only" : "invalid transforms too (marked INVALID)"}`);
  setText("igtl-transforms", g.transforms.map((n) => {
    const b = Object.entries(g.bodies).sort((x, y) => y[0].length - x[0].length).find(([k]) => n.startsWith(k));
    return b ? `${n} (${b[1].name.toLowerCase()})` : n;
  }).join(", ") || "-");
  setText("igtl-count", `${g.clients.length} connected (${g.clients_total} since start); `
    + `lost ${g.dropped_total} estimates; sent ${kvList(g.sent_by_type)}; answered ${kvList(g.answered_by_type)}`);
  table.hidden = g.clients.length === 0;
  const tb = $("igtl-clients");
  tb.innerHTML = "";
  for (const c of g.clients) {
    const tr = document.createElement("tr");
    const cells = [c.peer, `v${c.header_version}`, fmt(c.rate_hz, 1), fmt(c.transform_rate_hz, 1),
      c.tdata.active ? `every ${c.tdata.resolution_ms} ms` : "-", String(c.sent), String(c.dropped), String(c.queued),
      `${fmt(c.connected_s, 0)} s`];
    for (const text of cells) {
      const td = document.createElement("td");
      td.textContent = text;
      tr.appendChild(td);
    }
    tb.appendChild(tr);
  }
}

async function refreshRecordings() {
  if (!can(me, "operator")) return; // the list needs the operator role
  try {
    const r = await fetch("/api/recordings");
    const items = await r.json();
    const tb = $("rec-list");
    tb.innerHTML = "";
    for (const it of items.slice(0, 12)) {
      const tr = document.createElement("tr");
      const cells = [it.id, `${(it.size_bytes / 1024).toFixed(1)} kB`, (it.start_time_utc || "").replace("T", " ").slice(0, 19),
        it.source || "-"];
      for (const text of cells) {
        const td = document.createElement("td");
        td.textContent = text;
        tr.appendChild(td);
      }
      const td = document.createElement("td");
      if (!it.active) {
        const a = document.createElement("a");
        a.href = `/api/recordings/${encodeURIComponent(it.id)}/download`;
        a.textContent = "download";
        const b = document.createElement("button");
        b.textContent = "replay";
        b.onclick = () => post("/api/control/replay", { id: it.id, speed: 1.0 }, `replaying ${it.id}`);
        td.append(a, " ", b);
      } else td.textContent = "recording ...";
      tr.appendChild(td);
      tb.appendChild(tr);
    }
  } catch (e) { /* next poll */ }
}

async function post(url, body, okText) {
  try {
    const r = await fetch(url, { method: "POST", headers: { "content-type": "application/json" },
      body: body === undefined ? undefined : JSON.stringify(body) });
    const j = await r.json().catch(() => ({}));
    if (!r.ok) {
      const d = j.detail;
      const text = Array.isArray(d) ? d.map((e) => e.msg).join("; ") : d || r.statusText;
      message(`${r.status}: ${text}`, true);
      return null;
    }
    message(okText || j.message || "ok");
    pollStatus();
    refreshRecordings();
    return j;
  } catch (e) {
    message(`request failed: ${e}`, true);
    return null;
  }
}

$("sel-filter").onchange = (ev) => { lastPose = null; post("/api/control/filter", { name: ev.target.value }); };
$("btn-reset").onclick = () => post("/api/control/filter/reset");
$("sel-scenario").onchange = (ev) => post("/api/control/scenario", { name: ev.target.value });
document.querySelectorAll("[data-device]").forEach((b) => {
  b.onclick = () => post("/api/control/device", { action: b.dataset.device });
});
$("btn-rec-start").onclick = () => {
  const name = $("rec-name").value.trim();
  post("/api/recordings/start", name ? { name } : {}, "recording started");
};
$("btn-rec-stop").onclick = () => post("/api/recordings/stop", undefined, "recording stopped");
$("btn-replay-stop").onclick = () => post("/api/control/replay/stop");

me = await session();
connectPose();
pollStatus();
refreshRecordings();
setInterval(pollStatus, 1000);
setInterval(refreshRecordings, 5000);
requestAnimationFrame(drawLoop);
