"""One executor for independent tasks: inline, a local process pool or Ray tasks.

Datagen's episodes and the benchmark's episodes both run through ``Executor``. One policy for
every worker: a pool worker process (spawned, not forked: a forked child of a process that has
used torch's OpenMP pool can deadlock) dies with its parent (``io.die_with_parent``) and, like
a Ray worker, runs one thread per library (``WORKER_ENV``: the pool or the cluster already uses
every core). ``ray_address="local"`` starts a local Ray instance on ``LOCAL_RAY_CPUS`` CPUs; a
Ray session the executor started ends when it closes. Closing with tasks still running kills
the pool's workers or cancels the Ray tasks, so none goes on writing into an output folder.
"""

from __future__ import annotations

import multiprocessing
import os
import platform
import socket
import sys
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

from l2s_mj.errors import L2SError
from l2s_mj.io import die_with_parent

# LP_NUM_THREADS=0: Mesa's llvmpipe rasterises in the rendering thread instead of handing tiles to
# helper threads (the same pixels, tests/test_sensor_camera.py; a worker already has a core of its own).
# OPENCV_FOR_THREADS_NUM=1: OpenCV's stereo matching in one thread (the same disparities; two threads
# spent 146 instead of 129 CPU ms on a 640 x 480 pair on a 2-core AMD EPYC).
WORKER_ENV = {"OMP_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "LP_NUM_THREADS": "0", "OPENCV_FOR_THREADS_NUM": "1"}
LOCAL_RAY = "local"
LOCAL_RAY_CPUS = os.cpu_count() or 1
RAY_CONNECT_TIMEOUT_S = 10.0  # a cluster address is probed for this long before Ray is asked to join it


def cpu_model() -> str:
    """This machine's CPU model (``model name`` in /proc/cpuinfo, else the platform's processor string)."""
    try:
        return next(line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                    if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def local_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def probe_ray_address(address: str | None, label: str) -> None:
    """Refuse (L2SError, within ``RAY_CONNECT_TIMEOUT_S``) a ``HOST:PORT`` or ``ray://HOST:PORT``
    where nothing listens; Ray itself would retry for minutes. Commands call it before any work."""
    if not address or address == LOCAL_RAY:
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        return  # "auto" and other forms Ray resolves itself
    try:
        socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S).close()
    except OSError as error:
        reason = "timed out" if isinstance(error, TimeoutError) else (error.strerror or type(error).__name__)
        raise L2SError(f"{label}: nothing answers at the Ray address {address!r} ({reason} within "
                       f"{RAY_CONNECT_TIMEOUT_S:g} s); start the cluster (`ray start --head`), check the address, "
                       "or use --ray local") from None


def _worker_setup(parent_pid: int, one_thread: bool = True) -> None:
    """In a pool worker: die with the parent, headless GL, one thread per library (``one_thread``)."""
    die_with_parent(parent_pid)
    os.environ.setdefault("MUJOCO_GL", "egl")
    if not one_thread:
        return
    os.environ.update(WORKER_ENV)
    if "numba" in sys.modules:  # imported with the parent's main module, before this setup: read the new threads
        sys.modules["numba"].core.config.reload_config()


def stop_pool(pool, finished: bool) -> None:
    """Shut a process pool down; while work still runs (an error or an interrupt), kill its workers
    first, so that none goes on writing into the output folder."""
    if not finished:
        for process in list((getattr(pool, "_processes", None) or {}).values()):
            process.kill()
    pool.shutdown(wait=True, cancel_futures=True)


class Executor:
    """Runs ``function(*args, **kwargs, **shared)`` for each ``submit(*args, **kwargs)``: inline for one worker, in a
    pool of ``workers`` processes, or as Ray tasks at ``ray_address`` (a cluster, or ``local``).

    ``always_pool`` runs even one worker as a process (work beside the caller's own);
    ``fresh_process_per_task`` gives each task a new pool process (nothing a task built outlives it)
    with the caller's threads (a step the caller waits for, not a share of a full pool).
    ``label`` starts its error lines. ``next_result()`` returns the result of the earliest
    submitted task among those finished (inline: runs the earliest one).
    """

    def __init__(self, function: Callable, workers: int = 1, ray_address: str | None = None, label: str = "run",
                 always_pool: bool = False, fresh_process_per_task: bool = False, **shared):
        self.function = function
        self.label = label
        self.shared = shared
        self.workers = max(1, int(workers))
        if not ray_address and self.workers > local_cores():
            print(f"{label}: --workers {self.workers} is more than the {local_cores()} cores here; running "
                  f"{local_cores()} worker processes", file=sys.stderr)
            self.workers = local_cores()
        self.pending: dict = {}  # pool future or Ray reference -> submission number
        self._inline: list[tuple[tuple, dict]] = []
        self._submitted = 0
        self._pool = None
        self._ray = None
        self._ray_started = False
        if ray_address:
            self._start_ray(ray_address)
        elif self.workers > 1 or always_pool or fresh_process_per_task:
            self._pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_worker_setup,
                                             initargs=(os.getpid(), not fresh_process_per_task),
                                             max_tasks_per_child=1 if fresh_process_per_task else None)

    def _start_ray(self, address: str) -> None:
        import ray  # ray: only with a Ray address

        self._ray = ray
        if not ray.is_initialized():
            probe_ray_address(address, self.label)
            runtime_env = {"env_vars": {"MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), **WORKER_ENV}}
            where = {"num_cpus": LOCAL_RAY_CPUS, "include_dashboard": False} if address == LOCAL_RAY else \
                {"address": address}
            try:
                ray.init(**where, runtime_env=runtime_env, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as error:
                raise L2SError(f"{self.label}: cannot connect to Ray at {address!r} ({error})") from None
            self._ray_started = True
        self._remote = ray.remote(num_cpus=1)(self.function)
        self.shared = {key: ray.put(value) for key, value in self.shared.items()}

    @property
    def slots(self) -> int:
        """How many tasks run at once."""
        if self._ray is not None:
            return max(1, int(self._ray.cluster_resources().get("CPU", 1)))
        return self.workers

    def busy(self) -> int:
        """Tasks submitted and not yet returned."""
        return len(self.pending) + len(self._inline)

    def submit(self, *args, **kwargs) -> None:
        kwargs.update(self.shared)
        if self._ray is not None:
            self.pending[self._remote.remote(*args, **kwargs)] = self._submitted
        elif self._pool is not None:
            self.pending[self._pool.submit(self.function, *args, **kwargs)] = self._submitted
        else:
            self._inline.append((args, kwargs))
        self._submitted += 1

    def next_result(self):
        if self._ray is not None:
            done, _ = self._ray.wait(list(self.pending), num_returns=1)
            handle = min(done, key=self.pending.get)
            del self.pending[handle]
            return self._ray.get(handle)
        if self._pool is None:
            args, kwargs = self._inline.pop(0)
            return self.function(*args, **kwargs)

        done, _ = wait(list(self.pending), return_when=FIRST_COMPLETED)
        future = min(done, key=self.pending.get)
        del self.pending[future]
        try:
            return future.result()
        except BrokenProcessPool:
            raise L2SError(f"{self.label}: a worker process died; run again to resume") from None

    def results(self, tasks: Iterable[tuple]) -> Iterator:
        """Submit every task's arguments, then yield the results as they finish."""
        for args in tasks:
            self.submit(*args)
        while self.busy():
            yield self.next_result()

    def close(self) -> None:
        if self._pool is not None:
            stop_pool(self._pool, finished=not self.pending)
        if self._ray is not None:
            for handle in self.pending:
                self._ray.cancel(handle, force=True)
            if self._ray_started:
                self._ray.shutdown()
        self.pending.clear()
        self._inline.clear()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
