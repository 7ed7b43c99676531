// The magman dashboard page: one WebSocket, canvas drawings, controls. Units shown: mm, mm/s, ms, mN.
"use strict";

const $ = id => document.getElementById(id);
const MM = 1e3;
const BALL_COLOURS = { blue: "#2255dd", red: "#d62728", green: "#2ca02c", yellow: "#d4b000" };
const FAULTS = {
  "camera-timeout": "the camera stopped delivering frames",
  "ball-lost": "the camera lost the ball",
  "out-of-region": "a ball left the allowed region",
  "divergence": "the estimate diverged from the camera",
  "exception": "a block of the loop failed",
  "link": "the coil board stopped answering",
  "device-error": "the coil board reported an error",
  "signal": "stopped by a signal (Ctrl-C)",
};

const S = window.magman = {
  socket: null, client: null, mode: "", geometry: null, choices: null, tokenRequired: false,
  control: { owner: null, you: false, watchers: 0 }, session: {}, last: null, trail: [], received: 0,
  updatesPerSecond: 0, attempts: 0, connected: false, epoch: -1, drag: null, clicks: [], calPoints: [],
};
const params = new URLSearchParams(location.search);
let token = params.get("token");

// ---------------------------------------------------------------- connection (reconnects by itself)
function connect() {
  const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws";
  const ws = new WebSocket(url);
  S.socket = ws;
  ws.onopen = () => { S.connected = true; S.attempts = 0; banner(null); setBadge("connection", "connected", "good"); };
  ws.onmessage = ev => handle(JSON.parse(ev.data));
  ws.onclose = () => {
    S.connected = false;
    S.attempts += 1;
    const wait = Math.min(5, 0.5 * S.attempts);
    setBadge("connection", "disconnected", "bad");
    banner(`Connection to the dashboard server lost (server stopped, network, or the machine is busy). ` +
           `Reconnecting in ${wait.toFixed(1)} s (attempt ${S.attempts})… The loop itself is not affected.`);
    setTimeout(connect, wait * 1000);
  };
}
function send(message) {
  if (S.socket && S.socket.readyState === 1) S.socket.send(JSON.stringify(message));
  else note("not connected: the request was not sent");
}
function command(name, args = {}) { send({ type: "command", name, ...args }); }

function handle(m) {
  if (m.type === "hello") { hello(m); }
  else if (m.type === "state") { m.items.forEach(ingest); S.received += m.items.length; }
  else if (m.type === "control") { S.control = m; showControl(); }
  else if (m.type === "session") { S.session = m; showSession(); }
  else if (m.type === "error") { note(m.message); }
}

function hello(m) {
  S.client = m.client; S.mode = m.mode; S.geometry = m.geometry; S.choices = m.choices; S.tokenRequired = m.token_required;
  $("mode").textContent = { live: "simulation (live)", run: "magman run", replay: "replay" }[m.mode] || m.mode;
  fillChoices();
  fillBalls();
  $("replay-controls").classList.toggle("hidden", m.mode !== "replay");
  $("run-controls").classList.toggle("hidden", m.mode !== "live");
  $("steer").classList.toggle("hidden", m.mode === "replay");
  if (m.token_required && token) send({ type: "claim", token });
}

// ---------------------------------------------------------------- state
function ingest(state) {
  const replay = state.replay;
  if (replay && replay.epoch !== S.epoch) { S.epoch = replay.epoch; S.trail = []; charts.forEach(c => c.clear()); }
  if (S.last && state.t < S.last.t - 1e-9 && !replay) { S.trail = []; charts.forEach(c => c.clear()); }
  S.last = state;
  S.trail.push({ t: state.t, est: state.est.map(e => [e[0], e[1]]) });
  while (S.trail.length && S.trail[0].t < state.t - 3) S.trail.shift();
  // the charts follow the chosen ball; detections come in any order, so its measurement is the nearest one
  const b = ball(), e = state.est[b] || [], r = (state.ref || [])[b] || [], p = (state.plant || [])[b] || [];
  const mm = nearestDetection(state.meas, e);
  const v = x => (x == null ? NaN : x * MM);
  chart.x.push(state.t, [v(mm[0]), v(e[0]), v(r[0]), v(p[0])]);
  chart.y.push(state.t, [v(mm[1]), v(e[1]), v(r[1]), v(p[1])]);
  chart.speed.push(state.t, [e[2] == null ? NaN : Math.hypot(e[2], e[3]) * MM, p[2] == null ? NaN : Math.hypot(p[2], p[3]) * MM]);
  const u = state.u || [];
  chart.coils.push(state.t, [u.length ? Math.max(...u) : NaN, u.length ? u.reduce((a, b) => a + b, 0) / u.length : NaN]);
  chart.lateness.push(state.t, [state.lateness == null ? NaN : state.lateness * 1e3]);
  chart.innovation.push(state.t, [state.innovation == null ? NaN : state.innovation * MM]);
  if (replay) {
    const slider = $("slider");
    slider.min = replay.start; slider.max = replay.end;
    if (!slider.matches(":active")) slider.value = replay.position;
  }
}
setInterval(() => { S.updatesPerSecond = S.received; S.received = 0; }, 1000);

// ---------------------------------------------------------------- charts
const chartsBox = $("charts");
const chart = {
  x: new StripChart(chartsBox, "x", "mm", [{ name: "meas", color: "#2e9e3e" }, { name: "est", color: "#ff7a1a" }, { name: "ref", color: "#d11" }, { name: "true", color: "#2255dd", width: 1 }]),
  y: new StripChart(chartsBox, "y", "mm", [{ name: "meas", color: "#2e9e3e" }, { name: "est", color: "#ff7a1a" }, { name: "ref", color: "#d11" }, { name: "true", color: "#2255dd", width: 1 }]),
  speed: new StripChart(chartsBox, "speed", "mm/s", [{ name: "est", color: "#ff7a1a" }, { name: "true", color: "#2255dd", width: 1 }]),
  coils: new StripChart(chartsBox, "coil excitation u", "0..1", [{ name: "max", color: "#c62828" }, { name: "mean", color: "#888" }], { range: [0, 1.05] }),
  lateness: new StripChart(chartsBox, "loop lateness", "ms", [{ name: "", color: "#6a3d9a" }]),
  innovation: new StripChart(chartsBox, "estimator innovation |meas − est|", "mm", [{ name: "", color: "#8c564b" }]),
};
const charts = Object.values(chart);
S.charts = chart;  // for the page tests and the browser console

// ---------------------------------------------------------------- top view
const topView = $("top");
function world() {
  const g = S.geometry; const size = topView.width;
  const scale = (size / 2 - 14) / (g ? g.outer_radius : 0.1);
  return { scale, toCanvas: (x, y) => [size / 2 + x * scale, size / 2 - y * scale],
           toWorld: (px, py) => [(px - size / 2) / scale, (size / 2 - py) / scale] };
}
function drawTop() {
  const g = topView.getContext("2d"), size = topView.width, geo = S.geometry;
  g.clearRect(0, 0, size, size);
  if (!geo) return;
  const W = world(), P = W.toCanvas;
  g.fillStyle = "#f7f3ea"; g.beginPath(); g.arc(size / 2, size / 2, geo.outer_radius * W.scale, 0, 7); g.fill();
  g.strokeStyle = "#8a7f6a"; g.lineWidth = 1.5; g.stroke();
  g.setLineDash([4, 3]); g.beginPath(); g.arc(size / 2, size / 2, geo.flat_radius * W.scale, 0, 7); g.stroke(); g.setLineDash([]);
  const u = (S.last && S.last.u) || [];
  geo.coils.forEach((c, k) => {
    const [x, y] = P(c[0], c[1]), level = u[k] || 0;
    g.fillStyle = `rgba(214, 39, 40, ${0.08 + 0.85 * level})`;
    g.beginPath(); g.arc(x, y, geo.pitch * 0.42 * W.scale, 0, 7); g.fill();
    g.strokeStyle = "#b55"; g.lineWidth = 1; g.stroke();
    g.fillStyle = "#633"; g.font = "10px system-ui"; g.fillText(`${k}`, x - 3, y + 3);
  });
  // scale bar: 10 mm, and axes
  g.strokeStyle = "#333"; g.fillStyle = "#333"; g.lineWidth = 2;
  g.beginPath(); g.moveTo(10, size - 10); g.lineTo(10 + 0.01 * W.scale, size - 10); g.stroke();
  g.font = "11px system-ui"; g.fillText("10 mm", 12, size - 14);
  g.fillText("x →", size - 30, size / 2 - 4); g.fillText("↑ y", size / 2 + 4, 12);
  (S.session.paths || []).forEach(path => {
    if (!path || !path.length) return;
    g.strokeStyle = "#d11"; g.lineWidth = 1.2; g.setLineDash([6, 4]); g.beginPath();
    path.forEach((p, i) => { const [x, y] = P(p[0], p[1]); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
    g.stroke(); g.setLineDash([]);
  });
  if (S.drag && S.drag.points.length > 1) { g.strokeStyle = "#d11"; g.lineWidth = 2; g.beginPath(); S.drag.points.forEach((p, i) => { const [x, y] = P(p[0], p[1]); if (i) g.lineTo(x, y); else g.moveTo(x, y); }); g.stroke(); }
  const s = S.last; if (!s) return;
  const r = geo.ball_radius * W.scale;
  s.est.forEach((e, b) => {
    g.strokeStyle = "rgba(255, 122, 26, 0.6)"; g.lineWidth = 1.5; g.beginPath();
    S.trail.forEach((q, i) => { const p = q.est[b]; if (!p || p[0] == null) return; const [x, y] = P(p[0], p[1]); if (i) g.lineTo(x, y); else g.moveTo(x, y); });
    g.stroke();
  });
  (s.plant || []).forEach((p, b) => { const [x, y] = P(p[0], p[1]); g.fillStyle = BALL_COLOURS[geo.balls[b]] || "#2255dd"; g.globalAlpha = 0.35; g.beginPath(); g.arc(x, y, r, 0, 7); g.fill(); g.globalAlpha = 1; });
  s.meas.forEach(m => { if (m[0] == null) return; const [x, y] = P(m[0], m[1]); g.fillStyle = "#2e9e3e"; g.beginPath(); g.arc(x, y, 3.5, 0, 7); g.fill(); });
  s.est.forEach(e => { if (e[0] == null) return; const [x, y] = P(e[0], e[1]); g.strokeStyle = "#ff7a1a"; g.lineWidth = 2; g.beginPath(); g.arc(x, y, r, 0, 7); g.stroke(); });
  (s.ref || []).forEach(q => { const [x, y] = P(q[0], q[1]); g.strokeStyle = "#d11"; g.lineWidth = 2; g.beginPath(); g.moveTo(x - 7, y); g.lineTo(x + 7, y); g.moveTo(x, y - 7); g.lineTo(x, y + 7); g.stroke(); });
}
function canvasPoint(canvas, ev) {
  const rect = canvas.getBoundingClientRect();
  return [(ev.clientX - rect.left) * canvas.width / rect.width, (ev.clientY - rect.top) * canvas.height / rect.height];
}
topView.addEventListener("mousedown", ev => { const [px, py] = canvasPoint(topView, ev); S.drag = { start: [px, py], points: [world().toWorld(px, py)], moved: 0 }; });
topView.addEventListener("mousemove", ev => {
  if (!S.drag) return;
  const [px, py] = canvasPoint(topView, ev);
  S.drag.moved = Math.max(S.drag.moved, Math.hypot(px - S.drag.start[0], py - S.drag.start[1]));
  S.drag.points.push(world().toWorld(px, py));
});
window.addEventListener("mouseup", ev => {
  const drag = S.drag; S.drag = null;
  if (!drag) return;
  if (drag.moved < 6) { const [x, y] = drag.points[0]; command("target", { x, y, ball: ball() }); note(`target (${(x * MM).toFixed(1)}, ${(y * MM).toFixed(1)}) mm for ${ballName()}`, true); }
  else { command("path", { points: drag.points, speed: Number($("path-speed").value) / MM, ball: ball() }); note(`path of ${drag.points.length} points for ${ballName()}`, true); }
});

// ---------------------------------------------------------------- camera image
const camera = $("camera");
let cameraBusy = false;
function refreshCamera() {
  if (cameraBusy || !S.connected || $("live").classList.contains("hidden")) return;
  cameraBusy = true;
  const next = new Image();
  next.onload = () => { camera.src = next.src; cameraBusy = false; };
  next.onerror = () => { cameraBusy = false; };
  const port = S.session.frames_port;  // rendered frames come from their own process and port
  next.src = port ? `${location.protocol}//${location.hostname}:${port}/frame.jpg?n=${Date.now()}`
                  : `/api/frame.jpg?n=${Date.now()}`;
}
setInterval(refreshCamera, 330);

// ---------------------------------------------------------------- controls and status
function fillChoices() {
  const c = S.choices; if (!c) return;
  const preset = $("preset"), task = $("taskchoice");
  preset.innerHTML = `<option value="">(task's default)</option>` + c.presets.map(p => `<option>${p}</option>`).join("");
  task.innerHTML = c.tasks.map(t => `<option value="${t.name}" title="${t.summary}">${t.name}${t.balls > 1 ? ` (${t.balls} balls)` : ""}</option>`).join("");
  $("plant").innerHTML = Object.entries(c.plant_keys).map(([k, what]) => `<label title="${what}">${k} <input data-key="${k}" size="6" placeholder="${what}"></label>`).join("");
}
function plantChoice() {
  const out = {}; document.querySelectorAll("#plant input").forEach(i => { if (i.value.trim()) out[i.dataset.key] = i.value.trim(); }); return out;
}
$("start").onclick = () => command("start", { task: $("taskchoice").value, preset: $("preset").value, plant: plantChoice() });
$("stop").onclick = () => command("stop");
$("reset").onclick = () => command("reset");
$("alloff").onclick = () => command("all_off");
$("coilson").onclick = () => command("coils_on");
$("claim").onclick = () => {
  if (S.control.you) { send({ type: "release" }); return; }
  if (S.tokenRequired && !token) token = prompt("Control token (printed by magman dashboard):") || "";
  send({ type: "claim", token });
};
$("oscillate").onclick = () => {
  const amp = $("osc-amp").value.trim();
  command("oscillate", amp ? { amplitude: Number(amp) / MM, angle_deg: Number($("osc-angle").value), ball: ball() }
                           : { speed: Number($("osc-speed").value) / MM, angle_deg: Number($("osc-angle").value), ball: ball() });
};
["kp", "ki", "kd"].forEach(k => {
  $(k).addEventListener("input", () => { $(`${k}-v`).textContent = Number($(k).value).toFixed(2); });
  $(k).addEventListener("change", () => command("gains", { kp: Number($("kp").value), ki: Number($("ki").value), kd: Number($("kd").value), ball: ball() }));
});
// which ball a click, a drawn path, an oscillation, the gains and the charts are for (shown with several balls)
function ball() { return Number($("ball").value || 0); }
function nearestDetection(detections, estimate) {
  if (estimate[0] == null) return [];
  let best = [], closest = Infinity;
  for (const m of detections || []) {
    if (m[0] == null) continue;
    const d = Math.hypot(m[0] - estimate[0], m[1] - estimate[1]);
    if (d < closest) { closest = d; best = m; }
  }
  return best;
}
function ballName() { const b = ball(), c = (S.geometry && S.geometry.balls[b]) || ""; return `ball ${b + 1}${c ? ` (${c})` : ""}`; }
function fillBalls() {
  const balls = (S.geometry && S.geometry.balls) || [], chosen = ball();
  const options = balls.map((c, b) => `<option value="${b}">${b + 1}${c ? ` (${c})` : ""}</option>`).join("");
  if ($("ball").innerHTML !== options) { $("ball").innerHTML = options; $("ball").value = String(Math.min(chosen, Math.max(0, balls.length - 1))); }
  $("ball-row").classList.toggle("hidden", balls.length < 2);
  labelCharts();
}
function showGains() {
  const all = S.session.gains || [], gains = all[ball()];
  if (gains) ["kp", "ki", "kd"].forEach(k => { if (document.activeElement !== $(k)) { $(k).value = gains[k]; $(`${k}-v`).textContent = Number(gains[k]).toFixed(2); } });
}
function labelCharts() {
  const prefix = ((S.geometry && S.geometry.balls) || []).length > 1 ? `${ballName()}: ` : "";
  chart.x.title = `${prefix}x`;
  chart.y.title = `${prefix}y`;
  chart.speed.title = `${prefix}speed`;
}
$("ball").onchange = () => { showGains(); charts.forEach(c => c.clear()); labelCharts(); };
$("play").onclick = () => command("play");
$("pause").onclick = () => command("pause");
$("speed").onchange = () => command("speed", { value: Number($("speed").value) });
$("slider").addEventListener("input", () => command("seek", { t: Number($("slider").value) }));

function showControl() {
  const c = S.control;
  $("owner").textContent = c.you ? `you hold control (page #${S.client})` : c.owner ? `watching: page #${c.owner} holds control` : "nobody holds control";
  $("owner").className = "badge " + (c.you ? "good" : "warn");
  $("claim").textContent = c.you ? "release control" : "take control";
  $("claim").disabled = !c.you && c.owner != null;
  document.querySelectorAll("#panel button, #alloff").forEach(b => { b.disabled = !c.you; });
  document.querySelectorAll("#panel input, #panel select").forEach(b => { b.disabled = !c.you; });
}
function showSession() {
  const s = S.session;
  $("task").textContent = s.task ? `task ${s.task}` : "no task";
  showGains();
  if (s.replay) $("replay-name").textContent = s.run || "";
  const sup = $("supervisor");
  if (s.starting) { sup.textContent = "starting (compiling the loop)…"; sup.className = "badge warn"; }
  else if (s.running) { sup.textContent = "running"; sup.className = "badge good"; }
  else if (s.ended && s.ended.cause && s.ended.cause !== "signal") { sup.textContent = `stopped: ${FAULTS[s.ended.cause] || s.ended.cause}`; sup.className = "badge bad"; note(`Fault: ${FAULTS[s.ended.cause] || s.ended.cause}. ${s.ended.message}`); }
  else if (s.ended) { sup.textContent = s.ended.message || "stopped"; sup.className = "badge"; }
  else { sup.textContent = S.mode === "replay" ? "replay" : "idle: choose a task and press start"; sup.className = "badge"; }
  if (s.geometry) { S.geometry = s.geometry; fillBalls(); }
}
function showStatus() {
  const s = S.last;
  if (!s) { $("status").textContent = "no data yet"; return; }
  $("clock").textContent = `t = ${s.t.toFixed(2)} s`;
  const b = ball(), e = s.est[b] || [], force = (s.force || [])[b];  // of the chosen ball
  const lines = [
    `updates      ${S.updatesPerSecond} /s`,
    `allocation   ${s.alloc}`,
    `coils        ${s.coils_off ? "ALL OFF (held)" : "on"}`,
    `est x, y     ${fmt(e[0] * MM)}, ${fmt(e[1] * MM)} mm`,
    `est speed    ${fmt(Math.hypot(e[2], e[3]) * MM)} mm/s`,
    `lateness     ${fmt(s.lateness * 1e3, 3)} ms`,
    `innovation   ${fmt(s.innovation * MM, 2)} mm`,
  ];
  if (force) lines.push(`force asked  ${fmt(force[0] * 1e3)}, ${fmt(force[1] * 1e3)} mN`);
  if (s.tripped) lines.push("SUPERVISOR TRIPPED: coils off");
  $("status").textContent = lines.join("\n");
  $("alloff").classList.toggle("engaged", !!s.coils_off);
}
function fmt(v, digits = 1) { return v == null || !isFinite(v) ? "–" : v.toFixed(digits); }
function note(text, ok = false) { const m = $("message"); m.textContent = text; m.style.color = ok ? "#2c7a3f" : "#a33"; }
function banner(text) { const b = $("banner"); b.classList.toggle("hidden", !text); b.textContent = text || ""; }
function setBadge(id, text, kind) { $(id).textContent = text; $(id).className = "badge " + kind; }

// Drawing at 20 frames per second is smooth enough for 54 snapshots/s and keeps a laptop's CPU free.
const DRAW_PERIOD_MS = 50;
let lastDraw = 0;
function frame(now) {
  if (now - lastDraw >= DRAW_PERIOD_MS) { lastDraw = now; drawTop(); charts.forEach(c => c.draw()); showStatus(); }
  requestAnimationFrame(frame);
}

// ---------------------------------------------------------------- calibration wizard
$("tab-live").onclick = () => tab("live");
$("tab-calibration").onclick = () => tab("calibration");
function tab(name) {
  $("live").classList.toggle("hidden", name !== "live"); $("calibration").classList.toggle("hidden", name !== "calibration");
  $("tab-live").classList.toggle("on", name === "live"); $("tab-calibration").classList.toggle("on", name === "calibration");
  if (name === "calibration" && !S.calPoints.length) loadPoints();
}
function headers() { const h = { "Content-Type": "application/json" }; if (token) h["X-Magman-Token"] = token; return h; }
async function post(url, body) {
  const r = await fetch(url, { method: "POST", headers: headers(), body: JSON.stringify(body || {}) });
  if (!r.ok) { let text = r.statusText; try { text = (await r.json()).error || text; } catch (e) {} throw new Error(text); }
  return r;
}
async function loadPoints() {
  const data = await (await fetch("/api/calibration/points")).json();
  S.calPoints = data.points;
  $("point").innerHTML = data.points.map(p => `<option>${p.name}</option>`).join("");
}
function readFile(file) { return new Promise((ok, bad) => { const r = new FileReader(); r.onload = () => ok(r.result); r.onerror = bad; r.readAsDataURL(file); }); }
$("intrinsics").onclick = async () => {
  const out = $("intrinsics-result");
  try {
    const files = [...$("board-files").files];
    out.textContent = `calibrating from ${files.length} images…`;
    const images = await Promise.all(files.map(readFile));
    const r = await (await post("/api/calibration/intrinsics", { images, board: $("board").value, pattern: $("pattern").value, squares: $("squares").value, square: Number($("square").value) / MM })).json();
    out.textContent = `boards found in ${r.used} of ${r.images} images\nreprojection error ${r.rms_px.toFixed(3)} px (worst view ${r.worst_view_px.toFixed(3)} px)\nfx ${r.K[0][0].toFixed(1)} px, fy ${r.K[1][1].toFixed(1)} px, cx ${r.K[0][2].toFixed(1)}, cy ${r.K[1][2].toFixed(1)} px`;
  } catch (e) { out.textContent = `refused: ${e.message}`; }
};
const calimage = $("calimage");
let captured = null;
$("capture").onclick = async () => {
  try {
    const blob = await (await post("/api/calibration/capture")).blob();
    captured = await createImageBitmap(blob);
    calimage.width = captured.width; calimage.height = captured.height;
    S.clicks = []; drawCalibration(); updateMask();
  } catch (e) { $("pose-result").textContent = `refused: ${e.message}`; }
};
function drawCalibration() {
  const g = calimage.getContext("2d");
  if (captured) g.drawImage(captured, 0, 0);
  g.font = "12px system-ui"; g.lineWidth = 2;
  S.clicks.forEach(c => { g.strokeStyle = "#ff0"; g.beginPath(); g.arc(c.u, c.v, 6, 0, 7); g.stroke(); g.fillStyle = "#ff0"; g.fillText(c.name, c.u + 8, c.v - 6); });
}
calimage.addEventListener("click", ev => {
  if (!captured) { $("pose-result").textContent = "capture a camera image first"; return; }
  const [u, v] = canvasPoint(calimage, ev);
  const name = $("point").value;
  S.clicks = S.clicks.filter(c => c.name !== name).concat([{ name, u, v }]);
  const select = $("point"); if (select.selectedIndex < select.options.length - 1) select.selectedIndex += 1;
  drawCalibration();
  $("pose-result").textContent = `${S.clicks.length} points clicked (need ≥ 4)`;
});
$("undo").onclick = () => { S.clicks.pop(); drawCalibration(); };
$("pose").onclick = async () => {
  const out = $("pose-result");
  try {
    const r = await (await post("/api/calibration/pose", { clicks: S.clicks })).json();
    out.textContent = `pose from ${r.points} points: reprojection error ${r.rms_px.toFixed(3)} px (worst ${r.worst_px.toFixed(3)} px)\ncamera ${(r.camera_height_m * MM).toFixed(1)} mm above the flat`;
  } catch (e) { out.textContent = `refused: ${e.message}`; }
};
let maskTimer = null;
["hue-low", "hue-high", "sat", "val", "color"].forEach(id => $(id).addEventListener("input", () => { clearTimeout(maskTimer); maskTimer = setTimeout(updateMask, 120); }));
async function updateMask() {
  ["hue-low", "hue-high", "sat", "val"].forEach(id => { $(`${id}-v`).textContent = $(id).value; });
  if (!captured) return;
  try {
    const r = await post("/api/calibration/mask", { color: $("color").value, hue_low: Number($("hue-low").value), hue_high: Number($("hue-high").value), saturation_min: Number($("sat").value), value_min: Number($("val").value) });
    const share = Number(r.headers.get("X-Mask-Share"));
    $("mask").src = URL.createObjectURL(await r.blob());
    $("mask-result").textContent = `mask accepts ${(share * 100).toFixed(2)} % of the pixels`;
  } catch (e) { $("mask-result").textContent = `refused: ${e.message}`; }
}
$("save").onclick = async () => {
  try { const r = await (await post("/api/calibration/save")).json(); $("save-result").textContent = "wrote\n" + Object.values(r).join("\n"); }
  catch (e) { $("save-result").textContent = `refused: ${e.message}`; }
};

connect();
requestAnimationFrame(frame);
