"""Executors run EpisodeJobs; ``run_jobs`` yields their outcomes in job order.

Three executors behind one small interface (``submit`` a job under a key while ``capacity``
allows, ``wait`` for at least one outcome):

- ``LocalExecutor``: in this process, one job at a time.
- ``ProcessExecutor``: a pool of worker processes (spawn start method), each with its own
  pipe, so a worker that dies or overruns its time is killed and replaced alone and its job
  reported, while the others keep going.
- ``RayExecutor``: one Ray actor per worker, on a local Ray started for the run or on an
  existing cluster (``address``).

Every worker is an ``EpisodeWorker``, so the same job gives the same episode on each.
``threads`` is torch's intra-op thread count per worker (``DEFAULT_THREADS``).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import time
from collections import deque
from contextlib import contextmanager
from dataclasses import replace
from multiprocessing.connection import wait as wait_connections
from typing import Iterable, Iterator, Protocol

from map_sim.runs.jobs import EpisodeJob, EpisodeOutcome
from map_sim.runs.worker import EpisodeWorker

EXECUTORS = ("local", "process", "ray")


def cpu_count() -> int:
    """Cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not on Linux
        return os.cpu_count() or 1


# One torch thread per worker, whatever the executor. Measured here (2 cores): a MAP episode
# spends ~5 % of its time in the planner, so a second thread changes nothing measurable
# (8 episodes: 32-37 s either way), while a different thread count changes the planner's
# floating-point sums in the last bits, which a closed loop amplifies into other episodes.
# With one thread everywhere, local, process and Ray runs give bit-identical episodes, and
# workers × threads stays within the cores as long as workers do.
DEFAULT_THREADS = 1


def default_workers(jobs: int) -> int:
    """One worker per core, but never more workers than jobs."""
    return max(1, min(cpu_count(), jobs))


class Executor(Protocol):
    capacity: int
    description: dict  # {"kind", "workers", "threads"}: recorded beside results

    def submit(self, key: int, job: EpisodeJob) -> None: ...

    def wait(self) -> list[tuple[int, EpisodeOutcome]]: ...

    def close(self) -> None: ...


class EpisodeTimeout(Exception):
    """Raised inside a local episode that overran its time (SIGALRM)."""


class LocalExecutor:
    """Runs each job in this process when ``wait`` is called. A timeout interrupts the episode
    with SIGALRM (main thread only; elsewhere episodes run untimed)."""

    capacity = 1

    def __init__(self, timeout_s: float | None = None, threads: int | None = None) -> None:
        threads = threads if threads is not None else DEFAULT_THREADS
        self.worker = EpisodeWorker("local", threads)
        self.timeout_s = timeout_s
        self.description = {"kind": "local", "workers": 1, "threads": threads}
        self._queue: deque[tuple[int, EpisodeJob]] = deque()

    def submit(self, key: int, job: EpisodeJob) -> None:
        self._queue.append((key, job))

    def wait(self) -> list[tuple[int, EpisodeOutcome]]:
        key, job = self._queue.popleft()
        if not self.timeout_s or not _in_main_thread():
            return [(key, self.worker.run(job))]

        def overrun(signum, frame):
            raise EpisodeTimeout(f"exceeded --episode-timeout {self.timeout_s:g} s")

        previous = signal.signal(signal.SIGALRM, overrun)
        signal.setitimer(signal.ITIMER_REAL, self.timeout_s)
        try:
            outcome = self.worker.run(job)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
        if outcome.failure and outcome.failure.startswith("EpisodeTimeout"):
            outcome = replace(outcome, failure=f"timeout: exceeded --episode-timeout {self.timeout_s:g} s")
        return [(key, outcome)]

    def close(self) -> None:
        self.worker.close()


def _in_main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _process_worker(conn, name: str, threads: int) -> None:
    """A pool process: receive (key, job), send (key, outcome), until told to stop (None)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    worker = EpisodeWorker(name, threads)
    try:
        while True:
            message = conn.recv()
            if message is None:
                break
            key, job = message
            conn.send((key, worker.run(job)))
    except (EOFError, KeyboardInterrupt, BrokenPipeError):
        pass
    finally:
        worker.close()


THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextmanager
def thread_limits(threads: int):
    """The environment a spawned worker starts with: its BLAS / OpenMP pools sized to
    ``threads`` before numpy or torch is imported there. (Measured: without it two workers
    scaled 1.5×, each process's OpenBLAS spinning threads on the other's core.)"""
    saved = {k: os.environ.get(k) for k in THREAD_VARIABLES}
    os.environ.update({k: str(threads) for k in THREAD_VARIABLES})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class _Slot:
    """One pool process and the job it is running (key, job, start time) if any."""

    def __init__(self, ctx, index: int, threads: int) -> None:
        self.name = f"process-{index}"
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_process_worker, args=(child, self.name, threads), daemon=True)
        with thread_limits(threads):
            self.process.start()
        child.close()
        self.job: tuple[int, EpisodeJob, float] | None = None

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
        self.process.join(5)
        self.conn.close()


class ProcessExecutor:
    """A pool of ``workers`` spawned processes; see the module docstring."""

    def __init__(self, workers: int, timeout_s: float | None = None, threads: int | None = None) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.capacity = workers
        self.timeout_s = timeout_s
        self.threads = threads if threads is not None else DEFAULT_THREADS
        self.description = {"kind": "process", "workers": workers, "threads": self.threads}
        self._ctx = mp.get_context("spawn")
        self._started = 0
        self._slots = [self._new_slot() for _ in range(workers)]

    def _new_slot(self) -> _Slot:
        self._started += 1
        return _Slot(self._ctx, self._started - 1, self.threads)

    def submit(self, key: int, job: EpisodeJob) -> None:
        slot = next(s for s in self._slots if s.job is None)
        if not slot.process.is_alive():  # died while idle: nothing of it to report, replace it
            self._replace(slot)
            slot = next(s for s in self._slots if s.job is None)
        slot.conn.send((key, job))
        slot.job = (key, job, time.monotonic())

    def wait(self) -> list[tuple[int, EpisodeOutcome]]:
        busy = [s for s in self._slots if s.job is not None]
        if not busy:
            raise RuntimeError("wait() with no job submitted")
        done: list[tuple[int, EpisodeOutcome]] = []
        while not done:
            timeout = None
            if self.timeout_s:
                timeout = max(0.0, min(s.job[2] + self.timeout_s for s in busy) - time.monotonic())
            ready = wait_connections([s.conn for s in busy] + [s.process.sentinel for s in busy], timeout)
            for slot in busy:
                key, job, started = slot.job
                if slot.conn in ready:
                    try:
                        got_key, outcome = slot.conn.recv()
                    except (EOFError, OSError):
                        pass  # the process died while sending: reported below as a dead worker
                    else:
                        slot.job = None
                        done.append((got_key, outcome))
                        continue
                if not slot.process.is_alive() or slot.process.sentinel in ready:
                    slot.process.join(1)
                    reason = f"worker died (exit code {slot.process.exitcode})"
                elif self.timeout_s and time.monotonic() - started >= self.timeout_s:
                    reason = f"timeout: exceeded --episode-timeout {self.timeout_s:g} s"
                else:
                    continue
                done.append((key, EpisodeOutcome(job, failure=reason, worker=slot.name,
                                                 wall_s=time.monotonic() - started)))
                self._replace(slot)
            busy = [s for s in self._slots if s.job is not None]
        return done

    def _replace(self, slot: _Slot) -> None:
        slot.kill()
        self._slots[self._slots.index(slot)] = self._new_slot()

    def close(self) -> None:
        for slot in self._slots:
            if slot.job is None and slot.process.is_alive():
                try:
                    slot.conn.send(None)
                except (BrokenPipeError, OSError):
                    pass
        deadline = time.monotonic() + 10
        for slot in self._slots:
            if slot.job is None:
                slot.process.join(max(0.0, deadline - time.monotonic()))
            slot.kill()


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """ConnectionError unless something accepts a TCP connection at ``address`` (``host:port``
    or ``ray://host:port``; ``auto`` is left to Ray): ``ray.init`` would otherwise wait minutes
    on a cluster that is not there before it gives up."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"expected HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as exc:
        raise ConnectionError(f"nothing answers at {host}:{port} within {timeout_s:g} s ({exc})") from None


class RayExecutor:
    """One Ray actor per worker. Without ``address`` a local Ray is started for the run (and
    shut down at ``close``); with one, the run connects to that cluster, whose nodes must have
    map-sim installed."""

    def __init__(self, workers: int, timeout_s: float | None = None, threads: int | None = None,
                 address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise ValueError("the ray executor needs Ray: pip install 'map-sim[ray]'") from None
        self.ray = ray
        self.capacity = workers
        self.timeout_s = timeout_s
        self.threads = threads if threads is not None else DEFAULT_THREADS
        self.description = {"kind": "ray", "workers": workers, "threads": self.threads, "address": address}
        self._owns_ray = not ray.is_initialized()
        if self._owns_ray:
            if address:
                check_ray_address(address)
            options = {"address": address} if address else {"num_cpus": max(workers, cpu_count())}
            ray.init(include_dashboard=False, log_to_driver=False, configure_logging=False, **options)
        # Ray sizes OpenMP to the actor's CPUs but not OpenBLAS; the same limits as the pool's.
        env = {"env_vars": {k: str(self.threads) for k in THREAD_VARIABLES}}
        self._actor_class = ray.remote(num_cpus=1, max_restarts=0, runtime_env=env)(_RayWorker)
        self._started = 0
        self._actors = [self._new_actor() for _ in range(workers)]
        self._running: dict = {}  # object ref -> (actor index, key, job, start time)

    def _new_actor(self):
        self._started += 1
        return self._actor_class.remote(f"ray-{self._started - 1}", self.threads)

    def submit(self, key: int, job: EpisodeJob) -> None:
        busy = {index for index, *_ in self._running.values()}
        index = next(i for i in range(len(self._actors)) if i not in busy)
        ref = self._actors[index].run.remote(job)
        self._running[ref] = (index, key, job, time.monotonic())

    def wait(self) -> list[tuple[int, EpisodeOutcome]]:
        ray = self.ray
        if not self._running:
            raise RuntimeError("wait() with no job submitted")
        done: list[tuple[int, EpisodeOutcome]] = []
        while not done:
            timeout = None
            if self.timeout_s:
                timeout = max(0.0, min(v[3] + self.timeout_s for v in self._running.values()) - time.monotonic())
            ready, _ = ray.wait(list(self._running), num_returns=1, timeout=timeout)
            for ref in ready:
                index, key, job, started = self._running.pop(ref)
                try:
                    done.append((key, ray.get(ref)))
                except ray.exceptions.RayError as exc:
                    reason = f"worker died ({type(exc).__name__})"
                    done.append((key, EpisodeOutcome(job, failure=reason, worker=f"ray-{index}",
                                                     wall_s=time.monotonic() - started)))
                    self._actors[index] = self._new_actor()
            if self.timeout_s:
                for ref, (index, key, job, started) in list(self._running.items()):
                    if time.monotonic() - started >= self.timeout_s:
                        del self._running[ref]
                        ray.kill(self._actors[index], no_restart=True)
                        self._actors[index] = self._new_actor()
                        reason = f"timeout: exceeded --episode-timeout {self.timeout_s:g} s"
                        done.append((key, EpisodeOutcome(job, failure=reason, worker=f"ray-{index}",
                                                         wall_s=time.monotonic() - started)))
        return done

    def close(self) -> None:
        for actor in self._actors:
            self.ray.kill(actor, no_restart=True)
        self._actors = []
        if self._owns_ray:
            self.ray.shutdown()


class _RayWorker:
    """The Ray actor: an EpisodeWorker in its own process."""

    def __init__(self, name: str, threads: int) -> None:
        self.worker = EpisodeWorker(name, threads)

    def run(self, job: EpisodeJob) -> EpisodeOutcome:
        return self.worker.run(job)


def make_executor(kind: str, workers: int = 1, timeout_s: float | None = None, threads: int | None = None,
                  ray_address: str | None = None) -> Executor:
    """``kind`` local | process | ray (ValueError naming the valid ones otherwise)."""
    if kind == "local":
        if workers != 1:
            raise ValueError(f"the local executor runs one worker, got --workers {workers}")
        return LocalExecutor(timeout_s, threads)
    if kind == "process":
        return ProcessExecutor(workers, timeout_s, threads)
    if kind == "ray":
        return RayExecutor(workers, timeout_s, threads, ray_address)
    raise ValueError(f"unknown executor {kind!r}; valid: {', '.join(EXECUTORS)}")


def run_jobs(jobs: Iterable[EpisodeJob], executor: Executor, retries: int = 0) -> Iterator[EpisodeOutcome]:
    """Run ``jobs`` on ``executor`` and yield one outcome per job, in job order, whatever order
    they finish in. A failed job (an exception, a timeout, a dead worker) is run again up to
    ``retries`` times; its last failure is yielded if none succeeds."""
    jobs = list(jobs)
    pending: deque[int] = deque(range(len(jobs)))
    attempts = [0] * len(jobs)
    finished: dict[int, EpisodeOutcome] = {}
    in_flight, next_out = 0, 0
    while next_out < len(jobs):
        while pending and in_flight < executor.capacity:
            key = pending.popleft()
            attempts[key] += 1
            executor.submit(key, jobs[key])
            in_flight += 1
        for key, outcome in executor.wait():
            in_flight -= 1
            if outcome.failure and attempts[key] <= retries:
                pending.appendleft(key)  # retried before any job not yet started
                continue
            finished[key] = replace(outcome, attempts=attempts[key])
        while next_out in finished:
            yield finished.pop(next_out)
            next_out += 1
