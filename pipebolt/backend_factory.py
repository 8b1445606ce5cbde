"""Build the backend a rig drives: the simulator, or an EtherCAT cell.

`make_backend(app, kind, kin=..., **opts)` returns it configured and active. The two kinds
live differently: a simulated cell is made anew for every run (it draws its hole, bias and
noise from the run's seed), a hardware cell once per process and reused by every run (its
hole is where it is). `backends.ethercat` is imported only when asked for.
"""

from __future__ import annotations

import argparse
import importlib
from pathlib import Path

import numpy as np

from backends.sim.backend import SimBackend
from controller.backend import Backend, BackendState
from controller.errors import ConfigError
from controller.kinematics import Kinematics
from controller.payload import nominal_payload
from controller.task import hole_frame

from . import CONFIG_DIR
from .settings import AppConfig

BACKENDS = ("sim", "ethercat")
PER_RUN = ("sim",)  # made anew for each run; the others once per process
DEFAULT_ETHERCAT_CONFIG = CONFIG_DIR / "ethercat.toml"


def make_backend(app: AppConfig, kind: str = "sim", *, kin: Kinematics, **opts) -> Backend:
    """A configured, active backend of `kind` (one of BACKENDS). kin: the robot model (the
    simulator shares it with the controller). opts: ethercat takes ifname and config_path."""
    if kind == "sim":
        if opts:
            raise ConfigError(f"the sim backend takes no options; got {', '.join(opts)}")
        backend: Backend = _sim(app, kin)
    elif kind == "ethercat":
        backend = _ethercat(app, kin, **opts)
    else:
        raise ConfigError(f"unknown backend {kind!r}; backends are: {', '.join(BACKENDS)}")
    if backend.state == BackendState.UNCONFIGURED:
        backend.configure()
    if backend.state == BackendState.INACTIVE:
        backend.activate()
    return backend


def release(backend: Backend) -> None:
    """Done with a backend: disable it (a hardware cell holds, its drives off) and close it."""
    backend.deactivate()
    backend.close()


def _sim(app: AppConfig, kin: Kinematics) -> SimBackend:
    c = app.controller
    mass, com = nominal_payload(kin.urdf_path, c.robot.sensor_frame)
    oMhole = hole_frame(c.task.hole_position_base, c.task.hole_normal_base)
    q_home = kin.q_home if kin.q_home is not None else np.zeros(kin.nq)
    return SimBackend(app.sim, kin, q_home, oMhole, (mass, com), dt=c.dt)


def _ethercat(
    app: AppConfig,
    kin: Kinematics,
    ifname: str | None = None,
    config_path: str | Path = DEFAULT_ETHERCAT_CONFIG,
) -> Backend:
    if not ifname:
        raise ConfigError(
            "the ethercat backend needs --ifname IF, the network interface of the EtherCAT bus "
            "(`ip link` lists them; `pipebolt vbus up` prints the virtual bus's)"
        )
    try:
        module = importlib.import_module("backends.ethercat")
    except ImportError as exc:
        raise ConfigError(
            f"the ethercat backend could not be loaded ({exc}); it needs pysoem, a "
            "dependency of pipebolt: reinstall with `python3 run.py --help` or "
            "`pip install -e .`"
        ) from None
    return module.build_backend(app, kin, ifname=ifname, config_path=Path(config_path))


# ---- the command-line options of `demo`, `serve` and the controller process ------------------
def add_backend_options(parser) -> None:
    """--backend, --ifname, --ethercat-config on an argparse parser or group."""
    parser.add_argument(
        "--backend", choices=BACKENDS, default="sim", help="what the controller drives"
    )
    parser.add_argument("--ifname", default=None, help="EtherCAT network interface (ethercat)")
    parser.add_argument(
        "--ethercat-config",
        type=Path,
        default=DEFAULT_ETHERCAT_CONFIG,
        metavar="PATH",
        help="EtherCAT bus configuration (ethercat; default: config/ethercat.toml)",
    )


def backend_options(args: argparse.Namespace) -> dict:
    """The factory's opts for the parsed options; ConfigError when they do not fit the kind."""
    if args.backend == "sim":
        if args.ifname:
            raise ConfigError("--ifname is an option of --backend ethercat, not of sim")
        return {}
    if not args.ifname:
        raise ConfigError(
            f"--backend {args.backend} needs --ifname IF, the network interface of the bus"
        )
    return {"ifname": args.ifname, "config_path": args.ethercat_config}


def backend_argv(kind: str, opts: dict) -> list[str]:
    """The same choice as command-line arguments, for a child controller process."""
    argv = ["--backend", kind]
    if opts.get("ifname"):
        argv += ["--ifname", opts["ifname"]]
    if opts.get("config_path"):
        argv += ["--ethercat-config", str(opts["config_path"])]
    return argv
