"""Prometheus metrics of pipebolt (GET /metrics, docs/metrics.md): what the server reads on
each scrape, and the counters it keeps between scrapes.

A scrape (server/routes/metrics.py) asks the controller for its status and the run store for
its counts, then renders `MetricsCollector` with that `Scrape`: the values are read at scrape
time, nothing is pushed on the control path. Names follow Prometheus' conventions: prefix
`pipebolt_`, base units (seconds, hertz), `_total` on counters.

Reset semantics of the counters:
- pipebolt_runs_total comes from the run store (ended runs are never deleted): it survives
  restarts of both the controller and the server.
- pipebolt_loop_cycles_total and pipebolt_loop_deadline_misses_total are the controller's own
  counts since it started; `LoopCounters` adds the last values seen before a controller restart
  (its cycle count going down) to a base, so they keep growing across controller restarts. Cycles
  run between the last scrape and the restart are lost, and they start again from 0 when the
  server restarts (Prometheus' rate() and increase() treat that as a counter reset).
- pipebolt_faults_total and pipebolt_link_losses_total count the controller's events as the
  server receives them: they survive controller restarts and restart from 0 with the server.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from prometheus_client import CollectorRegistry, GCCollector, PlatformCollector, ProcessCollector
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

STATES = ("idle", "calibrating", "running", "paused", "stopping", "stopped", "fault")
# a fault event's reason (session._enter_fault) -> kind, the first prefix that matches; the
# kinds that are result codes (controller.assembly.Result) are the holds of controller/safety.py
FAULT_KINDS: tuple[tuple[str, str], ...] = (
    ("backend fault", "backend_fault"),
    ("control loop error", "loop_error"),
    ("control loop stalled", "loop_stall"),
    ("calibration", "calibration_failed"),
    ("no fresh F/T sample", "sensor_fault"),
    ("F/T reading", "sensor_fault"),
    ("tool ", "tracking_error"),  # "tool 3.1 mm from its command (limit ...)"
    ("joint ", "tracking_error"),  # "joint j2 is 0.051 rad from its command ..."
)
OTHER_FAULT = "other"
LINK_LOSS_ACTIONS = ("hold", "retract", "continue")
QUANTILES = (("0.99", "p99_cycle_us"), ("1", "max_cycle_us"))  # of the controller's window


def fault_kind(reason: str) -> str:
    """The kind of a fault from its reason: one of FAULT_KINDS' kinds, else 'other'."""
    for prefix, kind in FAULT_KINDS:
        if reason.startswith(prefix):
            return kind
    return OTHER_FAULT


class LoopCounters:
    """The controller's cycle and deadline-miss counts made monotonic across its restarts."""

    def __init__(self) -> None:
        self._base = (0, 0)  # (cycles, overruns) of the controllers before this one
        self._last = (0, 0)

    def update(self, cycles: int, overruns: int) -> None:
        if cycles < self._last[0]:  # fewer cycles than last time: a new controller
            self._base = (self._base[0] + self._last[0], self._base[1] + self._last[1])
        self._last = (cycles, overruns)

    @property
    def cycles(self) -> int:
        return self._base[0] + self._last[0]

    @property
    def overruns(self) -> int:
        return self._base[1] + self._last[1]


class EventCounters:
    """Counts of the controller's events the server received (fault, link_lost)."""

    def __init__(self) -> None:
        self.faults: Counter[str] = Counter({k: 0 for _, k in FAULT_KINDS} | {OTHER_FAULT: 0})
        self.link_losses: Counter[str] = Counter({a: 0 for a in LINK_LOSS_ACTIONS})

    def observe(self, msg: dict[str, Any]) -> None:
        """One message of the controller link (only events count)."""
        if msg.get("type") != "event":
            return
        if msg.get("kind") == "fault":
            self.faults[fault_kind(str(msg.get("reason") or ""))] += 1
        elif msg.get("kind") == "link_lost":
            self.link_losses[str(msg.get("action") or "unknown")] += 1


@dataclass
class Scrape:
    """What one scrape read: the controller's status (None: unreachable), the run counts
    (result, state, n), and the number of telemetry websocket clients."""

    status: dict[str, Any] | None
    runs: list[tuple[str, str, int]] = field(default_factory=list)
    telemetry_clients: int = 0


class MetricsCollector(Collector):
    """pipebolt's metric families, from `scrape` (set before each render) and the counters."""

    def __init__(self) -> None:
        self.events = EventCounters()
        self.loop = LoopCounters()
        self.scrape = Scrape(status=None)

    def observe(self, msg: dict[str, Any]) -> None:
        self.events.observe(msg)

    def set_scrape(self, scrape: Scrape) -> None:
        loop = (scrape.status or {}).get("loop") or {}
        if isinstance(loop.get("cycles"), int) and isinstance(loop.get("overruns"), int):
            self.loop.update(loop["cycles"], loop["overruns"])
        self.scrape = scrape

    def collect(self) -> Iterator[Metric]:
        s = self.scrape
        status = s.status or {}
        yield _gauge(
            "pipebolt_controller_up", "1 when the controller answered", s.status is not None
        )
        state = GaugeMetricFamily(
            "pipebolt_controller_state",
            "the controller's state (1: the current one)",
            labels=["state"],
        )
        for name in STATES:
            state.add_metric([name], float(status.get("state") == name))
        yield state
        yield from self._loop(status.get("loop") or {})
        runs = CounterMetricFamily(
            "pipebolt_runs_total",
            "ended runs by result code and end state",
            labels=["result", "state"],
        )
        for result, end, n in s.runs:
            runs.add_metric([result, end], n)
        yield runs
        faults = CounterMetricFamily(
            "pipebolt_faults_total", "faults the controller entered, by kind", labels=["kind"]
        )
        for kind, n in sorted(self.events.faults.items()):
            faults.add_metric([kind], n)
        yield faults
        losses = CounterMetricFamily(
            "pipebolt_link_losses_total",
            "operator-link losses (link_lost events), by the action taken",
            labels=["action"],
        )
        for action, n in sorted(self.events.link_losses.items()):
            losses.add_metric([action], n)
        yield losses
        yield _gauge(
            "pipebolt_telemetry_clients",
            "telemetry websocket clients connected",
            s.telemetry_clients,
        )

    def _loop(self, loop: dict[str, Any]) -> Iterator[Metric]:
        yield CounterMetricFamily(
            "pipebolt_loop_cycles_total", "control cycles run", value=self.loop.cycles
        )
        yield CounterMetricFamily(
            "pipebolt_loop_deadline_misses_total",
            "control cycles that missed their deadline (overruns)",
            value=self.loop.overruns,
        )
        if not loop:
            return
        yield _gauge("pipebolt_loop_rate_hertz", "control cycles per second", loop.get("rate_hz"))
        if loop.get("period_s") is not None:
            yield _gauge("pipebolt_loop_period_seconds", "control period", loop["period_s"])
        summary = Metric(
            "pipebolt_loop_cycle_time_seconds",
            "duration of a control cycle over the controller's last 4096 cycles "
            "(quantile 1: the longest)",
            "summary",
        )
        for q, key in QUANTILES:
            if loop.get(key) is not None:
                summary.add_sample(summary.name, {"quantile": q}, float(loop[key]) * 1e-6)
        yield summary


def _gauge(name: str, doc: str, value: Any) -> GaugeMetricFamily:
    return GaugeMetricFamily(name, doc, value=float(value or 0.0))


def make_registry() -> tuple[MetricsCollector, CollectorRegistry]:
    """pipebolt's collector and prometheus-client's process, platform and GC collectors, in a
    registry of one app's own (not the global one: tests build many apps in one process)."""
    registry = CollectorRegistry()
    collector = MetricsCollector()
    registry.register(collector)
    ProcessCollector(registry=registry)
    PlatformCollector(registry=registry)
    GCCollector(registry=registry)
    return collector, registry
