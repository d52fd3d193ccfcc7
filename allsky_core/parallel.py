"""Tasks on a Dask ``distributed`` client, each reported as it completes (field series and studies)."""

from __future__ import annotations


def run_on_client(client, fn, tasks: list, on_done, key, priority=None) -> None:
    """Submit ``fn(task)`` for every task and call ``on_done(task, result, None)`` as each completes.

    A task that raised is reported as ``on_done(task, None, exc)``; the others keep running.
    ``key(task)`` names a task's future (unique per task); ``priority(task)``, optional, orders them.
    """
    from distributed import as_completed  # noqa: PLC0415

    futs = {client.submit(fn, t, key=key(t), pure=False,
                          **({} if priority is None else {"priority": priority(t)})): t for t in tasks}
    for fut in as_completed(list(futs), loop=client.loop):
        t = futs[fut]
        try:
            on_done(t, fut.result(), None)
        except Exception as exc:  # noqa: BLE001 (reported per task)
            on_done(t, None, exc)


def close(client, cluster) -> None:
    """Close a client and the local cluster it runs on (either may be None)."""
    if client is not None:
        client.close()
    if cluster is not None:
        cluster.close()
