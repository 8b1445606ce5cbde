// The operator-link lease (docs/link-protocol.md): this page renews it by itself while it is
// open, and shows a lost link with a Resume button. Loaded after app.js (it uses its
// `telemetry`, `api`, `command` and `token`), hooked in by leaseShowState / leaseOnEvent.
//
// Renewals travel on two independent TCP connections, so that one stalled connection (a lost
// segment holds everything behind it until TCP retransmits it) does not starve the lease:
// - a small frame on the telemetry websocket every HEARTBEAT_WS_S (any frame counts);
// - POST /api/v1/heartbeat every HEARTBEAT_HTTP_S, at most HTTP_IN_FLIGHT at once: while one
//   waits on a stalled connection the next goes out on another (the browser opens a second
//   keep-alive connection for it), so a stall holds back at most one of them.
"use strict";

const HEARTBEAT_WS_S = 0.25;      // at most link_timeout_s / 4 (default timeout 1 s)
const HEARTBEAT_HTTP_S = 0.5;
const HTTP_IN_FLIGHT = 2;         // never a queue of them: a dead link costs two requests
const HEARTBEAT_FRAME = JSON.stringify({ type: "heartbeat" });

const lease = {
  banner: null, text: null, resume: null, httpInFlight: 0, paused: false, lastLoss: null,
  build() {
    const b = document.createElement("div");
    b.id = "lease-banner"; b.className = "alarm warn"; b.setAttribute("role", "alert"); b.hidden = true;
    const t = document.createElement("span"); t.id = "lease-text";
    const r = document.createElement("button"); r.id = "resume"; r.type = "button";
    r.textContent = "Resume"; r.title = "continue the paused run where it stopped";
    r.addEventListener("click", () => this.doResume());
    b.append(t, r);
    const alarm = document.getElementById("alarm");
    alarm.parentNode.insertBefore(b, alarm.nextSibling);
    this.banner = b; this.text = t; this.resume = r;
  },
  show(text, canResume) {
    this.text.textContent = text;
    this.resume.hidden = !canResume;
    this.banner.hidden = false;
  },
  hide() { this.banner.hidden = true; },
  async doResume() {
    this.resume.disabled = true;
    const r = await command("resume");
    this.resume.disabled = false;
    if (r.ok) { this.paused = false; this.hide(); }
  },
  describe(loss) {
    if (!loss) return "operator link lost";
    const age = typeof loss.age_s === "number" ? ` (no renewal for ${loss.age_s.toFixed(2)} s)` : "";
    return `operator link lost during ${loss.phase || "the run"}${age}`;
  },
  onState(s) {
    if (s.lease && s.lease.last_loss) this.lastLoss = s.lease.last_loss;
    if (s.state === undefined) return;
    if (s.state === "paused") {
      this.paused = true;
      this.show(`${this.describe(this.lastLoss)}: the arm holds, the run is paused. Resume or Stop.`, true);
    } else if (this.paused) { this.paused = false; this.hide(); }
  },
  onEvent(ev) {
    if (ev.kind === "link_lost") {
      this.lastLoss = ev;
      if (ev.action === "hold") this.show(`${this.describe(ev)}: the arm holds, the run is paused. Resume or Stop.`, true);
      else if (ev.action === "retract") this.show(`${this.describe(ev)}: the run ends, the arm retracts.`, false);
      else this.show(`${this.describe(ev)}: the run continued.`, false);
    } else if (ev.kind === "resumed" || ev.kind === "link_restored") {
      if (!this.paused) this.hide();
    } else if (ev.kind === "run_started") this.hide();
  },
  beatWs() {
    const ws = telemetry.ws;
    if (ws && ws.readyState === WebSocket.OPEN) ws.send(HEARTBEAT_FRAME);
  },
  async beatHttp() {
    if (this.httpInFlight >= HTTP_IN_FLIGHT || !token()) return;
    this.httpInFlight += 1;
    const abort = new AbortController();  // a request stuck on a dead connection must not
    const timer = setTimeout(() => abort.abort(), 2000);  // stop the heartbeats for good
    try {
      await fetch(`${API}/heartbeat`, { method: "POST", headers: { Authorization: `Bearer ${token()}` }, signal: abort.signal });
    } catch { /* the next one will tell */ }
    clearTimeout(timer);
    this.httpInFlight -= 1;
  },
};
lease.build();
setInterval(() => lease.beatWs(), HEARTBEAT_WS_S * 1000);
setInterval(() => lease.beatHttp(), HEARTBEAT_HTTP_S * 1000);
function leaseShowState(s) { lease.onState(s); }
function leaseOnEvent(ev) { lease.onEvent(ev); }
