"""`pipebolt campaign --scheduler tcp://HOST:8786`: the trials on a dask.distributed cluster
(docs/campaign.md says how to start the scheduler and the workers).

Each trial is one task (`campaign.run_trial`, sent by reference: every worker needs the same
pipebolt installed, from a checkout, since the robot models are read from its config/). Reaching
the scheduler and its first worker are bounded (CONNECT_TIMEOUT_S, WORKER_TIMEOUT_S), so a
scheduler that is not there is one clear error within seconds, never a hang.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from typing import Any

CONNECT_TIMEOUT_S = 3.0  # reach the scheduler
WORKER_TIMEOUT_S = 10.0  # a worker joins it (one started with the scheduler takes seconds)
Job = tuple[Any, ...]  # the arguments of one call


class ClusterError(Exception):
    """The scheduler cannot be reached, or has no worker that can run the trials."""


def pipebolt_version() -> str:
    try:
        return version("pipebolt")
    except PackageNotFoundError:
        return "not installed"


def worker_check(robot_dir: str) -> str | None:
    """Runs on each worker: why it cannot run this campaign's trials, or None."""
    from .settings import resolve

    if not resolve(robot_dir).is_dir():
        return f"has no {robot_dir} (install pipebolt from a checkout, with its config/)"
    return None


@contextmanager
def connect(
    address: str,
    robot_dir: str,
    timeout_s: float = CONNECT_TIMEOUT_S,
    worker_timeout_s: float = WORKER_TIMEOUT_S,
) -> Iterator[Any]:
    """A distributed.Client on `address` with at least one worker that runs this pipebolt and
    has the robot model `robot_dir` (the config's controller.robot.dir); raises ClusterError
    (one line: what is wrong and what to do)."""
    from distributed import Client

    with _quiet("distributed"):
        try:
            client = Client(address, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise ClusterError(
                f"cannot reach the Dask scheduler at {address} within {timeout_s:g} s "
                f"({_first_line(exc)}); start one with `dask scheduler` (docs/campaign.md)"
            ) from None
    try:
        _check_workers(client, address, robot_dir, worker_timeout_s)
        yield client
    finally:
        with _quiet("distributed"):
            client.close()


def _check_workers(client: Any, address: str, robot_dir: str, timeout_s: float) -> None:
    try:
        client.wait_for_workers(1, timeout=timeout_s)
    except TimeoutError:
        raise ClusterError(
            f"the Dask scheduler at {address} has no worker after {timeout_s:g} s; "
            f"start them with `dask worker {address}` (docs/campaign.md)"
        ) from None
    here = pipebolt_version()
    try:
        versions = client.run(pipebolt_version)
        problems = client.run(worker_check, robot_dir)
    except Exception as exc:  # the worker could not even unpickle pipebolt's functions
        raise ClusterError(
            f"a Dask worker cannot run pipebolt ({_first_line(exc)}); install pipebolt "
            f"{here} on every worker (docs/campaign.md)"
        ) from None
    for worker, v in versions.items():
        if v != here:
            raise ClusterError(f"Dask worker {worker} has pipebolt {v}, this is {here}")
        if problems.get(worker):
            raise ClusterError(f"Dask worker {worker} {problems[worker]}")


def cluster_trials(
    client: Any, fn: Callable[..., dict], jobs: Sequence[Job]
) -> Iterator[tuple[int, dict]]:
    """(index, result) of fn(*job) for every job, as the cluster finishes them."""
    from distributed import as_completed

    futures = {client.submit(fn, *job, pure=False): i for i, job in enumerate(jobs)}
    for fut in as_completed(futures, loop=client.loop):  # (not the default client's)
        yield futures[fut], fut.result()


@contextmanager
def _quiet(logger: str) -> Iterator[None]:
    """distributed logs a failed connection as a warning with a traceback: we say it once."""
    log = logging.getLogger(logger)
    level = log.level
    log.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        log.setLevel(level)


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip() or type(exc).__name__
    return text.splitlines()[0]


__all__ = ["ClusterError", "cluster_trials", "connect"]
