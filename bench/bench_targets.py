"""The demo's quality targets over hole offsets of 5 mm in eight directions (plus the centre):
success, search time, Fz RMS error while searching (target <= 0.5 N), and the screw_in lateral
force ratio last quarter / first quarter (target <= 0.4). Baseline for the search time: the
same spiral's time to reach the offset radius, computed from its geometry.

Run: python bench/bench_targets.py [--radius-mm 5]. Prints figures; asserts nothing.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from controller.spiral import ConstantSpeedSpiral
from pipebolt.demo import run_demo
from pipebolt.settings import load_config, with_updates


def main() -> None:
    radius = 5.0
    if "--radius-mm" in sys.argv:
        radius = float(sys.argv[sys.argv.index("--radius-mm") + 1])
    app = load_config()
    s = app.controller.search
    spiral = ConstantSpeedSpiral(s.pitch_m, s.path_speed_mps)
    rows = []
    offsets = [(0.0, 0.0)] + [
        (radius * math.cos(a), radius * math.sin(a)) for a in np.linspace(0, 2 * math.pi, 9)[:-1]
    ]
    for i, (x, y) in enumerate(offsets):
        sim = with_updates(
            app.sim, {"seed": 100 + i, "uncertainty": {"hole_offset_m": [x / 1e3, y / 1e3, 0.0]}}
        )
        r = run_demo(app.model_copy(update={"sim": sim}), None)
        geo = spiral.time_to_radius(max(math.hypot(x, y) / 1e3 - s.capture_radius_m, 0.0))
        rows.append((x, y, r, geo))
        print(
            f"offset ({x:+5.2f}, {y:+5.2f}) mm  tilt {r['hole_tilt_deg']:.2f} deg: "
            f"{r['result']:<14} "
            f"search {r['search_time_s'] or float('nan'):5.2f} s (spiral geometry {geo:5.2f} s)  "
            f"fz rms {r.get('search_fz_rms_error_N') or float('nan'):.3f} N  "
            f"lateral ratio {r.get('screw_in_lateral_ratio') or float('nan'):.3f}  "
            f"real-time x{r['realtime_factor']:.1f}",
            flush=True,
        )
    ok = sum(r["success"] for _, _, r, _ in rows)
    fz = [r["search_fz_rms_error_N"] for _, _, r, _ in rows if r.get("search_fz_rms_error_N")]
    lat = [r["screw_in_lateral_ratio"] for _, _, r, _ in rows if r.get("screw_in_lateral_ratio")]
    st = [r["search_time_s"] / g for _, _, r, g in rows if r["search_time_s"] and g > 0]
    print(
        f"success {ok}/{len(rows)}; fz rms median {np.median(fz):.3f} N, max {max(fz):.3f} N; "
        f"lateral ratio median {np.median(lat):.3f}, max {max(lat):.3f}; "
        f"search time / spiral geometry median {np.median(st):.2f}"
    )


if __name__ == "__main__":
    main()
