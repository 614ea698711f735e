"""The runner of studies and batches: a local process pool, or a Dask cluster.

:func:`run_tasks` maps a picklable function over picklable tasks and hands each result,
as it arrives, to a callback in the calling process (which writes the files). A Dask
address is checked first with :func:`check_dask_scheduler`: every step of that check has
a deadline, so a service that is not a Dask scheduler (one that stays silent, such as an
HTTP server waiting for a request, or one that answers something else) is one clear
error within :data:`DASK_CONNECT_TIMEOUT_S` seconds, not a hang or a MemoryError.
"""

from __future__ import annotations

import asyncio
import os
import threading
from typing import Any, Callable, Sequence

from sim.errors import BackendUnavailable, InputError
from sim.checks import check_positive_int

__all__ = ["DASK_CONNECT_TIMEOUT_S", "check_dask_scheduler", "run_tasks"]

#: Seconds to wait for a Dask scheduler to connect and say who it is.
DASK_CONNECT_TIMEOUT_S = 10.0
#: What to tell the user when an address is not a Dask scheduler.
_DASK_HINT = "check the address (tcp://host:port) and that `dask scheduler` runs there"


class _Unreachable(Exception):
    """Nothing accepted a connection at the address (as opposed to a service that said nothing)."""


async def _identity(address: str, timeout: float) -> Any:
    """Connect to ``address`` and ask for its identity, every step with a deadline."""
    from distributed.comm import connect

    # distributed's connect() bounds the TCP connect (then raises OSError) but not the
    # handshake read after it: the outer deadline, a second later, catches a silent service
    try:
        comm = await asyncio.wait_for(connect(address, timeout=timeout), timeout + 1.0)
    except (TimeoutError, asyncio.TimeoutError):  # an OSError too: connected, then silence
        raise
    except OSError as exc:
        raise _Unreachable(exc) from None
    try:
        await asyncio.wait_for(comm.write({"op": "identity", "reply": True}), timeout)
        return await asyncio.wait_for(comm.read(), timeout)
    finally:
        comm.abort()


def check_dask_scheduler(address: str, timeout: float | None = None) -> None:
    """Make sure ``address`` is a Dask scheduler that answers, within ``timeout`` seconds.

    Parameters
    ----------
    address : str
        ``tcp://host:port`` (or any address ``distributed`` understands).
    timeout : float, s, optional
        Default :data:`DASK_CONNECT_TIMEOUT_S`.

    Raises
    ------
    InputError
        Nothing listens there, it stays silent, or it answers but is not a Dask scheduler.
    BackendUnavailable
        ``distributed`` is not installed.
    """
    try:
        import distributed  # noqa: F401
    except ImportError as exc:
        raise BackendUnavailable(f"Dask is not installed here ({exc}); `pip install distributed`") from None
    timeout = DASK_CONNECT_TIMEOUT_S if timeout is None else float(timeout)
    outcome: dict[str, Any] = {}

    def probe() -> None:  # its own thread and event loop: the caller may be inside one (Jupyter)
        try:
            outcome["reply"] = asyncio.run(_identity(address, timeout))
        except BaseException as exc:  # noqa: BLE001 - every failure becomes one message below
            outcome["error"] = exc

    thread = threading.Thread(target=probe, name="shadowqr-dask-probe", daemon=True)
    thread.start()
    thread.join(3 * timeout + 2.0)  # connect, write and read each have a deadline
    where = f"the Dask scheduler at {address!r}"
    if thread.is_alive() or isinstance(outcome.get("error"), (TimeoutError, asyncio.TimeoutError)):
        raise InputError(f"{address!r} accepted the connection but did not answer as a Dask scheduler within "
                         f"{timeout:g} s; {_DASK_HINT}")
    exc = outcome.get("error")
    if isinstance(exc, _Unreachable):
        cause = exc.args[0]
        raise InputError(f"cannot reach {where} ({type(cause).__name__}: {cause}); {_DASK_HINT}")
    if isinstance(exc, MemoryError):  # garbage read as a frame length
        raise InputError(f"{address!r} answered, but not as a Dask scheduler does; {_DASK_HINT}")
    if exc is not None:
        raise InputError(f"cannot reach {where} ({type(exc).__name__}: {exc}); {_DASK_HINT}")
    reply = outcome.get("reply")
    if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
        raise InputError(f"{address!r} answered, but it is not a Dask scheduler (it said {str(reply)[:80]!r}); "
                         f"{_DASK_HINT}")


def run_tasks(
    func: Callable[[Any], Any],
    tasks: Sequence[Any],
    *,
    workers: int | None = None,
    dask_address: str | None = None,
    progress: bool = True,
    desc: str = "",
    unit: str = "task",
    on_result: Callable[[Any], None] | None = None,
) -> None:
    """Run ``func`` on every task, locally or on Dask, handing each result to ``on_result``.

    Results arrive as tasks finish (not in order). The shared runner of studies and
    batches.

    Parameters
    ----------
    func : callable
        A module-level function (picklable) of one task.
    tasks : sequence
        Picklable tasks.
    workers : int >= 1, optional
        Local worker processes (spawned); default the CPU count; 1 runs here, in order.
    dask_address : str, optional
        A Dask scheduler address (checked first, :func:`check_dask_scheduler`); tasks are
        mapped with ``distributed.Client.map``.
    progress : bool
        A tqdm progress bar on stderr.
    desc, unit : str
        Progress bar label and unit.
    on_result : callable, optional
        Called in this process with each result.

    Raises
    ------
    InputError
        ``dask_address`` is not a Dask scheduler that answers.
    """
    from tqdm import tqdm

    if not tasks:
        return
    handle = on_result or (lambda result: None)
    client = None
    if dask_address is not None:  # connect before the progress bar: a bad address is one line on stderr
        check_dask_scheduler(dask_address)
        from distributed import Client, as_completed

        try:
            client = Client(dask_address, timeout=DASK_CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"cannot reach the Dask scheduler at {dask_address!r} ({type(exc).__name__}: {exc}); "
                             f"{_DASK_HINT}") from None
    else:
        n_workers = (os.cpu_count() or 1) if workers is None else check_positive_int(workers, "workers")
    bar = tqdm(total=len(tasks), desc=desc, unit=unit, disable=not progress)
    try:
        if client is not None:
            with client:
                futures = client.map(func, list(tasks), pure=False)
                for fut in as_completed(futures):
                    handle(fut.result())
                    bar.update()
            return
        if n_workers == 1 or len(tasks) == 1:
            for task in tasks:
                handle(func(task))
                bar.update()
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed as done_first

        # spawn, not fork: this process may hold embree's and OpenCV's threads
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(n_workers, len(tasks)), mp_context=context) as pool:
            futures = [pool.submit(func, t) for t in tasks]
            try:
                for fut in done_first(futures):
                    handle(fut.result())
                    bar.update()
            except BaseException:
                for fut in futures:  # a task failed or the run was interrupted: start no more
                    fut.cancel()
                raise
    finally:
        bar.close()
