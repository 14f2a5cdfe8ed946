"""Independent tasks (batch runs) in local processes or on a Dask distributed cluster.

One entry point for every campaign (``usvf sweep``, ``usvf ablation``, the fault campaign)::

    results = run_tasks([Task(fn, args), ...], jobs=2)                       # local processes
    results = run_tasks(tasks, scheduler="tcp://10.0.0.5:8786")              # a Dask cluster

``fn`` must be a module-level function (it is pickled to the worker) and its result picklable.
Results come back in task order, whatever the order of completion, so the outputs of a campaign
are the same locally and on a cluster. ``jobs=1`` without a scheduler runs in this process.

On a cluster the workers run ``fn`` with their own installation of this project (same version)
and their own file system: a task that writes files writes them where the worker runs (give
an output directory on a shared file system, or use only the returned results).
"""

from __future__ import annotations

import logging
import re
import time
import traceback
import uuid
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from typing import Any, Callable, Final, Mapping, Sequence

from .errors import OptionError

log = logging.getLogger(__name__)

#: progress(done, total, task_index, result) after every finished task.
ProgressFn = Callable[[int, int, int, Any], None]

_ADDRESS: Final[re.Pattern[str]] = re.compile(r"^(tcp|tls)://[^\s/:]+(:\d{1,5})?$|^(tcp|tls)://\[[0-9a-fA-F:]+\](:\d{1,5})?$")


#: A Dask scheduler with tasks pending and no worker for this long fails the run (s).
NO_WORKERS_TIMEOUT_S: Final[float] = 60.0
_POLL_S: Final[float] = 0.2


class RunnerError(OptionError):
    """Bad runner input (``option`` names the command-line option it came from)."""


@dataclass(frozen=True, slots=True)
class Task:
    """One independent unit of work: ``fn(*args, **kwargs)``."""

    fn: Callable[..., Any]
    args: tuple[Any, ...] = ()
    kwargs: Mapping[str, Any] = field(default_factory=dict)
    name: str = ""


@dataclass(frozen=True, slots=True)
class TaskFailure:
    """The result of a task that raised (with ``errors="return"``)."""

    name: str
    error: str  #: exception type name
    message: str
    traceback: str

    def __str__(self) -> str:
        return f"{self.name or 'task'}: {self.error}: {self.message}"


def check_scheduler(address: str | None) -> None:
    """A Dask scheduler address is ``tcp://HOST:PORT`` (or ``tls://``); None is local.

    Raises:
        RunnerError: any other form.
    """
    if address is None:
        return
    m = _ADDRESS.match(address)
    port_ok = True
    if m:
        port = address.rsplit(":", 1)[-1] if address.count(":") >= 2 else ""
        port_ok = not port.isdigit() or 1 <= int(port) <= 65535
    if not m or not port_ok:
        raise RunnerError(f"must be a Dask scheduler address tcp://HOST:PORT (port 1..65535), got {address!r}",
                          option="--scheduler")


def check_jobs(jobs: int) -> None:
    """Raises RunnerError unless ``jobs`` is an integer >= 1."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise RunnerError(f"must be an integer >= 1, got {jobs!r}", option="--jobs")


def _call(fn: Callable[..., Any], args: tuple[Any, ...], kwargs: Mapping[str, Any], name: str,
          capture: bool) -> Any:
    """Run one task (in the worker); with ``capture`` an exception becomes a TaskFailure."""
    if not capture:
        return fn(*args, **dict(kwargs))
    try:
        return fn(*args, **dict(kwargs))
    except Exception as exc:  # noqa: BLE001 - reported as data
        return TaskFailure(name=name, error=type(exc).__name__, message=str(exc),
                           traceback=traceback.format_exc())


def run_tasks(tasks: Sequence[Task], *, jobs: int = 1, scheduler: str | None = None,
              progress: ProgressFn | None = None, errors: str = "raise",
              no_workers_timeout: float = NO_WORKERS_TIMEOUT_S) -> list[Any]:
    """Run every task and return their results in task order.

    Args:
        tasks: the work.
        jobs: local parallel processes (``1``: in this process); ignored with ``scheduler``.
        scheduler: address ``tcp://HOST:PORT`` of a running Dask scheduler: the tasks go to its workers.
        progress: called after each finished task (in completion order) with
            ``(done, total, index, result)``.
        errors: ``"raise"`` (the first failure raises, pending tasks are cancelled) or ``"return"``
            (a failed task's result is a :class:`TaskFailure`).
        no_workers_timeout: with ``scheduler``: fail after this many seconds without any worker
            while tasks are pending.

    Raises:
        RunnerError: bad ``jobs``, ``scheduler`` or ``errors``; a scheduler that cannot be reached,
            or that has no workers for ``no_workers_timeout`` s.
    """
    check_jobs(jobs)
    check_scheduler(scheduler)
    if errors not in ("raise", "return"):
        raise RunnerError(f"errors: must be 'raise' or 'return', got {errors!r}")
    capture = errors == "return"
    tasks = list(tasks)
    results: list[Any] = [None] * len(tasks)
    if not tasks:
        return results
    total = len(tasks)
    if scheduler is not None:
        return _run_dask(tasks, scheduler, capture, progress, results, no_workers_timeout)
    if jobs == 1:
        for n, t in enumerate(tasks):
            results[n] = _call(t.fn, t.args, t.kwargs, t.name, capture)
            if progress is not None:
                progress(n + 1, total, n, results[n])
        return results
    with ProcessPoolExecutor(max_workers=min(jobs, total)) as pool:
        futs = {pool.submit(_call, t.fn, t.args, t.kwargs, t.name, capture): n for n, t in enumerate(tasks)}
        try:
            for done, fut in enumerate(as_completed(futs), 1):
                n = futs[fut]
                results[n] = fut.result()
                if progress is not None:
                    progress(done, total, n, results[n])
        except BaseException:
            for f in futs:
                f.cancel()
            raise
    return results


def _run_dask(tasks: list[Task], scheduler: str, capture: bool, progress: ProgressFn | None,
              results: list[Any], no_workers_timeout: float = NO_WORKERS_TIMEOUT_S) -> list[Any]:
    """The tasks on the workers of a Dask scheduler (one future per task, pure=False).

    A scheduler that has had no worker for ``no_workers_timeout`` s while tasks are pending raises
    RunnerError (the tasks would wait forever: e.g. every worker died unpickling a task whose module
    it cannot import)."""
    # imported here: distributed takes about a second to import and local runs never need it
    from distributed import Client

    try:
        client = Client(scheduler, timeout="20s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise RunnerError(f"cannot connect to the Dask scheduler at {scheduler}: {exc}",
                          option="--scheduler") from exc
    try:
        token = uuid.uuid4().hex
        futs = [client.submit(_call, t.fn, t.args, t.kwargs, t.name, capture, pure=False,
                              key=f"usvf-{token}-{n}") for n, t in enumerate(tasks)]
        index = {f.key: n for n, f in enumerate(futs)}
        total, done = len(tasks), 0
        pending = set(futs)
        workerless_since: float | None = None
        try:
            while pending:
                finished = {f for f in pending if f.done()}
                if not finished:
                    time.sleep(_POLL_S)
                    finished = {f for f in pending if f.done()}
                for fut in sorted(finished, key=lambda f: index[f.key]):
                    pending.discard(fut)
                    done += 1
                    n = index[fut.key]
                    results[n] = fut.result()
                    if progress is not None:
                        progress(done, total, n, results[n])
                if finished:
                    workerless_since = None
                    continue
                now = time.monotonic()
                if client.scheduler_info(n_workers=-1).get("workers"):
                    workerless_since = None
                elif workerless_since is None:
                    workerless_since = now
                elif now - workerless_since > no_workers_timeout:
                    raise RunnerError(
                        f"the Dask scheduler at {scheduler} has had no workers for {no_workers_timeout:g} s with "
                        f"{len(pending)} of {total} tasks pending (workers lost: a worker that cannot import a "
                        "task's module dies unpickling it; see the workers' logs)", option="--scheduler")
        except BaseException:
            client.cancel(futs)
            raise
    finally:
        client.close()
    return results
