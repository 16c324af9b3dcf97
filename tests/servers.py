"""Helpers shared by the tests that start real planner servers on loopback.

Each test module passes its own key prefix, so servers of different modules never
answer each other's queries; ports are free ports of 127.0.0.1, scouting is off.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from planner_service.core.local import LocalPlanner
from planner_service.service.client import PlannerClient
from planner_service.service.server import PlannerServer, ServiceConfig
from sgenv.loop import free_loopback_endpoint as free_endpoint

TIMEOUT_S = 20.0  # per request; generous for a loaded CI machine

__all__ = ["TIMEOUT_S", "client_for", "free_endpoint", "local_dask_client", "start_server"]


def start_server(
    tmp: Path | None = None,
    planner: LocalPlanner | None = None,
    *,
    key: str,
    **settings: Any,
) -> PlannerServer:
    """A started :class:`PlannerServer` on a free loopback port under ``key``.

    ``tmp`` given: it logs to ``tmp/planner.mcap``. Warm-up is off unless asked for.
    """
    settings.setdefault("warm_up", False)
    config = ServiceConfig(
        key=key,
        listen=(free_endpoint(),),
        multicast_scouting=False,
        log_path=str(tmp / "planner.mcap") if tmp else None,
        **settings,
    )
    return PlannerServer(config, planner=planner).start()


def client_for(server: PlannerServer, timeout: float = TIMEOUT_S) -> PlannerClient:
    """A client of ``server`` (its endpoint and key)."""
    return PlannerClient(server.config.listen[0], key=server.config.key, timeout=timeout)


@contextlib.contextmanager
def local_dask_client(n_workers: int) -> Iterator[Any]:
    """A ``distributed.Client`` of a real ``LocalCluster`` on 127.0.0.1: ``n_workers``
    worker processes of one thread, no dashboard, quiet logs; closed afterwards."""
    import distributed  # the test extra installs it

    with (
        distributed.LocalCluster(
            n_workers=n_workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=40,
        ) as cluster,
        distributed.Client(cluster, set_as_default=False) as client,
    ):
        yield client
