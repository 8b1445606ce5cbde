// The audit panel: the latest mutating requests (GET /api/v1/audit), shown to engineers only.
// Uses app.js's api(); shown or hidden on its "pipebolt:login" event. Refreshes every
// AUDIT_POLL_S while shown; "Older" pages back with ?before=.
"use strict";

const AUDIT_POLL_S = 5;
const AUDIT_PAGE = 25;
const audit = { timer: null, before: null, shown: false };

function auditRow(e) {
  const tr = document.createElement("tr");
  const cells = [e.at.replace("T", " ").slice(0, 19), e.who === "-" ? "-" : `${e.who} (${e.role})`,
    e.client, e.route, String(e.status), e.detail];
  for (const v of cells) { const td = document.createElement("td"); td.textContent = v; tr.appendChild(td); }
  if (e.status >= 400) tr.children[4].className = "refused";
  tr.title = `body sha256 ${e.body_sha256}`;
  return tr;
}

async function loadAudit(older = false) {
  clearTimeout(audit.timer);
  if (!audit.shown) return;
  const q = new URLSearchParams({ limit: String(AUDIT_PAGE) });
  if (older && audit.before) q.set("before", String(audit.before));
  const r = await api("GET", `/audit?${q}`);
  const body = document.getElementById("audit-rows");
  if (!r.ok) {
    body.innerHTML = `<tr><td colspan="6" class="muted">audit: ${detailText(r.data) || r.status}</td></tr>`;
  } else {
    body.textContent = "";
    for (const e of r.data.entries) body.appendChild(auditRow(e));
    if (!r.data.entries.length) body.innerHTML = `<tr><td colspan="6" class="muted">no entries</td></tr>`;
    audit.before = r.data.next_before;
    document.getElementById("audit-older").disabled = !audit.before;
  }
  if (!older) audit.timer = setTimeout(loadAudit, AUDIT_POLL_S * 1000);
}

document.addEventListener("pipebolt:login", (ev) => {
  const me = ev.detail;
  audit.shown = Boolean(me && me.allowed.includes(`GET ${API}/audit`));
  document.getElementById("audit-panel").hidden = !audit.shown;
  loadAudit();
});
document.getElementById("audit-reload").addEventListener("click", () => loadAudit());
document.getElementById("audit-older").addEventListener("click", () => loadAudit(true));
