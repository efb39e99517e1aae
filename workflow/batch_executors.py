"""Where the batch's tasks run: in this process, on local processes, or on a Dask cluster.

Each executor is a context manager giving ``(submit, wait_any)`` for :func:`batch.execute`.
Local processes are started with 'spawn' (no inherited locks or HDF5 handles from the
parent); Dask is an optional extra imported only when a scheduler address is given.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from lmaps.errors import InputError
from lmaps.workflow.batch import BatchSettings, Submit, Task, WaitAny, run_task

__all__ = ["dask_executor", "local_executor"]


def _serial_submit(settings: BatchSettings, task: Task, inputs: dict[str, Any]) -> cf.Future[Any]:
    f: cf.Future[Any] = cf.Future()
    f.set_result(run_task(settings, task, inputs))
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

        def submit(settings: BatchSettings, task: Task, inputs: dict[str, Any]) -> cf.Future[Any]:
            return pool.submit(run_task, settings, task, inputs)

        yield submit, _wait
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
    installed, the scheduler does not answer, or a worker cannot see the folders."""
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

        def submit(settings: BatchSettings, task: Task, inputs: dict[str, Any]) -> Any:
            return client.submit(run_task, settings, task, inputs, pure=False, key=f"lmaps-{task.key}-{id(inputs)}")

        def wait_any(futures: Iterable[Any]) -> Iterable[Any]:
            done: Iterable[Any] = dask.wait(list(futures), return_when="FIRST_COMPLETED").done
            return done

        yield submit, wait_any
    finally:
        client.close()
