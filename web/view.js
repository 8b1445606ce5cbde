// The dashboard's 3D view: an iframe on /view/embed/<key>/ (the scene without viser's panel:
// the dashboard has the buttons and plots) and the camera preset buttons.
// The page key is random per dashboard; POST /api/v1/view/camera {client: key, preset} picks
// the preset of this dashboard's iframe only. A browser cannot send a header on the view's
// websocket, so the iframe's first load carries ?token=, which the server turns into the
// pipebolt_token cookie (and redirects to the address without it). Loaded before app.js.
"use strict";

const view3d = {
  key: Array.from(crypto.getRandomValues(new Uint8Array(12)), (b) => b.toString(16).padStart(2, "0")).join(""),
  url() {
    const t = localStorage.getItem("pipebolt.token") || "";
    return `/view/embed/${this.key}/` + (t ? `?token=${encodeURIComponent(t)}` : "");
  },
  async camera(preset) {
    const msg = document.getElementById("view-camera-msg");
    const r = await api("POST", "/view/camera", { client: this.key, preset });
    msg.textContent = r.ok ? `camera: ${preset.replace("_", "-")}` : `camera: ${r.status === 401 ? "token needed" : detailText(r.data) || r.status}`;
    document.querySelectorAll("[data-camera]").forEach((b) => b.classList.toggle("active", r.ok && b.dataset.camera === preset));
  },
};
document.querySelectorAll("[data-camera]").forEach((b) => b.addEventListener("click", () => view3d.camera(b.dataset.camera)));
