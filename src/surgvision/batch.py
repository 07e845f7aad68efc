"""One executor for every batch verb: in-process (default) or a Dask cluster (``dask.distributed``).

Tasks are independent (chunks of frames, one capture, one negative image). An executor maps a
module-level function over the items with an optional ``shared`` object (a model) that a cluster
receives once per round (scattered to one worker, fetched from it by the others once), not with
every task; results come back in input order.
A task that fails on bad input (:class:`surgvision.errors.SurgvisionError`) or on a file system
error returns a :class:`TaskFailure` naming its item and the job goes on; a worker that dies is
retried by Dask (``retries``), and when the shared object was lost with it (the last worker
holding it) it is scattered again and the cancelled tasks resubmitted (``rescatters``). One progress
bar counts finished tasks either way.

Dask is an optional extra (``pip install "surgvision[dask]"``); asking for a cluster without it
raises a clear :class:`InputError`.
"""

from __future__ import annotations

from dataclasses import dataclass

from surgvision.errors import InputError, SurgvisionError
from surgvision.log import progress

# numba and BLAS threads per worker: two workers on two cores should not each start two threads
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


@dataclass
class TaskFailure:
    """A task that failed on bad input: its item and the one-line error."""

    item: str
    error: str


def _run(fn, item, shared):
    try:
        return fn(item, shared)
    except SurgvisionError as e:
        return TaskFailure(str(item), str(e))
    except OSError as e:  # the file system refused (a full disk, permissions): the task's failure, in one line
        where = f"{e.filename}: " if e.filename else ""
        return TaskFailure(str(item), f"{where}{e.strerror or e}")


class InProcess:
    """Run tasks one after the other in this process."""

    name = "in-process"
    workers = 1
    batch_size = 1  # tasks per round when a caller saves results as they finish (one at a time here)

    def map(self, fn, items, shared=None, desc: str = "tasks", show_progress=None) -> list:
        return [_run(fn, it, shared) for it in progress(list(items), desc, enabled=show_progress)]

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class DaskExecutor(InProcess):
    """Tasks on a Dask cluster: a local one with ``workers`` processes, or the one at ``scheduler``."""

    def __init__(self, workers: int | None = None, scheduler: str | None = None, retries: int = 2,
                 rescatters: int = 3):
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise InputError('a Dask cluster needs the optional extra: pip install "surgvision[dask]"',
                             field="workers, scheduler") from None
        self.retries = retries
        self.rescatters = rescatters
        self._cluster = None
        if scheduler:
            try:
                self.client = Client(scheduler, timeout="10s")
            except OSError as e:
                raise InputError(f"cannot reach the Dask scheduler: {e}", field="scheduler") from None
            self.name = f"dask {scheduler}"
        else:
            n = int(workers or 2)
            # dashboard on a free port (":0"): two clusters on one machine must not collide on 8787
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=":0",
                                         env=WORKER_ENV, silence_logs=40)
            self.client = Client(self._cluster)
            self.name = f"dask local cluster, {n} workers"
        self.workers = len(self.client.scheduler_info().get("workers", {})) or int(workers or 1)
        self.batch_size = 4 * self.workers  # enough tasks in flight to keep every worker busy

    def map(self, fn, items, shared=None, desc: str = "tasks", show_progress=None) -> list:
        from dask.distributed import as_completed

        items = list(items)
        if not items:
            return []
        out = [None] * len(items)
        pending = list(range(len(items)))
        with progress(None, desc, total=len(items), enabled=show_progress) as bar:
            for attempt in range(self.rescatters + 1):
                # the shared object lives on the workers only: when the last one holding it dies, the
                # tasks that need it are cancelled, so it is scattered again and those tasks resubmitted
                shared_f = self._scatter(shared) if shared is not None else None
                futures = {self.client.submit(_run, fn, items[k], shared_f, retries=self.retries, pure=False): k
                           for k in pending}
                lost = []
                for f in as_completed(list(futures)):
                    k = futures[f]
                    try:
                        out[k] = f.result()
                    except _cancelled_errors():
                        lost.append(k)
                        continue
                    bar.update(1)
                if not lost:
                    return out
                if attempt == self.rescatters:
                    raise InputError(f"{len(lost)} task(s) were lost {self.rescatters + 1} times with the workers "
                                     "that ran them; run again to resume", field="workers")
                self.client.wait_for_workers(1, timeout=120)
                pending = sorted(lost)
        return out

    def _scatter(self, shared):
        """Put ``shared`` on one worker; the others fetch it from there with their first task that
        needs it and keep the copy. Not ``broadcast=True``: the scheduler's replication loops for
        ever when a worker it copies to dies mid-copy (distributed's ``Scheduler.replicate`` keeps the
        dead worker among its targets), and holds its replica lock, so every later scatter hung too;
        seen in CI as a killed-worker test that never finished. A worker that dies during the
        scatter itself is waited for and the scatter retried; one that dies holding the only copy
        cancels the tasks that need it, which :meth:`map` resubmits with a new scatter."""
        from distributed.comm.core import CommClosedError

        for attempt in range(3):
            try:
                return self.client.scatter(shared, hash=False)
            except (CommClosedError, OSError, TimeoutError):
                if attempt == 2:
                    raise
                self.client.wait_for_workers(1, timeout=60)

    def close(self) -> None:
        self.client.close()
        if self._cluster is not None:
            self._cluster.close()


def _cancelled_errors() -> tuple:
    """The exceptions of a future whose inputs were lost with a worker (Dask cancels it)."""
    import asyncio
    import concurrent.futures

    errors = [asyncio.CancelledError, concurrent.futures.CancelledError]
    try:
        from distributed.client import FutureCancelledError
        errors.append(FutureCancelledError)
    except ImportError:  # older distributed raise CancelledError itself
        pass
    return tuple(errors)


def get_executor(workers: int | None = None, scheduler: str | None = None):
    """``InProcess()`` unless ``workers`` (> 0) or ``scheduler`` asks for Dask."""
    if scheduler or workers:
        return DaskExecutor(workers, scheduler)
    return InProcess()
