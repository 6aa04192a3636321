"""The pluggable executor: same results, same order, same errors from every executor.

The functions evaluated are top-level so that spawned worker processes and Dask workers can
import them by reference.
"""
from __future__ import annotations

import os
import pickle
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from dropfoot.io.progress import Progress
from dropfoot.studies.executor import (
    DaskExecutor,
    EvaluationError,
    Executor,
    LocalExecutor,
    SerialExecutor,
    make_executor,
    seeds_for,
)

BASE_SEED = 20240611


# ---- functions evaluated in the workers (top-level: picklable by reference) ------------------

def noisy_quadratic(item: tuple[float, int]) -> float:
    """A seeded noisy quadratic, like one evaluation of a cost during optimisation."""
    x, seed = item
    rng = np.random.default_rng(seed)
    return float((x - 1.5) ** 2 + 0.1 * rng.normal() + 1e-3 * rng.standard_normal(50).sum())


def slow_then_fast(item: tuple[int, float]) -> tuple[int, float]:
    """Returns the index and the finishing time after a delay."""
    index, delay = item
    time.sleep(delay)
    return index, time.perf_counter()


def fail_on(item: tuple[int, float, bool]) -> int:
    """Sleeps ``delay`` then raises for the items flagged to fail."""
    index, delay, fail = item
    time.sleep(delay)
    if fail:
        raise ValueError(f"bad gain at item {index}")
    return index


def die_on(item: tuple[int, bool]) -> int:
    """Kills its worker process for the flagged item, as a crashing FMU would."""
    index, die = item
    if die:
        os._exit(3)
    return index


def worker_pid(_: object) -> int:
    return os.getpid()


def _items(n: int = 12) -> list[tuple[float, int]]:
    xs = np.linspace(-1.0, 4.0, n)
    return list(zip(xs.tolist(), seeds_for(BASE_SEED, n)))


# ---- fixtures -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def local_executor():
    with LocalExecutor(workers=2) as ex:
        yield ex


@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, host="127.0.0.1")
    try:
        yield cluster
    finally:
        cluster.close()


@pytest.fixture(scope="module")
def dask_executor(dask_cluster):
    with DaskExecutor(cluster=dask_cluster) as ex:
        yield ex


@pytest.fixture(params=["serial", "local", "dask"])
def executor(request):
    if request.param == "serial":
        return SerialExecutor()
    return request.getfixturevalue(f"{request.param}_executor")


# ---- same results whatever the executor ---------------------------------------------------

def test_all_executors_give_identical_results(local_executor, dask_executor):
    items = _items(16)
    expected = [noisy_quadratic(item) for item in items]
    serial = SerialExecutor().map(noisy_quadratic, items)
    local = local_executor.map(noisy_quadratic, items)
    dask = dask_executor.map(noisy_quadratic, items)
    assert serial == expected  # bit for bit, not approximately
    assert local == expected
    assert dask == expected
    # and again on the reused pool / client
    assert local_executor.map(noisy_quadratic, items) == expected
    assert dask_executor.map(noisy_quadratic, items) == expected


def test_make_executor_dask_by_address_gives_identical_results(dask_cluster):
    items = _items(6)
    with make_executor(dask_cluster.scheduler_address, None, timeout=10) as ex:
        assert isinstance(ex, DaskExecutor)
        assert ex.workers == 2
        assert ex.map(noisy_quadratic, items) == [noisy_quadratic(i) for i in items]


def test_order_preserved_when_items_take_different_times(executor):
    n = 6
    parallel = executor.workers > 1
    # item 0 is much the slowest: with two or more workers, later items finish before it
    items = [(i, (0.8 if i == 0 else 0.02) if parallel else 0.0) for i in range(n)]
    arrivals: list[int] = []
    results = executor.map(slow_then_fast, items, progress=lambda d, t: arrivals.append(d))
    assert [index for index, _ in results] == list(range(n))
    assert arrivals == list(range(1, n + 1))
    if parallel:  # the items really did finish out of order
        finished = [t for _, t in results]
        assert finished[0] > min(finished[1:])


def test_duplicate_items_are_each_evaluated(executor):
    items = [(0.0, 7)] * 4
    assert executor.map(noisy_quadratic, items) == [noisy_quadratic((0.0, 7))] * 4


def test_empty_items(executor):
    calls = []
    assert executor.map(noisy_quadratic, [], progress=lambda d, t: calls.append(d)) == []
    assert calls == []


# ---- errors -------------------------------------------------------------------------------

def test_exception_becomes_evaluation_error_naming_index(executor):
    items = [(i, 0.0, i == 3) for i in range(6)]
    with pytest.raises(EvaluationError) as info:
        executor.map(fail_on, items, description="sweep")
    err = info.value
    assert err.index == 3
    assert "evaluation 3" in str(err)
    assert "bad gain at item 3" in str(err)
    assert "ValueError" in str(err)
    assert "sweep" in str(err)
    assert isinstance(err.__cause__, ValueError)
    assert "bad gain at item 3" in str(err.__cause__)
    # the executor is still usable afterwards
    assert executor.map(fail_on, [(0, 0.0, False), (1, 0.0, False)]) == [0, 1]


def test_lowest_failing_index_is_reported_like_a_serial_loop(executor):
    # item 1 fails late, item 4 fails early: every executor reports item 1
    items = [(0, 0.0, False), (1, 0.4, True), (2, 0.0, False), (3, 0.0, False),
             (4, 0.0, True), (5, 0.0, False)]
    with pytest.raises(EvaluationError) as info:
        executor.map(fail_on, items)
    assert info.value.index == 1
    assert "bad gain at item 1" in str(info.value)


def test_evaluation_error_is_picklable():
    err = EvaluationError(5, "ValueError: boom", "cohort", "(1, 2)")
    back = pickle.loads(pickle.dumps(err))
    assert (back.index, back.message, str(back)) == (5, "ValueError: boom", str(err))


def test_local_executor_rejects_unpicklable_function_clearly():
    with LocalExecutor(workers=2) as ex:
        with pytest.raises(TypeError, match="top-level function"):
            ex.map(lambda x: x, [1, 2])
        assert ex._pool is None  # refused before any process was started


def test_local_executor_recovers_from_a_crashed_worker():
    with LocalExecutor(workers=2) as ex:
        with pytest.raises(EvaluationError, match="terminated abruptly"):
            ex.map(die_on, [(0, False), (1, True), (2, False)])
        assert ex.map(die_on, [(0, False), (1, False)]) == [0, 1]  # on a fresh pool


# ---- progress -----------------------------------------------------------------------------

def test_progress_called_total_times_ending_at_total(executor):
    items = _items(7)
    calls: list[tuple[int, int]] = []
    executor.map(noisy_quadratic, items, progress=lambda d, t: calls.append((d, t)))
    assert len(calls) == 7
    assert calls[-1] == (7, 7)
    assert [d for d, _ in calls] == list(range(1, 8))
    assert all(t == 7 for _, t in calls)


def test_a_progress_stage_draws_the_map_as_a_bar_on_a_terminal(capsys):
    stage = Progress(terminal=True).stage("cohort", total=4, unit="eval")
    SerialExecutor().map(noisy_quadratic, _items(4), progress=stage)
    stage.close()
    captured = capsys.readouterr()
    assert captured.out == ""
    assert "cohort" in captured.err and "4/4" in captured.err


# ---- seeds --------------------------------------------------------------------------------

def test_seeds_for_is_reproducible_and_prefix_independent():
    assert seeds_for(BASE_SEED, 5) == seeds_for(BASE_SEED, 5)
    assert seeds_for(BASE_SEED, 5)[:3] == seeds_for(BASE_SEED, 3)
    seeds = seeds_for(BASE_SEED, 100)
    assert len(set(seeds)) == 100
    assert all(type(s) is int and 0 <= s < 2**64 for s in seeds)
    assert seeds_for(BASE_SEED + 1, 5) != seeds_for(BASE_SEED, 5)
    assert seeds_for(BASE_SEED, 0) == []
    np.random.default_rng(seeds[0])  # usable as a generator seed
    expected = np.random.SeedSequence(BASE_SEED).spawn(2)[1].generate_state(1, np.uint64)[0]
    assert seeds[1] == int(expected)


def test_seeds_for_rejects_bad_arguments():
    with pytest.raises(ValueError):
        seeds_for(-1, 3)
    with pytest.raises(ValueError):
        seeds_for(1, -3)
    with pytest.raises(TypeError):
        seeds_for(1.5, 3)  # type: ignore[arg-type]


# ---- choosing an executor -----------------------------------------------------------------

def test_make_executor_picks_the_right_class():
    with make_executor(None, 1) as ex:
        assert isinstance(ex, SerialExecutor) and ex.workers == 1
    with make_executor(None, 2) as ex:
        assert isinstance(ex, LocalExecutor) and ex.workers == 2
        assert ex._pool is None  # lazily created
    with make_executor(None, None) as ex:
        cpus = os.cpu_count() or 1
        assert ex.workers == cpus
        assert isinstance(ex, LocalExecutor if cpus > 1 else SerialExecutor)
    for ex in (SerialExecutor(), LocalExecutor(2)):
        assert isinstance(ex, Executor)
    with pytest.raises(ValueError, match="workers"):
        make_executor(None, 0)


def test_local_pool_is_reused_across_map_calls(local_executor):
    pool = local_executor._get_pool()
    pids = set(local_executor.map(worker_pid, range(8)))
    pids |= set(local_executor.map(worker_pid, range(8)))
    assert local_executor._pool is pool
    assert 1 <= len(pids) <= 2
    assert os.getpid() not in pids


def _closed_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_scheduler_fails_quickly_naming_the_address():
    pytest.importorskip("distributed")
    address = f"tcp://127.0.0.1:{_closed_port()}"
    start = time.perf_counter()
    with pytest.raises(ConnectionError) as info:
        make_executor(address, None, timeout=1)
    assert time.perf_counter() - start < 10
    assert address in str(info.value)


@pytest.mark.parametrize("address", ["not-an-address", "foo://host:8786", "  "])
def test_malformed_scheduler_address_fails_naming_it(address):
    pytest.importorskip("distributed")
    with pytest.raises(ValueError) as info:
        make_executor(address, None, timeout=1)
    assert repr(address) in str(info.value)


def test_missing_dask_gives_a_clear_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # makes `import distributed` fail
    with pytest.raises(ImportError, match=r"dask\[distributed\]"):
        DaskExecutor("tcp://127.0.0.1:8786")


def test_package_works_without_dask():
    code = ("import sys; sys.modules['dask'] = None; sys.modules['distributed'] = None\n"
            "from dropfoot.studies.executor import make_executor, seeds_for\n"
            "print(make_executor(None, 1).map(abs, [-1, -2]), len(seeds_for(1, 3)))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True).stdout
    assert out.strip() == "[1, 2] 3"
