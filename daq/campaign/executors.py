"""Where a campaign's trials run: one interface, three executors.

* :class:`InlineExecutor`: in this process, one job at a time, when it is waited for (a
  trial here can show its progress and rest a real limb between trials; tests).
* :class:`ProcessExecutor`: a pool of worker processes on this machine (``--jobs N``).
* :class:`DaskExecutor`: a Dask cluster through a ``distributed.Client`` (a local one, or a
  running scheduler's).

The engine (:mod:`daq.campaign.engine`) submits jobs (a function and its picklable item,
:mod:`daq.campaign.jobs`), at most :attr:`Executor.capacity` at a time, and waits for them.
"""

from __future__ import annotations

import concurrent.futures
import os
import signal
import threading
import tomllib
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from daq.campaign.stopping import worker_start
from daq.core.errors import InputFileError

if TYPE_CHECKING:
    from daq.campaign.jobs import Task

Result = Any | BaseException
"""What a job gave back, or the exception it raised (a lost worker's too)."""


class Executor(Protocol):
    """Where jobs run: :class:`InlineExecutor` here, :class:`ProcessExecutor` in worker
    processes, :class:`DaskExecutor` on a cluster."""

    capacity: int | None
    """Jobs running at once (the engine submits no more), or None: every job at once."""
    in_process: bool
    """Jobs run in this process: a trial may take subscribers, and stop signals raise here
    between trials (a trial takes them over while it runs)."""
    flags_signals: bool
    """A stop signal may only be noted while jobs run (raised, it could land inside the
    executor's own locking); the engine then polls :meth:`wait` every so often."""

    def submit(self, fn: Callable[[Any], Any], item: Any) -> Any: ...

    def wait(self, handles: Sequence[Any], timeout_s: float) -> list[tuple[Any, Result]]:
        """Some of ``handles`` once finished (at least one, unless ``timeout_s`` passed
        first), each with its result or the exception it raised."""
        ...

    def finished(self, handles: Sequence[Any]) -> list[tuple[Any, Any]]:
        """Results already finished but not yet handed out (after an interruption)."""
        ...

    def cancel(self, handles: Sequence[Any]) -> None: ...

    def interrupt(self, signum: int) -> None:
        """Pass a stop signal on to the trials running elsewhere (they end interrupted)."""
        ...

    def describe(self) -> dict[str, Any]: ...

    def warm(self, task: Task) -> None:
        """Have every worker import and run what ``task`` needs once, before any task is
        submitted (and any worker that joins later, before its first): start-up, paid once
        per worker process."""
        ...

    def close(self) -> None:
        """Stop what the executor started for the run (a pool's workers); it may be used again."""
        ...


class _Deferred:
    """An inline job: run when it is waited for."""

    def __init__(self, fn: Callable[[Any], Any], item: Any) -> None:
        self.fn, self.item = fn, item


class InlineExecutor:
    """Runs each job in this process when it is waited for: for a schedule on a real limb,
    for tests, tiny sweeps and debugging a plan, with the same interface as the others."""

    capacity: int | None = 1
    in_process = True
    flags_signals = False

    def __init__(self) -> None:
        self.ran: list[Any] = []

    def submit(self, fn: Callable[[Any], Any], item: Any) -> Any:
        return _Deferred(fn, item)

    def wait(self, handles: Sequence[Any], timeout_s: float) -> list[tuple[Any, Result]]:
        if not handles:
            return []
        handle = handles[0]
        self.ran.append(handle.item)
        try:
            return [(handle, handle.fn(handle.item))]
        except Exception as exc:
            return [(handle, exc)]

    def completed(self, handles: Sequence[Any]) -> Iterator[tuple[Any, Result]]:
        """Each handle once, as it finishes, with its result or the exception it raised."""
        for handle in handles:
            yield from self.wait([handle], 0.0)

    def finished(self, handles: Sequence[Any]) -> list[tuple[Any, Any]]:
        return []

    def cancel(self, handles: Sequence[Any]) -> None:
        pass

    def interrupt(self, signum: int) -> None:
        pass  # the trial running here had the signal itself

    def describe(self) -> dict[str, Any]:
        return {"kind": "inline", "workers": 1}

    def warm(self, task: Task) -> None:
        pass  # this process: what the first task imports stays in it

    def close(self) -> None:
        pass


class ProcessExecutor:
    """Jobs in ``jobs`` worker processes on this machine, at most ``jobs`` at a time (so a
    campaign's ``running`` rows are the trials running). A stop signal is passed on to the
    workers' trials, which end interrupted, recordings closed."""

    in_process = False
    flags_signals = True

    def __init__(self, jobs: int) -> None:
        self.capacity: int | None = jobs
        self.pool: concurrent.futures.ProcessPoolExecutor | None = None

    def _pool(self) -> concurrent.futures.ProcessPoolExecutor:
        import multiprocessing

        if self.pool is None:
            # Forked workers start with what this process has imported (numpy, the
            # controllers, the simulated limb): seconds saved per worker. Elsewhere, or with
            # threads running (a fork copies only the calling thread), a fresh interpreter.
            methods = multiprocessing.get_all_start_methods()
            single = threading.active_count() == 1
            method = "fork" if "fork" in methods and single else "spawn"
            self.pool = concurrent.futures.ProcessPoolExecutor(
                self.capacity,
                mp_context=multiprocessing.get_context(method),
                initializer=_worker_start,
            )
        return self.pool

    def submit(self, fn: Callable[[Any], Any], item: Any) -> Any:
        return self._pool().submit(fn, item)

    def wait(self, handles: Sequence[Any], timeout_s: float) -> list[tuple[Any, Result]]:
        done, _ = concurrent.futures.wait(
            handles, timeout=timeout_s, return_when=concurrent.futures.FIRST_COMPLETED
        )
        return [(future, _outcome(future)) for future in handles if future in done]

    def finished(self, handles: Sequence[Any]) -> list[tuple[Any, Any]]:
        return [(f, f.result()) for f in handles if f.done() and f.exception() is None]

    def cancel(self, handles: Sequence[Any]) -> None:
        for future in handles:
            future.cancel()

    def interrupt(self, signum: int) -> None:
        import multiprocessing

        if signum == signal.SIGINT:  # a terminal's Ctrl-C reached the workers already
            return
        for worker in multiprocessing.active_children():
            if worker.pid is not None:
                os.kill(worker.pid, signum)

    def describe(self) -> dict[str, Any]:
        return {"kind": "processes", "workers": self.capacity}

    def warm(self, task: Task) -> None:
        # Start every worker now (each compiles the kernel as it starts), not at the first
        # submission, inside the run's clock; forked workers start with this process's
        # imports, spawned ones import on their first job.
        pool = self._pool()
        concurrent.futures.wait([pool.submit(os.getpid) for _ in range(self.capacity or 1)])

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True)
            self.pool = None


def _worker_start() -> None:
    """A pool worker's start: stop signals held back (:func:`worker_start`) and the
    compiled kernel loaded from numba's disk cache (or compiled) once, before any trial."""
    worker_start()
    compile_kernel()


def compile_kernel() -> None:
    """Best effort: a trial that needs the kernel reports its own errors."""
    try:
        from daq.sim.batch import compile_ahead

        compile_ahead()
    except Exception:
        pass


def _outcome(future: concurrent.futures.Future[Any]) -> Result:
    error = future.exception()
    return error if error is not None else future.result()


class DaskExecutor:
    """Tasks on a Dask cluster through a ``distributed.Client``; the caller owns the client."""

    capacity: int | None = None
    in_process = False
    flags_signals = False

    def __init__(self, client: Any) -> None:
        self.client = client
        self._completed: Any = None

    def submit(self, fn: Callable[[Any], Any], item: Any) -> Any:
        future = self.client.submit(fn, item, pure=False)
        if self._completed is not None:
            self._completed.add(future)
        return future

    def wait(self, handles: Sequence[Any], timeout_s: float) -> list[tuple[Any, Result]]:
        from distributed import as_completed

        if self._completed is None:  # one iterator for the run: no rescans of every future
            self._completed = as_completed(list(handles))
        batch = self._completed.next_batch(block=True)
        return [(future, self._result(future)) for future in batch]

    @staticmethod
    def _result(future: Any) -> Result:
        try:
            return future.result()
        except Exception as exc:
            return exc

    def completed(self, handles: Sequence[Any]) -> Iterator[tuple[Any, Result]]:
        """Each handle once, as it finishes, with its result or the exception it raised."""
        from distributed import as_completed

        for future in as_completed(list(handles)):
            yield future, self._result(future)

    def finished(self, handles: Sequence[Any]) -> list[tuple[Any, Any]]:
        done = []
        for future in handles:
            if future.status == "finished":
                try:
                    done.append((future, future.result(timeout=5)))
                except Exception:
                    continue
        return done

    def cancel(self, handles: Sequence[Any]) -> None:
        if handles:
            self.client.cancel(list(handles))

    def interrupt(self, signum: int) -> None:
        pass  # its tasks are cancelled; the workers are the cluster's

    def warm(self, task: Task) -> None:
        # A worker plugin, not a warm-up task: it runs on every worker now (this call waits
        # for them) and on any worker that joins or is restarted later, before its tasks.
        self.client.register_plugin(_preload_plugin(task))

    def describe(self) -> dict[str, Any]:
        info = self.client.scheduler_info()
        workers = info.get("workers", {})
        return {
            "kind": "dask",
            "scheduler": str(info.get("address", "")),
            "workers": len(workers),
            "threads": sum(int(w.get("nthreads", 1)) for w in workers.values()),
        }

    def close(self) -> None:
        self._completed = None


DASK_CONFIG: dict[str, Any] = {
    # A sweep's tasks are long and alike and nobody watches its cluster live, so Dask's
    # health checks and monitors poll less often and workers do not profile the trials
    # they run. At Dask's defaults an idle local cluster costs 40 ms of CPU a second in
    # this process and as much in each worker (7 and 3 ms with these), taken from trials
    # on a machine with as many workers as cores. benchmarks/bench_sweep.py measures it.
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.profile.enabled": False,
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.deploy.cluster-repr-interval": "10s",
    "distributed.client.scheduler-info-interval": "10s",
}
"""Dask settings for a local cluster of sweep workers (``dask.config.set(DASK_CONFIG)``
around its creation: the nannies hand them to the worker processes)."""

PRELOAD_PLUGIN = "daq-sweep-preload"

SECURITY_KEYS = ("tls_ca_file", "tls_client_cert", "tls_client_key")
"""A security file's keys: :class:`distributed.Security`'s own names for a client's side."""


def read_security(path: Path) -> dict[str, str]:
    """The TLS files a client presents to a running scheduler, as keywords of
    :class:`distributed.Security`, from a TOML file that names them (relative to the file)::

        tls_ca_file = "ca.pem"          # the CA that signed the cluster's certificates
        tls_client_cert = "client.pem"  # this user's certificate
        tls_client_key = "client.key"   # its key, unless it is in the certificate file
    """
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputFileError(path, "no such security file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputFileError(path, f"cannot be read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(path, f"is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(SECURITY_KEYS))
    if unknown:
        raise InputFileError(
            path, f"unknown key {unknown[0]!r}; expected {', '.join(SECURITY_KEYS)}"
        )
    for key in SECURITY_KEYS[:2]:
        if key not in data:
            raise InputFileError(path, f'needs {key} = "FILE.pem"')
    files: dict[str, str] = {}
    for key, name in data.items():
        if not isinstance(name, str) or not name:
            raise InputFileError(path, f"{key} must name a file, got {name!r}")
        file = path.parent / Path(name).expanduser()
        if not file.is_file():
            raise InputFileError(path, f"{key}: no such file {file}")
        files[key] = str(file)
    return files


def _preload_plugin(task: Task) -> Any:
    """A Dask worker plugin that runs :func:`warm_up` on each worker, in a thread so the
    worker keeps answering the scheduler meanwhile. Defined here, when Dask is in use, so
    importing this module never imports distributed."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class Preload(WorkerPlugin):
        name = PRELOAD_PLUGIN

        def __init__(self, task: Task) -> None:
            self.task = task

        async def setup(self, worker: Any) -> None:
            import asyncio

            from daq.campaign.executors import compile_kernel
            from daq.campaign.jobs import warm_up

            def warm() -> None:
                compile_kernel()  # the kernel once per worker, before any trial
                warm_up(self.task)

            await asyncio.get_running_loop().run_in_executor(None, warm)

    return Preload(task)
