"""Record the process-data bytes of drive 1, drive 3 and the Axia80 (positions 1, 3, 7) over the
virtual bus, for tests/test_ethercat_recorded.py: the CiA 402 enable walk, a drive fault and its
quick stop, the recovery with the fault reset edge, the Axia80 bias pulse, a stalled sensor.

Run (root): python tests/data/ethercat/record.py   -> tests/data/ethercat/vectors.json
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from backends.ethercat import activation  # noqa: E402
from backends.ethercat.backend import EtherCATBackend  # noqa: E402
from backends.ethercat.config import load_ethercat_config  # noqa: E402
from backends.vbus.control import request  # noqa: E402
from pipebolt.rig import load_kinematics  # noqa: E402
from pipebolt.settings import load_config  # noqa: E402

POSITIONS = (1, 3, 7)


class Recording(EtherCATBackend):
    """The backend, writing down every frame's bytes for the positions above."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.events: list[dict] = []
        self.phase = "configure"
        img = self.img
        send, receive = img.send, img.receive

        def recorded_send() -> None:
            ev = {"phase": self.phase, "dir": "tx"}
            ev.update({str(p): img.out[p - 1].hex() for p in POSITIONS})
            self.events.append(ev)
            send()

        def recorded_receive() -> int:
            wkc = receive()
            ev = {"phase": self.phase, "dir": "rx", "wkc": wkc}
            ev.update({str(p): img.slaves[p - 1].input.hex() for p in POSITIONS})
            self.events.append(ev)
            return wkc

        img.send, img.receive = recorded_send, recorded_receive
        enable = activation.enable

        def recorded_enable(*args) -> None:
            saved, self.phase = self.phase, self.phase + "/enable"
            try:
                enable(*args)
            finally:
                self.phase = saved

        activation.enable = recorded_enable


def cycles(b, q, n, until_fault=False):
    for _ in range(n):
        m = b.read()
        b.write(q)
        if until_fault and not m.ok:
            return m
    return None


def main() -> None:
    name = f"mstrec{os.getpid() % 1000}"
    run = [sys.executable, "-m", "pipebolt.cli", "vbus"]
    out = subprocess.run([*run, "up", "--name", name], capture_output=True, text=True, cwd=ROOT)
    ifname = out.stdout.strip().splitlines()[-1].split(": ", 1)[1]
    control = f"/run/pipebolt-vbus/{name}/control.sock"
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    app = load_config()
    b = Recording(load_ethercat_config(), ifname, load_kinematics(app).velocity_limit)
    try:
        b.configure()
        b.phase = "activate"
        b.activate()
        q = b.q.copy()
        b.phase = "hold"
        cycles(b, q, 5)
        b.phase = "drive_fault"
        request(control, "drive_fault", 3, "0x2310")
        cycles(b, q, 50, until_fault=True)
        cycles(b, q, 3)
        b.phase = "recover"
        b.activate()
        q = b.q.copy()
        b.phase = "bias"
        b.bias_sensor()
        for _ in range(50):
            b.read()
            b.write(q)
            if not b.bias_busy:
                break
        cycles(b, q, 3)
        b.phase = "stall"
        request(control, "sensor_stall")
        cycles(b, q, 50, until_fault=True)
        cycles(b, q, 2)
        data = {
            "source": "pipebolt vbus + EtherCATBackend (tests/data/ethercat/record.py)",
            "positions": list(POSITIONS),
            "counts_per_force": b.calibration.counts_per_force,
            "counts_per_torque": b.calibration.counts_per_torque,
            "sensor_stale_cycles": b.cfg.sensor_stale_cycles,
            "events": [e for e in b.events if e["phase"] != "configure"],
        }
    finally:
        b.close()
        subprocess.run([*run, "down", "--name", name], capture_output=True, cwd=ROOT)
    path = Path(__file__).with_name("vectors.json")
    path.write_text(json.dumps(data, indent=0) + "\n")
    print(f"{len(data['events'])} events -> {path}")


if __name__ == "__main__":
    main()
