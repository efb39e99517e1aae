"""Where the batch's tasks run: in this process, on local processes, or on a Dask cluster.

Each executor is a context manager giving ``(submit, wait_any)``: ``submit(fn, *args)`` runs a
top-level function on picklable arguments and returns a future (:func:`batch.execute` submits
the pipeline's tasks, ``lmaps experiment paper`` its cases).
Local processes are started with 'spawn' (no inherited locks or HDF5 handles from the
parent); Dask is an optional extra imported only when a scheduler address is given.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
import uuid
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from lmaps.errors import InputError
from lmaps.workflow.batch import Submit, WaitAny

__all__ = ["dask_executor", "executor", "local_executor", "run_in_order"]


def _serial_submit(fn: Callable[..., Any], *args: Any) -> cf.Future[Any]:
    f: cf.Future[Any] = cf.Future()
    try:
        f.set_result(fn(*args))
    except Exception as err:  # as a pool would: the error comes out of result()
        f.set_exception(err)
    return f


def _wait(futures: Iterable[Any]) -> Iterable[Any]:
    return cf.wait(list(futures), return_when=cf.FIRST_COMPLETED).done


@contextmanager
def local_executor(jobs: int) -> Iterator[tuple[Submit, WaitAny]]:
    """``jobs`` == 1: each task runs in this process when submitted; else a pool of ``jobs``
    spawned processes."""
    if jobs < 1:
        raise InputError(f"--jobs {jobs}: give at least 1")
    if jobs == 1:
        yield _serial_submit, _wait
        return
    pool = cf.ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))
    try:
        yield pool.submit, _wait
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _sees(folder: str, out: str) -> str | None:
    """On a worker: why it cannot work here, or None."""
    if not Path(folder).is_dir():
        return f"cannot see the input folder {folder}"
    if not Path(out).is_dir():
        return f"cannot see the output folder {out}"
    return None


@contextmanager
def dask_executor(address: str, folder: Path, out: Path) -> Iterator[tuple[Submit, WaitAny]]:
    """A Dask distributed scheduler at ``address``; refuses in one line when Dask is not
    installed, the scheduler does not answer, or a worker cannot see the input ``folder`` or
    the output folder ``out``."""
    try:
        import distributed
    except ImportError:
        raise InputError(
            f"--scheduler {address}: Dask is not installed; pip install 'lmaps[dask]' (or 'dask[distributed]')"
        ) from None
    try:
        # Any: distributed's API is untyped where it is installed and absent where it is not,
        # and mypy must pass in both installs.
        dask: Any = distributed
        client = dask.Client(address, timeout=10)
    except (OSError, TimeoutError) as err:
        raise InputError(f"--scheduler {address}: no Dask scheduler answers there ({err})") from None
    try:
        seen = client.run(_sees, str(folder.resolve()), str(out.resolve()))
        if not seen:
            raise InputError(f"--scheduler {address}: the scheduler has no workers")
        for worker, problem in sorted(seen.items()):
            if problem is not None:
                raise InputError(f"--scheduler {address}: worker {worker} {problem} (a shared file system is needed)")

        def submit(fn: Callable[..., Any], *args: Any) -> Any:
            return client.submit(fn, *args, pure=False, key=f"lmaps-{fn.__name__}-{uuid.uuid4().hex}")

        def wait_any(futures: Iterable[Any]) -> Iterable[Any]:
            done: Iterable[Any] = dask.wait(list(futures), return_when="FIRST_COMPLETED").done
            return done

        yield submit, wait_any
    finally:
        client.close()


def executor(jobs: int, scheduler: str | None, folder: Path, out: Path) -> Any:
    """The executor for ``--jobs`` / ``--scheduler`` (a context manager, see the module)."""
    return local_executor(jobs) if scheduler is None else dask_executor(scheduler, folder, out)


def run_in_order(
    submit: Submit,
    wait_any: WaitAny,
    calls: list[tuple[Callable[..., Any], tuple[Any, ...]]],
    in_flight: int,
    advance: Callable[[float], None] = lambda n: None,
) -> list[Any]:
    """``fn(*args)`` of every call, at most ``in_flight`` submitted at a time, the results in
    the calls' order whatever order they finish in; the first error raises (the rest is
    cancelled as the executor closes)."""
    results: list[Any] = [None] * len(calls)
    running: dict[Any, int] = {}
    i = 0
    while i < len(calls) or running:
        while i < len(calls) and len(running) < max(in_flight, 1):
            fn, args = calls[i]
            running[submit(fn, *args)] = i
            i += 1
        for f in wait_any(list(running)):
            results[running.pop(f)] = f.result()
            advance(1)
    return results
