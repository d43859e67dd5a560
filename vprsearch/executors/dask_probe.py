"""The Dask scheduler probe: is this address a live Dask scheduler? (``distributed`` is
imported only when a probe runs.)"""

from __future__ import annotations

import threading

from .base import ExecutorError

__all__ = ["probe_scheduler"]

_DASK_CONNECT_TIMEOUT = 10.0


def probe_scheduler(address: str, timeout: float = _DASK_CONNECT_TIMEOUT) -> None:
    """Check that ``address`` is a Dask scheduler that answers within ``timeout`` seconds.

    Raises :class:`ExecutorError` (one line) otherwise. Something else listening
    there (an HTTP server, say) may make a Dask client hang or misread a reply as
    a huge message, so the attempt runs in a daemon thread and is abandoned at
    the overall limit, whatever the client does.
    """
    if not isinstance(address, str) or "://" not in address:
        raise ExecutorError(f"--scheduler {address!r}: expected an address like tcp://HOST:PORT")
    outcome: list[BaseException | None] = []

    def connect() -> None:
        try:
            from distributed import Client

            client = Client(address, timeout=timeout, set_as_default=False)
            try:
                client.scheduler_info()  # a real answer from the scheduler itself
            finally:
                client.close()
            outcome.append(None)
        except BaseException as exc:  # noqa: BLE001 - MemoryError on a garbled reply too
            outcome.append(exc)

    thread = threading.Thread(target=connect, name="vprsearch-probe-scheduler", daemon=True)
    thread.start()
    thread.join(timeout + 2.0)
    if not outcome:
        raise ExecutorError(
            f"cannot reach Dask scheduler at {address}: no Dask answer within "
            f"{timeout:g} s (is it a Dask scheduler address?)"
        )
    if outcome[0] is not None:
        exc = outcome[0]
        msg = " ".join(str(exc).split())[:300] or type(exc).__name__
        raise ExecutorError(
            f"cannot reach Dask scheduler at {address}: {type(exc).__name__}: {msg} (is it a Dask scheduler address?)"
        )
