// The dashboard's 3D view: an iframe on /view/embed/<key>/ (the scene without viser's panel:
// the dashboard has the buttons and plots) and the camera preset buttons.
// The page key is random per dashboard; POST /api/v1/view/camera {client: key, preset} picks
// the preset of this dashboard's iframe only. A browser cannot send a header on the view's
// websocket, so the iframe's first load carries ?token=, which the server turns into the
// pipebolt_token cookie (and redirects to the address without it). Loaded before app.js.
//
// Software WebGL (SwiftShader, llvmpipe: a station without a usable GPU) draws the scene on the
// CPU, and a same-origin iframe shares the dashboard's main thread: it froze the page for
// 0.5-16 s at a time on a 2-core box (docs/link-protocol.md), and with it the Stop button, the
// Escape key and the link lease. So on such a renderer the view starts paused ("auto"), with a
// note; Resume 3D draws it anyway. The choice is kept per browser: localStorage
// "pipebolt.view3d" = "auto" | "on" | "off", also set by the address's fragment #view3d=on.
"use strict";

const view3d = {
  key: Array.from(crypto.getRandomValues(new Uint8Array(12)), (b) => b.toString(16).padStart(2, "0")).join(""),
  url() {
    const t = localStorage.getItem("pipebolt.token") || "";
    return `/view/embed/${this.key}/` + (t ? `?token=${encodeURIComponent(t)}` : "");
  },
  MODE_KEY: "pipebolt.view3d",
  mode() {
    const m = localStorage.getItem(this.MODE_KEY);
    return m === "on" || m === "off" ? m : "auto";
  },
  setMode(m) { localStorage.setItem(this.MODE_KEY, m); },
  // the renderer WebGL would draw with, or "" where the browser does not say (then: not software)
  renderer() {
    try {
      const gl = document.createElement("canvas").getContext("webgl2") || document.createElement("canvas").getContext("webgl");
      if (!gl) return "no WebGL";
      const info = gl.getExtension("WEBGL_debug_renderer_info");
      const name = info ? gl.getParameter(info.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
      gl.getExtension("WEBGL_lose_context")?.loseContext();
      return String(name || "");
    } catch (e) { return ""; }
  },
  software(name) { return /swiftshader|llvmpipe|softpipe|software|no webgl/i.test(name); },
  // whether the view starts drawn, and the note shown when it does not
  initial() {
    const m = this.mode();
    if (m !== "auto") return { draw: m === "on", note: m === "off" ? "3D view paused (your choice)" : "" };
    const name = this.renderer();
    if (!this.software(name)) return { draw: true, note: "" };
    return { draw: false, note: `3D view paused: this browser draws WebGL in software (${name}), which stalls the page, its Stop button and the link lease. Resume 3D draws it anyway; "open 3D view" draws it in its own tab.` };
  },
  async camera(preset) {
    const msg = document.getElementById("view-camera-msg");
    const r = await api("POST", "/view/camera", { client: this.key, preset });
    msg.textContent = r.ok ? `camera: ${preset.replace("_", "-")}` : `camera: ${r.status === 401 ? "token needed" : detailText(r.data) || r.status}`;
    document.querySelectorAll("[data-camera]").forEach((b) => b.classList.toggle("active", r.ok && b.dataset.camera === preset));
  },
};
document.querySelectorAll("[data-camera]").forEach((b) => b.addEventListener("click", () => view3d.camera(b.dataset.camera)));
