// pipebolt operator dashboard: plain JS, no build step.
// REST: /api/v1/*, Bearer token from localStorage on every request.
// Login (Enter or Save in the token field, and on load): POST /api/v1/session sets the
// HttpOnly cookie the telemetry websocket and the 3D view's iframe carry (they cannot send a
// header); GET-only on the server side. GET /api/v1/whoami names the role; buttons the role
// may not use are greyed out (STOP never is: any role may stop).
// Telemetry: WS /api/v1/telemetry?rate_hz=30 (the cookie), reconnect with backoff. At 30 Hz the
// ~0.7 kB messages are ~20 kB/s, well under the server's 100 kB/s per-browser budget.
"use strict";

const API = "/api/v1";
const TELEMETRY_RATE_HZ = 30;       // never more: the page must stay usable on a slow link
const PLOT_WINDOW_S = 30;
const PLOT_DRAW_HZ = 10;
const STATUS_POLL_S = 3;
const TOKEN_KEY = "pipebolt.token";
const FAILED_STATES = new Set(["fault"]);
// result codes that are not failures: "ok", and "stopped" (the operator pressed Stop)
const BENIGN_RESULTS = new Set(["ok", "success", "stopped"]);
const isFailure = (result) => Boolean(result) && !BENIGN_RESULTS.has(result);

const $ = (id) => document.getElementById(id);
const ui = {
  state: $("state"), phase: $("phase"), result: $("result"), link: $("link"), rate: $("rate"),
  alarm: $("alarm"), alarmText: $("alarm-text"), commandMsg: $("command-msg"),
  token: $("token"), viser: $("viser"), canvas: $("wrench"),
};

// ---- token -------------------------------------------------------------------------------
function token() { return localStorage.getItem(TOKEN_KEY) || ""; }
// `pipebolt demo` prints the dashboard's address with #token=...: the fragment never reaches
// the server (nor its logs); keep the token and drop it from the address bar
const fromUrl = new URLSearchParams(location.hash.slice(1)).get("token");
const view3dFromUrl = new URLSearchParams(location.hash.slice(1)).get("view3d");
if (["auto", "on", "off"].includes(view3dFromUrl)) view3d.setMode(view3dFromUrl);
if (fromUrl || view3dFromUrl) { if (fromUrl) localStorage.setItem(TOKEN_KEY, fromUrl); history.replaceState(null, "", location.pathname); }
ui.token.value = token();
function applyToken(ev) {
  if (ev) ev.preventDefault();
  localStorage.setItem(TOKEN_KEY, ui.token.value.trim());
  login();
}
$("token-form").addEventListener("submit", applyToken);
ui.token.addEventListener("keydown", (ev) => { if (ev.key === "Enter") applyToken(ev); });

// ---- login: the cookie, the role, which buttons apply -------------------------------------
const ROLE_NEEDS = {  // button -> the route it calls ("METHOD /path" as GET /whoami lists them)
  start: "POST /start", calibrate: "POST /calibrate", reset: "POST /reset",
  "gains-apply": "PUT /gains",
};
let whoami = null;
const may = (route) => Boolean(whoami && whoami.allowed.includes(route.replace(" /", ` ${API}/`)));
async function login() {
  const r = token() ? await api("POST", "/session") : { ok: false, status: 401, data: null };
  whoami = r.ok ? r.data : null;
  const who = $("whoami");
  who.textContent = whoami ? `${whoami.name} (${whoami.role})` : (token() ? "token refused" : "not logged in");
  who.className = whoami ? "in" : "muted";
  for (const [id, route] of Object.entries(ROLE_NEEDS)) {
    const el = $(id);
    if (!el) continue;
    el.disabled = !may(route);
    el.title = el.disabled ? `needs a role that may ${route}` : "";
  }
  document.dispatchEvent(new CustomEvent("pipebolt:login", { detail: whoami }));
  telemetry.reconnectNow();
  if (viserUrl) { viserUrl = view3d.url(); if (view3dOn) ui.viser.src = viserUrl; }  // the cookie changed: reload the view
  if (!gainSpec) loadConfig(); else loadGains();
  loadRuns();
}

// ---- REST ----------------------------------------------------------------------------------
async function api(method, path, body) {
  const headers = {};
  if (token()) headers.Authorization = `Bearer ${token()}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let res;
  try {
    res = await fetch(API + path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (err) {
    alarms.set("server", `server unreachable: ${err.message}`);
    return { ok: false, status: 0, data: { detail: "server unreachable" } };
  }
  alarms.clear("server");
  let data = null;
  const text = await res.text();
  try { data = text ? JSON.parse(text) : null; } catch { data = { detail: text }; }
  if (res.status === 503) alarms.set("unreachable", `controller unreachable: ${detailText(data)}`);
  else if (res.ok) alarms.clear("unreachable");
  return { ok: res.ok, status: res.status, data };
}

function detailText(data) {
  if (!data) return "";
  const d = data.detail;
  if (typeof d === "string") return d;
  if (Array.isArray(d)) return d.map((e) => e.msg || JSON.stringify(e)).join("; ");
  if (d && typeof d === "object") return d.msg || d.error || JSON.stringify(d);
  return data.error || JSON.stringify(data);
}

// ---- alarms: fault, 503, failed run results ----------------------------------------------
const alarms = {
  items: new Map(),
  dismissed: new Set(),
  set(key, text) {
    if (this.items.get(key) === text) return;
    this.items.set(key, text); this.dismissed.delete(key); this.render();
  },
  clear(key) { if (this.items.delete(key)) this.render(); },
  render() {
    const shown = [...this.items].filter(([k]) => !this.dismissed.has(k)).map(([, t]) => t);
    ui.alarm.hidden = shown.length === 0;
    ui.alarmText.textContent = shown.join(" | ");
  },
};
$("alarm-close").addEventListener("click", () => {
  for (const k of alarms.items.keys()) alarms.dismissed.add(k);
  alarms.render();
});

// ---- commands -------------------------------------------------------------------------------
async function command(name) {
  ui.commandMsg.textContent = `${name}...`;
  const r = await api("POST", `/${name}`);
  let msg;
  if (r.ok) msg = `${name}: accepted`;
  else if (r.status === 401) msg = `${name}: token missing or wrong (401)`;
  else if (r.status === 403) msg = `${name}: needs the ${r.data.needed_role} role; this token is ${r.data.role} (403)`;
  else if (r.status === 409) msg = `${name} refused: ${detailText(r.data)}`;
  else if (r.status === 503) msg = `${name}: controller unreachable`;
  else msg = `${name} failed (${r.status}): ${detailText(r.data)}`;
  ui.commandMsg.textContent = msg;
  if (r.status === 401 && name === "stop") alarms.set("stop", "STOP was not accepted: enter the token");
  else if (name === "stop" && r.ok) alarms.clear("stop");
  return r;
}
for (const name of ["start", "calibrate", "reset"]) $(name).addEventListener("click", () => command(name));
$("stop").addEventListener("click", () => command("stop"));
document.addEventListener("keydown", (ev) => { if (ev.key === "Escape") command("stop"); });

// ---- state display ---------------------------------------------------------------------------
let lastResult = null;
function showState(s) {
  if (s.state !== undefined) {
    ui.state.textContent = s.state;
    ui.state.className = `badge ${s.state}`;
    if (FAILED_STATES.has(s.state)) {
      const reason = (s.fault && s.fault.reason) || s.reason || "";
      alarms.set("fault", `FAULT${reason ? ": " + reason : ""}`);
    } else alarms.clear("fault");
  }
  if (typeof leaseShowState === "function") leaseShowState(s);  // web/lease.js
  if (s.phase !== undefined) ui.phase.textContent = s.phase || "-";
  if (s.result !== undefined) {
    ui.result.textContent = s.result || "-";
    if (s.result !== lastResult) {
      lastResult = s.result;
      if (isFailure(s.result)) alarms.set("result", `run failed: ${s.result}`);
      else alarms.clear("result");
      if (s.result) loadRuns();
    }
  }
}

async function pollStatus() {
  if (!telemetry.fresh()) {
    const r = await api("GET", "/status");
    if (r.ok) showState(r.data);
  }
  setTimeout(pollStatus, STATUS_POLL_S * 1000);
}

// ---- telemetry websocket with backoff ----------------------------------------------------------
const telemetry = {
  ws: null, backoff: 0.5, timer: null, lastMsg: 0, bytes: 0, bytesT0: performance.now(),
  url() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const q = new URLSearchParams({ rate_hz: String(TELEMETRY_RATE_HZ) });  // token: the cookie
    return `${proto}//${location.host}${API}/telemetry?${q}`;
  },
  fresh() { return performance.now() - this.lastMsg < 2000; },
  connect() {
    clearTimeout(this.timer);
    const ws = new WebSocket(this.url());
    this.ws = ws;
    ws.onopen = () => { this.backoff = 0.5; setLink(true); alarms.clear("telemetry"); };
    ws.onmessage = (ev) => {
      this.bytes += ev.data.length;
      this.lastMsg = performance.now();
      let msg;
      try { msg = JSON.parse(ev.data); } catch { return; }
      onMessage(msg);
    };
    ws.onclose = (ev) => {
      if (this.ws !== ws) return;
      setLink(false);
      if (ev.code === 1008) alarms.set("telemetry", `telemetry refused: ${ev.reason || "token missing or wrong"}`);
      this.timer = setTimeout(() => this.connect(), this.backoff * 1000);
      this.backoff = Math.min(this.backoff * 2, 10);
    };
  },
  reconnectNow() {
    const old = this.ws; this.ws = null;
    if (old) old.close();
    this.backoff = 0.5; this.connect();
  },
};
function setLink(up) {
  ui.link.textContent = up ? "telemetry: live" : "telemetry: offline";
  ui.link.className = `link ${up ? "up" : "down"}`;
}
setInterval(() => {
  const now = performance.now();
  const kbps = telemetry.bytes / 1024 / ((now - telemetry.bytesT0) / 1000);
  ui.rate.textContent = `${kbps.toFixed(1)} kB/s`;
  telemetry.bytes = 0; telemetry.bytesT0 = now;
}, 2000);

function onMessage(msg) {
  if (msg.type === "stream") return;
  if (msg.type === "event") { onEvent(msg); return; }
  showState(msg);
  if (msg.state === "fault" && msg.fault) showState({ state: "fault", fault: msg.fault });
  if (Array.isArray(msg.wrench) && typeof msg.t === "number") plot.add(msg.t, msg.wrench);
}

function onEvent(ev) {
  const kind = ev.event || ev.name || ev.kind || "";
  if (typeof leaseOnEvent === "function") leaseOnEvent(ev);  // web/lease.js
  if (kind === "link_down") alarms.set("unreachable", `controller unreachable: ${ev.reason || "link down"}`);
  if (kind === "link_up") alarms.clear("unreachable");
  if (/fault/i.test(kind)) alarms.set("fault", `FAULT: ${ev.reason || ev.message || kind}`);
  if (ev.result !== undefined) showState({ result: ev.result });
  if (/run|done|finish/i.test(kind)) loadRuns();
}

// ---- wrench plot (canvas, by hand) -------------------------------------------------------------
const plot = {
  t: [], w: [], dirty: false,
  add(t, wrench) {
    const n = this.t.length;
    if (n && t < this.t[n - 1] - 1e-6) { this.t = []; this.w = []; }  // a new run: robot time restarts
    else if (n && t === this.t[n - 1]) return;
    this.t.push(t); this.w.push(wrench.slice(0, 6));
    const cut = t - PLOT_WINDOW_S;
    let k = 0;
    while (k < this.t.length && this.t[k] < cut) k++;
    if (k) { this.t.splice(0, k); this.w.splice(0, k); }
    this.dirty = true;
  },
};
const COLORS = ["#d62728", "#2ca02c", "#1f77b4"];

function niceRange(lo, hi) {
  if (!isFinite(lo) || !isFinite(hi)) return [-1, 1];
  if (hi - lo < 1e-9) { lo -= 0.5; hi += 0.5; }
  const pad = (hi - lo) * 0.08;
  return [lo - pad, hi + pad];
}
function ticks(lo, hi, n) {
  const step0 = (hi - lo) / n, mag = 10 ** Math.floor(Math.log10(step0));
  const step = [1, 2, 5, 10].map((m) => m * mag).find((s) => s >= step0);
  const out = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi; v += step) out.push(Math.abs(v) < step * 1e-6 ? 0 : v);
  return out;
}

function drawPanel(ctx, x0, y0, w, h, offset, label, names) {
  const ts = plot.t, ws = plot.w;
  ctx.strokeStyle = "#d9dce1"; ctx.strokeRect(x0, y0, w, h);
  ctx.fillStyle = "#1d2125"; ctx.font = "12px system-ui"; ctx.fillText(label, x0 + 4, y0 + 14);
  names.forEach((nm, i) => { ctx.fillStyle = COLORS[i]; ctx.fillText(nm, x0 + w - 110 + i * 36, y0 + 14); });
  if (ts.length < 2) return;
  const tEnd = ts[ts.length - 1], tStart = Math.max(ts[0], tEnd - PLOT_WINDOW_S);
  let lo = Infinity, hi = -Infinity;
  for (const row of ws) for (let i = 0; i < 3; i++) { lo = Math.min(lo, row[offset + i]); hi = Math.max(hi, row[offset + i]); }
  [lo, hi] = niceRange(lo, hi);
  const X = (t) => x0 + ((t - tStart) / Math.max(tEnd - tStart, 1e-6)) * w;
  const Y = (v) => y0 + h - ((v - lo) / (hi - lo)) * h;
  ctx.fillStyle = "#6b7280"; ctx.strokeStyle = "#eef0f3";
  for (const v of ticks(lo, hi, 4)) {
    ctx.beginPath(); ctx.moveTo(x0, Y(v)); ctx.lineTo(x0 + w, Y(v)); ctx.stroke();
    ctx.fillText(String(+v.toPrecision(3)), x0 - 40, Y(v) + 4);
  }
  for (const t of ticks(tStart, tEnd, 6)) ctx.fillText(`${+t.toFixed(1)}`, X(t) - 8, y0 + h + 14);
  for (let i = 0; i < 3; i++) {
    ctx.strokeStyle = COLORS[i]; ctx.lineWidth = 1.5; ctx.beginPath();
    ts.forEach((t, k) => { const px = X(t), py = Y(ws[k][offset + i]); k ? ctx.lineTo(px, py) : ctx.moveTo(px, py); });
    ctx.stroke(); ctx.lineWidth = 1;
  }
}

function drawPlot() {
  const c = ui.canvas, dpr = window.devicePixelRatio || 1;
  const w = c.clientWidth, h = c.clientHeight;
  if (c.width !== Math.round(w * dpr) || c.height !== Math.round(h * dpr)) {
    c.width = Math.round(w * dpr); c.height = Math.round(h * dpr); plot.dirty = true;
  }
  if (!plot.dirty) return;
  plot.dirty = false;
  const ctx = c.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  const left = 46, right = 8, ph = (h - 60) / 2;
  drawPanel(ctx, left, 6, w - left - right, ph, 0, "force [N]", ["fx", "fy", "fz"]);
  drawPanel(ctx, left, 30 + ph, w - left - right, ph, 3, "torque [N·m]", ["tx", "ty", "tz"]);
  ctx.fillStyle = "#6b7280"; ctx.fillText("t [s]", w - 40, h - 2);
}
setInterval(drawPlot, 1000 / PLOT_DRAW_HZ);

// ---- gains editor ---------------------------------------------------------------------------------
// Built from GET /config: the axis names and, per gain field, its size (6 or 1), units and bounds.
const gainsForm = $("gains-form");
let gainSpec = null;   // {axes, bounds: {name: {size, units, gt, ge, allowed, description}}}
let gainsShown = null;
const gainNames = (size) => Object.keys(gainSpec.bounds).filter((n) => gainSpec.bounds[n].size === size);

function buildGainsEditor(cfg) {
  gainSpec = { axes: cfg.axes, bounds: cfg.gain_bounds };
  $("gains-axes").textContent = `${cfg.axes.join(", ")} (SI)`;
  $("gains-head").innerHTML = "<tr><th></th>" + cfg.axes.map((a) => `<th>${a}</th>`).join("") + "</tr>";
  const minAttr = (b) => (b.gt ?? b.ge) === null ? "" : ` min="${b.gt ?? b.ge}"`;
  const body = $("gains-rows");
  body.textContent = "";
  for (const name of gainNames(6)) {
    const b = gainSpec.bounds[name], tr = document.createElement("tr");
    tr.title = `${b.description}; each ${b.allowed}`;
    tr.innerHTML = `<th>${name}</th>` + cfg.axes.map((a, i) =>
      `<td><input type="number" step="any"${minAttr(b)} name="${name}" data-index="${i}" aria-label="${name} ${a} [${b.units[i >= 3 ? 1 : 0]}]"></td>`).join("") +
      `<td><span class="field-error" data-field="${name}"></span></td>`;
    body.appendChild(tr);
  }
  const scalars = $("gains-scalars");
  scalars.textContent = "";
  for (const name of gainNames(1)) {
    const b = gainSpec.bounds[name], row = document.createElement("div");
    row.className = "row"; row.title = `${b.description}; ${b.allowed}`;
    row.innerHTML = `<label for="g-${name}">${name} [${b.units[0]}]</label>` +
      `<input id="g-${name}" name="${name}" type="number" step="any"${minAttr(b)}>` +
      `<span class="field-error" data-field="${name}"></span>`;
    scalars.appendChild(row);
  }
}

function fillGains(g) {
  gainsShown = g;
  for (const name of gainNames(6)) {
    gainsForm.querySelectorAll(`input[name="${name}"]`).forEach((el) => { el.value = g[name][+el.dataset.index]; });
  }
  for (const name of gainNames(1)) $(`g-${name}`).value = g[name];
}
function clearGainErrors() {
  gainsForm.querySelectorAll(".field-error").forEach((el) => { el.textContent = ""; });
  gainsForm.querySelectorAll("input.invalid").forEach((el) => el.classList.remove("invalid"));
  $("gains-msg").textContent = "";
}
function showGainError(field, text) {
  const slot = gainsForm.querySelector(`.field-error[data-field="${field}"]`);
  if (!slot) { $("gains-msg").textContent = text; return; }
  slot.textContent = text;
  gainsForm.querySelectorAll(`input[name="${field}"]`).forEach((el) => el.classList.add("invalid"));
}
// 422 bodies: FastAPI's {detail: [{loc: ["body", field, ...], msg}]}, or {detail, field}.
function gainErrors(data) {
  const names = Object.keys(gainSpec.bounds), fields = new Set(names);
  const out = [];
  const d = data && data.detail;
  if (Array.isArray(d)) {
    for (const e of d) out.push([(e.loc || []).find((p) => fields.has(p)) || null, e.msg || String(e)]);
  } else {
    const field = (data && (data.field || (d && d.field))) || null;
    let text = detailText(data);
    out.push([fields.has(field) ? field : (names.find((f) => text.startsWith(f)) || null), text]);
  }
  return out;
}
// the first value outside its field's bounds, in words (null: all within)
function outOfBounds(name, vals) {
  const b = gainSpec.bounds[name];
  const i = vals.findIndex((v) => !(isFinite(v) && (b.gt === null || v > b.gt) && (b.ge === null || v >= b.ge)));
  if (i < 0) return null;
  const which = b.size === 6 ? `[${i}] (${gainSpec.axes[i]})` : "";
  return `${name}${which} = ${Number.isNaN(vals[i]) ? "empty" : vals[i]}: must be ${b.allowed}`;
}

async function loadGains() {
  if (!gainSpec) return;  // loadConfig loads them once the editor is built
  const r = await api("GET", "/gains");
  if (r.ok) { clearGainErrors(); fillGains(r.data); }
  else $("gains-msg").textContent = `gains: ${r.status === 401 ? "token needed" : detailText(r.data) || r.status}`;
}

gainsForm.addEventListener("submit", async (ev) => {
  ev.preventDefault();
  if (!gainSpec) return;
  clearGainErrors();
  const update = {};
  let bad = false;
  for (const name of Object.keys(gainSpec.bounds)) {
    const inputs = [...gainsForm.querySelectorAll(`input[name="${name}"]`)];
    const vals = inputs.map((el) => el.value.trim() === "" ? NaN : Number(el.value));
    const err = outOfBounds(name, vals);
    if (err) { showGainError(name, err); bad = true; continue; }
    const shown = gainsShown && (gainSpec.bounds[name].size === 6 ? gainsShown[name] : [gainsShown[name]]);
    if (!shown || vals.some((v, i) => v !== shown[i])) update[name] = gainSpec.bounds[name].size === 6 ? vals : vals[0];
  }
  if (bad) return;
  if (!Object.keys(update).length) { $("gains-msg").textContent = "nothing changed"; return; }
  const r = await api("PUT", "/gains", update);
  if (r.ok) { fillGains(r.data); $("gains-msg").textContent = `applied: ${Object.keys(update).join(", ")}`; }
  else if (r.status === 422) {
    for (const [field, text] of gainErrors(r.data)) showGainError(field, text);
    if (!$("gains-msg").textContent) $("gains-msg").textContent = "not applied: nothing changed";
  } else $("gains-msg").textContent = `not applied (${r.status}): ${detailText(r.data)}`;
});
$("gains-reload").addEventListener("click", loadGains);

// ---- runs -------------------------------------------------------------------------------------------
function pick(run, keys) { for (const k of keys) if (run[k] !== undefined && run[k] !== null) return run[k]; return ""; }
function fmtTime(v) {
  if (typeof v === "number") return new Date(v * (v < 1e12 ? 1000 : 1)).toLocaleString();
  return v ? String(v).replace("T", " ").slice(0, 19) : "";
}
const RUNS_SHOWN = 50;  // the table's rows; GET only those (each run costs the server's GIL)
async function loadRuns() {
  const r = await api("GET", `/runs?limit=${RUNS_SHOWN}`);
  const body = $("runs-rows");
  if (!r.ok) { body.innerHTML = `<tr><td colspan="5" class="muted">runs: ${r.status === 401 ? "token needed" : detailText(r.data) || r.status}</td></tr>`; return; }
  body.textContent = "";
  for (const run of (r.data || []).slice(0, RUNS_SHOWN)) {
    const id = pick(run, ["id", "run_id"]);
    const result = pick(run, ["result"]) || pick(run, ["state"]);
    const dur = pick(run, ["duration_s", "duration"]);
    const tr = document.createElement("tr");
    const cells = [id, fmtTime(pick(run, ["started_at", "start_time", "started", "created_at"])), result,
      dur === "" ? "" : `${(+dur).toFixed(1)} s`];
    for (const v of cells) { const td = document.createElement("td"); td.textContent = v; tr.appendChild(td); }
    if (isFailure(pick(run, ["result"]))) tr.children[2].className = "failed";
    const td = document.createElement("td");
    // the telemetry CSV, and the run as MCAP for Foxglove (docs/mcap.md)
    for (const [file, name] of [["telemetry.csv", `run-${id}-telemetry.csv`], ["run.mcap", `run-${id}.mcap`]]) {
      const a = document.createElement("a");
      a.href = `${API}/runs/${encodeURIComponent(id)}/${file}`; a.textContent = file;
      a.addEventListener("click", (ev) => downloadWithToken(ev, a.href, name));
      if (td.children.length) td.append(" ");
      td.appendChild(a);
    }
    tr.appendChild(td); body.appendChild(tr);
  }
  if (!body.children.length) body.innerHTML = `<tr><td colspan="5" class="muted">no runs yet</td></tr>`;
}
// A plain link cannot send the Bearer header; with a token, fetch and save the blob instead.
async function downloadWithToken(ev, href, name) {
  if (!token()) return;
  ev.preventDefault();
  const res = await fetch(href, { headers: { Authorization: `Bearer ${token()}` } });
  if (!res.ok) { ui.commandMsg.textContent = `download failed (${res.status})`; return; }
  const url = URL.createObjectURL(await res.blob());
  const a = document.createElement("a"); a.href = url; a.download = name; a.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}
$("runs-reload").addEventListener("click", loadRuns);

// ---- 3D view ---------------------------------------------------------------------------------------------
let viserUrl = null;
const view3dStart = view3d.initial();  // web/view.js: paused on a software renderer
let view3dOn = view3dStart.draw;
function showView3d(on, note) {
  view3dOn = on;
  ui.viser.src = on && viserUrl ? viserUrl : "about:blank";
  $("view-toggle").textContent = on ? "Pause 3D" : "Resume 3D";
  $("view-note").textContent = on ? "" : note;
  $("view-note").hidden = on || !note;
}
showView3d(view3dOn, view3dStart.note);
let configRetry = null;
async function loadConfig() {
  clearTimeout(configRetry);
  const r = await api("GET", "/config");
  if (!r.ok) { configRetry = setTimeout(loadConfig, 3000); return; }
  viserUrl = view3d.url();  // web/view.js: /view/ of this server, scene only
  showView3d(view3dOn, view3dOn ? "" : view3dStart.note);
  buildGainsEditor(r.data);
  loadGains();
}
$("view-toggle").addEventListener("click", () => {
  const on = !view3dOn;
  view3d.setMode(on ? "on" : "off");  // an explicit choice: kept for this browser
  showView3d(on, "3D view paused (your choice)");
});

// ---- start ----------------------------------------------------------------------------------------------
login();  // with the stored token: cookie, role, then config, gains, runs and the telemetry
pollStatus();
