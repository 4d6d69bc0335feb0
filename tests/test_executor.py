"""The one executor of datagen and the benchmark: inline and pool give the same results in
submission order among the finished; a dead worker is one error line; closing stops the rest."""

import operator
import os

import pytest

from l2s_mj.errors import L2SError
from l2s_mj.executor import Executor


@pytest.mark.parametrize("workers", [1, 2])
def test_inline_and_pool_give_every_result(workers):
    with Executor(operator.mul, workers=workers, label="test") as executor:
        assert executor.slots == workers
        results = sorted(executor.results((n, 3) for n in range(6)))
        assert results == [0, 3, 6, 9, 12, 15] and executor.busy() == 0
        executor.submit(2, 5)
        executor.submit(4, 5)
        assert executor.busy() == 2
        assert executor.next_result() in (10, 20)


def test_shared_arguments_reach_every_task():
    with Executor(pow, workers=1, mod=7) as executor:
        assert list(executor.results([(3, 2), (2, 5)])) == [2, 4]


def test_a_dead_worker_is_one_error_line():
    with Executor(os._exit, workers=2, label="bench") as executor:
        executor.submit(3)
        with pytest.raises(L2SError, match="^bench: a worker process died; run again to resume$"):
            executor.next_result()


def test_close_with_pending_tasks_stops_the_pool():
    import time

    executor = Executor(time.sleep, workers=2)
    executor.submit(30)
    started = time.monotonic()
    executor.close()
    assert time.monotonic() - started < 20 and executor.busy() == 0


def _process_and_threads(_):
    return os.getpid(), os.environ.get("OMP_NUM_THREADS")


def test_a_fresh_process_per_task_keeps_the_callers_threads(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    with Executor(_process_and_threads, fresh_process_per_task=True) as executor:
        first, second = executor.results([(0,), (1,)])
    assert first[0] != second[0] != os.getpid()
    assert first[1] == second[1] == "2"
    with Executor(_process_and_threads, workers=2, always_pool=True) as pool:
        assert {threads for _, threads in pool.results([(0,), (1,)])} == {"1"}
