"""Experiment for the stop's tail (docs/results.md, "Session 7"): the arm's URDF in a viser
server of its own process, moved at 30 Hz like the operator view, so that a browser draws the
same kind of scene while the web server has no 3D view in its process.

    python bench/exp_view_process.py 8099 &
    STOP_TRACE_NO_VIEW=1 STOP_BENCH_EXTRA_TAB=http://127.0.0.1:8099/ \
        python bench/bench_stop_latency.py --stops 600 --running 200
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import viser
from viser.extras import ViserUrdf

URDF = Path(__file__).resolve().parent.parent / "config" / "robots" / "rgm6" / "robot.urdf"


def main(port: int) -> None:
    server = viser.ViserServer(host="127.0.0.1", port=port)
    server.scene.add_grid("/grid", width=2.0, height=2.0, cell_size=0.1)
    arm = ViserUrdf(server, URDF, root_node_name="/robot", mesh_color_override=(200, 120, 40))
    n = len(arm.get_actuated_joint_names())
    print(f"ready on http://127.0.0.1:{port}/ ({n} joints)", flush=True)
    t0 = time.monotonic()
    while True:
        arm.update_cfg(0.2 * np.sin(time.monotonic() - t0 + np.arange(n)))
        time.sleep(1 / 30)


if __name__ == "__main__":
    main(int(sys.argv[1]))
