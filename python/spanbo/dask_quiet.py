"""A Dask LocalCluster without HTTP servers (``[executor] kind = "dask"`` without an
``address`` or ``jobqueue``, and ``dashboard = ""``).

Dask starts an HTTP server on the scheduler (the dashboard, Prometheus metrics, health
and info routes; port 8787 even with ``dashboard_address=None``) and on every worker
(a random port), none with authentication. The scheduler and worker classes here
start none; the TCP ports Dask's own protocol needs are the only listeners, on
127.0.0.1. Imported only when such a cluster starts (it needs distributed).
"""

from __future__ import annotations

from distributed import Nanny, Scheduler, SpecCluster, Worker
from distributed.http.routing import RoutingApplication


class _NoHTTP:
    def start_http_server(self, routes, dashboard_address, default_port=0, ssl_options=None):
        # what the node's shutdown expects to find, with no server listening
        self.http_application = RoutingApplication([])


class QuietScheduler(_NoHTTP, Scheduler):
    """A scheduler without an HTTP server."""


class QuietWorker(_NoHTTP, Worker):
    """A worker without an HTTP server."""


def quiet_local_cluster(n_workers: int, env: dict[str, str]) -> SpecCluster:
    """``n_workers`` single-threaded worker processes (each under a nanny, which Dask
    restarts it from) and a scheduler, all on 127.0.0.1, no HTTP server among them."""
    scheduler = {
        "cls": QuietScheduler,
        "options": {"host": "127.0.0.1", "dashboard": False, "dashboard_address": None},
    }
    worker = {
        "cls": Nanny,
        "options": {
            "host": "127.0.0.1",
            "nthreads": 1,
            "env": env,
            "worker_class": QuietWorker,
            "dashboard": False,
            "silence_logs": 30,
        },
    }
    return SpecCluster(
        scheduler=scheduler,
        workers={i: worker for i in range(n_workers)},
        worker=worker,
        silence_logs=30,
    )
