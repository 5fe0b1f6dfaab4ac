"""Campaign shards on a Dask ``distributed`` cluster: a running one (``--dask ADDRESS``) or a
``LocalCluster`` of N worker processes started for the run (``--dask local:N``).

Dask does the scheduling, transport and failure handling; a task is one shard,
:func:`fofro.campaign.runner.fly_shard`, whose results depend only on its member range, so the
rows are those of a local run whatever the cluster. Every worker needs this package, at the
same version, importable (see docs/campaigns.md).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from fofro.campaign.runner import DEFAULT_BATCH, CampaignRun, Row, fly_shard, shards
from fofro.campaign.spec import CampaignSpec

CONNECT_TIMEOUT_S = 10.0


class ClusterError(RuntimeError):
    """The cluster could not be reached or started; the message says which and why."""


def parse_local(address: str) -> int | None:
    """N of ``local:N``, or None for a scheduler address; raises ValueError on a bad N."""
    if not address.startswith("local:"):
        return None
    text = address.removeprefix("local:")
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"--dask {address!r}: local:N needs a worker count N ≥ 1")
    return int(text)


@contextmanager
def client_for(address: str) -> Iterator[Any]:
    """A Dask client for ``address`` (``local:N`` or a scheduler's ``tcp://HOST:PORT``),
    closed on exit together with any cluster it started."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise ClusterError("--dask needs Dask distributed: pip install 'fofro[campaign]'") from exc
    workers = parse_local(address)
    cluster = None
    try:
        if workers is not None:
            # One thread per worker process: a shard is numpy-bound and holds the GIL.
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            client = Client(cluster)
        else:
            client = Client(address, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        if cluster is not None:
            cluster.close()
        raise ClusterError(f"--dask {address}: cannot reach the scheduler ({exc})") from exc
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def run_dask(
    spec: CampaignSpec,
    address: str,
    batch: int = DEFAULT_BATCH,
    progress: Callable[[float], None] | None = None,
) -> CampaignRun:
    """Fly the campaign's shards on the cluster, at least one shard per worker."""
    from dask.distributed import as_completed

    with client_for(address) as client:
        workers = max(1, len(client.scheduler_info()["workers"]))
        parts = shards(spec.members, batch, at_least=workers)
        start = time.perf_counter()
        futures = client.map(fly_shard, [spec] * len(parts), parts, pure=False)
        rows: list[Row] = []
        for future in as_completed(futures):
            rows += future.result()
            if progress is not None:
                progress(len(rows) / spec.members)
        wall = time.perf_counter() - start
    rows.sort(key=lambda r: r["member"])
    engine = f"numpy batch on Dask ({workers} worker{'s' * (workers > 1)}, {address})"
    return CampaignRun(rows, wall, engine, spec.duration_s)
