"""One pluggable way to run many independent evaluations in parallel.

Controller optimisation, the sensitivity sweeps of Tables 4–5 and the virtual-patient cohorts
all evaluate one function over many independent items (a parameter set, a grid point, a
patient). They do it through an :class:`Executor`::

    with Progress() as progress, make_executor(args.scheduler, args.workers) as ex:
        evaluating = progress.stage("cohort", total=len(items), unit="eval")
        results = ex.map(evaluate_patient, items, progress=evaluating, description="cohort")

(:class:`dropfoot.io.progress.Progress`: a bar on a terminal, a line per stage elsewhere.)

Three executors share that interface:

* :class:`SerialExecutor` runs in the calling process: for debugging (breakpoints and
  tracebacks work as usual) and tiny jobs.
* :class:`LocalExecutor` (the default) runs a pool of worker processes on this machine.
* :class:`DaskExecutor` sends the work to a Dask distributed cluster, for users who outgrow one
  machine (``--scheduler tcp://host:8786``), or to a ``LocalCluster`` in the tests.

Design
------
Why ``spawn``
    The worker processes of :class:`LocalExecutor` are started with the ``spawn`` method, never
    ``fork``. FMUs are shared libraries with their own global state, fmpy holds ctypes handles,
    and casadi (like OpenMP and BLAS runtimes) may hold threads and locks; a forked child
    inherits a copy of all of that in whatever state the parent's threads left it, which can
    deadlock or crash at random. A spawned child starts a fresh interpreter and imports what it
    needs. The price is that ``fn`` and the items are sent by pickling: ``fn`` must be a
    top-level function of an importable module (not a lambda, not a local function, not a
    function typed into an interactive session), and a script that creates a
    :class:`LocalExecutor` must keep its work under ``if __name__ == "__main__":``, as the
    ``dropfoot`` console script does. Dask's own worker processes are spawned too.

Why the results are identical whatever the executor
    Two rules make a run independent of the executor and of the number of workers:

    1. :meth:`Executor.map` returns the results *in the order of the items*, however the
       evaluations were scheduled and whichever finished first; only the progress callback sees
       the completion order.
    2. No evaluation draws on shared or per-worker random state. Every item carries its own seed,
       made by :func:`seeds_for` from one base seed with :class:`numpy.random.SeedSequence`;
       the seed of item ``i`` depends on the base seed and ``i`` only, not on how many items
       there are, nor on which worker runs it, nor on what that worker ran before.

    Given a deterministic ``fn`` (the same item gives the same result), the list returned is
    then the same, bit for bit, from every executor. Errors follow the same rule: whichever
    executor runs the work, the error raised is the one of the *lowest-index* item that fails,
    exactly as a serial loop would stop at it.

Errors
    An exception raised by ``fn`` is re-raised in the caller as :class:`EvaluationError`, which
    names the item's index and the original message and chains the original exception (with the
    worker's traceback where the executor provides it). Once an item has failed, the items after
    it that have not started are cancelled.
"""
from __future__ import annotations

import concurrent.futures
import contextlib
import multiprocessing
import os
import pickle
import signal
import threading
import uuid
from concurrent.futures.process import BrokenProcessPool
from typing import (
    Any,
    Callable,
    Iterable,
    Iterator,
    Protocol,
    Sequence,
    TypeVar,
    runtime_checkable,
)

import numpy as np

from dropfoot.errors import EvaluationError

__all__ = [
    "Executor",
    "SerialExecutor",
    "LocalExecutor",
    "DaskExecutor",
    "EvaluationError",
    "make_executor",
    "seeds_for",
    "DASK_REQUIREMENT",
]

T = TypeVar("T")
R = TypeVar("R")

ProgressCallback = Callable[[int, int], None]
"""``progress(done, total)``: called once per result as results arrive."""

DASK_REQUIREMENT = "dask[distributed]"
"""The package to install for :class:`DaskExecutor` (``pip install "dask[distributed]"``)."""

_MISSING: Any = object()


# --------------------------------------------------------------------------------------------
# Errors and seeds
# --------------------------------------------------------------------------------------------

def _short_repr(obj: Any, limit: int = 120) -> str:
    try:
        text = repr(obj)
    except Exception:  # a broken __repr__ must not hide the real error
        text = f"<{type(obj).__name__}>"
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _evaluation_error(index: int, exc: BaseException, items: Sequence[Any],
                      description: str) -> EvaluationError:
    message = f"{type(exc).__name__}: {exc}"
    return EvaluationError(index, message, description, _short_repr(items[index]))


def seeds_for(base_seed: int, n: int) -> list[int]:
    """One independent, reproducible seed per evaluation.

    The seeds are the first 64-bit words of the children of
    ``numpy.random.SeedSequence(base_seed).spawn(n)``. Child ``i`` depends only on
    ``base_seed`` and ``i``, so ``seeds_for(s, 5)[:3] == seeds_for(s, 3)``: adding items to a
    study does not change the seeds of the items already there, and no seed depends on the
    executor or on the number of workers.

    Parameters
    ----------
    base_seed : int
        Non-negative seed of the whole run (e.g. the ``--seed`` option).
    n : int
        Number of seeds, one per item.

    Returns
    -------
    list of int
        ``n`` seeds in ``[0, 2**64)``, each suitable for ``numpy.random.default_rng``. (The
        legacy ``numpy.random.seed`` wants ``seed % 2**32``.)

    Raises
    ------
    ValueError
        If ``base_seed`` is negative or ``n`` is negative.
    """
    if isinstance(base_seed, bool) or not isinstance(base_seed, (int, np.integer)):
        raise TypeError(f"base_seed must be an int, not {type(base_seed).__name__}")
    if base_seed < 0:
        raise ValueError(f"base_seed must be non-negative, got {base_seed}")
    if n < 0:
        raise ValueError(f"n must be non-negative, got {n}")
    children = np.random.SeedSequence(int(base_seed)).spawn(int(n))
    return [int(child.generate_state(1, dtype=np.uint64)[0]) for child in children]


# --------------------------------------------------------------------------------------------
# The common part: collect results in item order, stop at the lowest failing index
# --------------------------------------------------------------------------------------------

Event = tuple[int, Any, "BaseException | None"]
"""``(index, result, None)`` for a success, ``(index, None, exception)`` for a failure."""


def _collect(events: Iterator[Event], items: Sequence[Any], *,
             progress: ProgressCallback | None, description: str,
             cancel_after: Callable[[int], None]) -> list:
    """Put results arriving in any order back in item order.

    ``events`` yields outcomes in completion order. On the first failure at index ``k`` the
    items after ``k`` are cancelled (``cancel_after(k)``) and their outcomes are ignored; the
    loop still waits for every item before ``k``, because one of them may fail too, and the
    error raised is that of the lowest failing index: the one a serial loop would raise.
    """
    total = len(items)
    results = [_MISSING] * total
    done = 0
    prefix = 0  # results[:prefix] are all in
    failed: tuple[int, BaseException] | None = None
    for index, value, exc in events:
        if failed is not None and index > failed[0]:
            continue
        if exc is not None:
            failed = (index, exc)
            cancel_after(index)
        else:
            results[index] = value
            done += 1
            if progress is not None:
                progress(done, total)
        while prefix < total and results[prefix] is not _MISSING:
            prefix += 1
        if prefix == total or (failed is not None and prefix >= failed[0]):
            break
    if failed is not None:
        index, exc = failed
        raise _evaluation_error(index, exc, items, description) from exc
    if prefix != total:  # pragma: no cover - an executor lost results without an error
        raise RuntimeError(f"executor returned {done} of {total} results")
    return results


@runtime_checkable
class Executor(Protocol):
    """What every executor offers: an ordered ``map``, ``close`` and ``with`` support.

    Attributes
    ----------
    workers : int
        How many evaluations can run at once.
    """

    workers: int

    def map(self, fn: Callable[[T], R], items: Iterable[T], *,
            progress: ProgressCallback | None = None, description: str = "") -> list[R]:
        """Evaluate ``fn(item)`` for every item; return the results in the order of ``items``.

        Parameters
        ----------
        fn : callable
            A picklable top-level function of one argument.
        items : iterable
            Picklable arguments, one per evaluation (carry a seed from :func:`seeds_for` in
            each item that needs randomness).
        progress : callable, optional
            ``progress(done, total)``, called once per result as results arrive, the last call
            being ``(total, total)`` when all succeed.
        description : str, optional
            Name of the job, used in error messages (and, for Dask, in task keys).

        Returns
        -------
        list
            ``[fn(item) for item in items]``, in that order.

        Raises
        ------
        EvaluationError
            If ``fn`` raises for some item: the lowest failing index is reported, with the
            original exception chained.
        """
        ...

    def close(self) -> None:
        """Release the workers (idempotent)."""
        ...

    def __enter__(self) -> "Executor":
        ...

    def __exit__(self, *exc_info: object) -> None:
        ...


class _ExecutorBase:
    """Context-manager support shared by the executors."""

    workers: int

    def __enter__(self):
        return self

    def __exit__(self, exc_type, *exc_info: object) -> None:
        if exc_type is not None and issubclass(exc_type, KeyboardInterrupt):
            self.terminate()
        else:
            self.close()

    def close(self) -> None:  # pragma: no cover - overridden
        pass

    def terminate(self) -> None:
        """Stop at once, without waiting for running evaluations (after a Ctrl-C)."""
        self.close()


# --------------------------------------------------------------------------------------------
# Serial
# --------------------------------------------------------------------------------------------

class SerialExecutor(_ExecutorBase):
    """Runs every evaluation in the calling process, one after the other.

    For debugging (breakpoints, profilers and tracebacks work as usual) and for jobs too small to
    be worth starting processes. ``fn`` need not be picklable here, but keep it so: the same code
    must run on the parallel executors.
    """

    workers = 1

    def __repr__(self) -> str:
        return "SerialExecutor()"

    def map(self, fn: Callable[[T], R], items: Iterable[T], *,
            progress: ProgressCallback | None = None, description: str = "") -> list[R]:
        """See :meth:`Executor.map`."""
        items = list(items)

        def events() -> Iterator[Event]:
            for index, item in enumerate(items):
                try:
                    value = fn(item)
                except Exception as exc:
                    yield index, None, exc
                    return
                yield index, value, None

        if not items:
            return []
        return _collect(events(), items, progress=progress, description=description,
                        cancel_after=lambda index: None)

    def close(self) -> None:
        """Nothing to release."""


# --------------------------------------------------------------------------------------------
# Local processes
# --------------------------------------------------------------------------------------------

def _default_workers() -> int:
    return os.cpu_count() or 1


@contextlib.contextmanager
def _quiet_cancelled_future_race() -> Iterator[None]:
    """Silence one race of CPython's ProcessPoolExecutor (3.11): when workers are killed while
    ``shutdown(cancel_futures=True)`` cancels the pending futures, its manager thread may try to
    set the broken-pool error on a future already cancelled and die with ``InvalidStateError``,
    printing a traceback after our one-line Ctrl-C message. Nothing is lost: those futures are
    cancelled on purpose. Any other thread exception is reported as usual."""
    from concurrent.futures import InvalidStateError
    from concurrent.futures.process import _ExecutorManagerThread

    previous = threading.excepthook

    def hook(args) -> None:
        if not (issubclass(args.exc_type, InvalidStateError)
                and isinstance(args.thread, _ExecutorManagerThread)):
            previous(args)

    threading.excepthook = hook
    try:
        yield
    finally:
        threading.excepthook = previous


def _ignore_sigint() -> None:
    """Worker initialiser: a Ctrl-C in the terminal reaches every process of the group; the
    workers leave it to the parent, which stops them (no traceback per worker)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _check_workers(workers: int | None) -> int:
    if workers is None:
        return _default_workers()
    if isinstance(workers, bool) or not isinstance(workers, (int, np.integer)) or workers < 1:
        raise ValueError(f"workers must be a positive integer, got {workers!r}")
    return int(workers)


class LocalExecutor(_ExecutorBase):
    """A pool of worker processes on this machine, started with the ``spawn`` method.

    The pool is created on the first :meth:`map` and reused by the later ones (starting a
    spawned interpreter and importing numpy, casadi and fmpy takes about a second per worker), so
    keep one executor for a whole run and close it at the end (or use ``with``). If a worker
    dies (e.g. an FMU crashes the process), that ``map`` fails with :class:`EvaluationError` and
    the next ``map`` starts a fresh pool.

    Parameters
    ----------
    workers : int, optional
        Number of worker processes; ``os.cpu_count()`` by default.
    """

    def __init__(self, workers: int | None = None) -> None:
        self.workers = _check_workers(workers)
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None

    def __repr__(self) -> str:
        return f"LocalExecutor(workers={self.workers})"

    def _get_pool(self) -> concurrent.futures.ProcessPoolExecutor:
        if self._pool is None:
            self._pool = concurrent.futures.ProcessPoolExecutor(
                max_workers=self.workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=_ignore_sigint)
        return self._pool

    def map(self, fn: Callable[[T], R], items: Iterable[T], *,
            progress: ProgressCallback | None = None, description: str = "") -> list[R]:
        """See :meth:`Executor.map`.

        Raises
        ------
        TypeError
            If ``fn`` cannot be pickled (a lambda, a local function, ...).
        """
        items = list(items)
        if not items:
            return []
        try:
            pickle.dumps(fn)
        except Exception as exc:
            raise TypeError(
                f"{fn!r} cannot be sent to worker processes: it must be a top-level function "
                f"of an importable module (not a lambda or a local function): {exc}") from exc

        pool = self._get_pool()
        try:
            futures = [pool.submit(fn, item) for item in items]
        except BrokenProcessPool:
            self._discard_pool()
            pool = self._get_pool()
            futures = [pool.submit(fn, item) for item in items]
        index_of = {future: index for index, future in enumerate(futures)}

        def events() -> Iterator[Event]:
            for future in concurrent.futures.as_completed(futures):
                if future.cancelled():
                    continue
                index = index_of[future]
                exc = future.exception()
                if exc is None:
                    yield index, future.result(), None
                else:
                    # The worker's traceback is chained to exc as a _RemoteTraceback.
                    yield index, None, exc

        def cancel_after(index: int) -> None:
            for future in futures[index + 1:]:
                future.cancel()

        try:
            return _collect(events(), items, progress=progress, description=description,
                            cancel_after=cancel_after)
        except EvaluationError as err:
            if isinstance(err.__cause__, BrokenProcessPool):
                self._discard_pool()
            raise
        finally:
            for future in futures:  # after an error or an interrupt: drop what has not started
                future.cancel()

    def _discard_pool(self) -> None:
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)

    def close(self) -> None:
        """Shut the worker processes down (waits for running evaluations; idempotent)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)

    def terminate(self) -> None:
        """Kill the worker processes without waiting for running evaluations (idempotent)."""
        pool, self._pool = self._pool, None
        if pool is not None:
            # ProcessPoolExecutor has no public way to stop running work; its _processes
            # (pid -> Process) has been there since Python 3.2.
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
            with _quiet_cancelled_future_race():
                pool.shutdown(wait=True, cancel_futures=True)


# --------------------------------------------------------------------------------------------
# Dask
# --------------------------------------------------------------------------------------------

def _import_distributed():
    """``dask.distributed``, imported only when a Dask executor is asked for."""
    try:
        import distributed
    except ImportError as exc:
        raise ImportError(
            f"the Dask executor (--scheduler) needs the package {DASK_REQUIREMENT!r}, which is "
            f"not installed: pip install \"{DASK_REQUIREMENT}\"") from exc
    return distributed


DASK_PROTOCOLS = ("tcp", "tls", "inproc", "ucx", "ws", "wss")
"""Schemes of a Dask scheduler address (``tcp://host:8786``); a bare ``host:port`` is tcp."""


def _check_address(address: str) -> None:
    """Refuse a malformed scheduler address before Dask starts its event loop for it."""
    text = address.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    host, colon, port = rest.rpartition(":")
    if scheme not in DASK_PROTOCOLS or (scheme != "inproc" and not (colon and host and port)):
        raise ValueError(f"invalid Dask scheduler address {address!r}: expected "
                         f"PROTOCOL://HOST:PORT with PROTOCOL one of {', '.join(DASK_PROTOCOLS)}")


class DaskExecutor(_ExecutorBase):
    """Evaluations as tasks on a Dask distributed cluster.

    Each item becomes one task (``client.submit(fn, item, pure=False)``: equal items are still
    evaluated separately); results are gathered back in item order. The workers of the cluster
    must be able to import ``fn``'s module, i.e. have ``dropfoot`` installed in the same version.

    Parameters
    ----------
    address : str, optional
        Address of a running scheduler, e.g. ``"tcp://host:8786"``.
    cluster : optional
        A cluster object (e.g. ``dask.distributed.LocalCluster``) to connect to instead. The
        caller keeps ownership: :meth:`close` closes this executor's client, not the cluster.
        With neither ``address`` nor ``cluster``, Dask starts a ``LocalCluster`` of its own,
        closed with the executor.
    timeout : float, optional
        Seconds to wait for the scheduler when connecting (default 10).

    Raises
    ------
    ImportError
        If ``dask[distributed]`` is not installed (the message says what to install).
    ValueError
        If ``address`` is not a valid scheduler address, or both ``address`` and ``cluster``
        are given.
    ConnectionError
        If the scheduler at ``address`` cannot be reached within ``timeout``.
    """

    def __init__(self, address: str | None = None, cluster: Any = None, *,
                 timeout: float = 10.0) -> None:
        if address is not None and cluster is not None:
            raise ValueError("give a Dask scheduler address or a cluster, not both")
        if address is not None:
            _check_address(address)
        distributed = _import_distributed()
        self.address = address
        target = cluster if cluster is not None else address
        try:
            self._client = distributed.Client(target, timeout=timeout, set_as_default=False)
        except (ValueError, TypeError) as exc:
            raise ValueError(f"invalid Dask scheduler address {address!r}: {exc}") from exc
        except (OSError, TimeoutError) as exc:  # connection refused, unknown host, time-out
            raise ConnectionError(
                f"could not connect to the Dask scheduler at {address!r} within {timeout:g} s: "
                f"{exc}") from exc
        self._closed = False

    def __repr__(self) -> str:
        where = self.address if self.address is not None else self._client.scheduler.address
        return f"DaskExecutor({where!r})"

    @property
    def client(self):
        """The ``dask.distributed.Client`` in use."""
        return self._client

    @property
    def workers(self) -> int:  # type: ignore[override]
        """Total number of worker threads in the cluster now (at least 1)."""
        return max(1, sum(self._client.nthreads().values()))

    def map(self, fn: Callable[[T], R], items: Iterable[T], *,
            progress: ProgressCallback | None = None, description: str = "") -> list[R]:
        """See :meth:`Executor.map`."""
        if self._closed:
            raise RuntimeError("this DaskExecutor is closed")
        items = list(items)
        if not items:
            return []
        distributed = _import_distributed()
        client = self._client
        prefix = (description or getattr(fn, "__name__", "evaluate")).replace(" ", "_")
        token = uuid.uuid4().hex
        # Submission order is the scheduler's priority order, so items start roughly in order.
        futures = [client.submit(fn, item, key=f"{prefix}-{token}-{index}", pure=False)
                   for index, item in enumerate(items)]
        index_of = {future.key: index for index, future in enumerate(futures)}

        def events() -> Iterator[Event]:
            completed = distributed.as_completed(futures, loop=client.loop, with_results=True,
                                                 raise_errors=False)
            for future, outcome in completed:
                index = index_of[future.key]
                if future.status == "finished":
                    yield index, outcome, None
                elif future.status == "error":
                    _, exc, tb = outcome
                    yield index, None, exc.with_traceback(tb)
                else:  # cancelled by us (index after a failure, ignored) or lost by the cluster
                    exc = outcome if isinstance(outcome, BaseException) else None
                    yield index, None, exc or RuntimeError(f"task {future.status}")

        def cancel_after(index: int) -> None:
            rest = futures[index + 1:]
            if rest:
                client.cancel(rest)

        try:
            return _collect(events(), items, progress=progress, description=description,
                            cancel_after=cancel_after)
        finally:
            pending = [f for f in futures if not f.done()]
            if pending:
                client.cancel(pending)

    def close(self) -> None:
        """Close the client (and a cluster Dask started for it; idempotent)."""
        if not self._closed:
            self._closed = True
            self._client.close()


# --------------------------------------------------------------------------------------------
# Choosing one
# --------------------------------------------------------------------------------------------

def make_executor(scheduler: str | None, workers: int | None, *,
                  timeout: float = 10.0) -> Executor:
    """The executor for the command-line options ``--scheduler`` and ``--workers``.

    Parameters
    ----------
    scheduler : str or None
        ``None``: this machine. Otherwise the address of a Dask scheduler, e.g.
        ``"tcp://host:8786"`` (the scheme defaults to ``tcp``).
    workers : int or None
        Number of local worker processes (``os.cpu_count()`` by default; ``1`` runs serially in
        this process). Ignored with a scheduler: the cluster has its own workers.
    timeout : float, optional
        Seconds to wait for a scheduler when connecting.

    Returns
    -------
    Executor
        :class:`SerialExecutor` (``workers == 1``), :class:`LocalExecutor` or
        :class:`DaskExecutor`.

    Raises
    ------
    ValueError
        Bad ``workers`` or a malformed scheduler address (the message names it).
    ConnectionError
        No scheduler reachable at the address within ``timeout`` (the message names it).
    ImportError
        A scheduler was given but ``dask[distributed]`` is not installed.
    """
    if scheduler is None:
        n = _check_workers(workers)
        return SerialExecutor() if n == 1 else LocalExecutor(n)
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise ValueError(f"invalid Dask scheduler address {scheduler!r}: expected e.g. "
                         f"'tcp://host:8786'")
    return DaskExecutor(scheduler.strip(), timeout=timeout)
