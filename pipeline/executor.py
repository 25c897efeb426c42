"""Where the per-drive tasks of `generate` and `features` run.

Three places, one contract (each task writes its own files atomically and returns a small
value; the caller writes the manifest once every task is done):

- in this process (``--workers 1``, the default);
- a local process pool (``--workers N``);
- a Dask distributed cluster: ``--executor dask`` starts a LocalCluster of N one-thread
  workers on this machine; ``--scheduler tcp://host:8786`` uses a running cluster. Its
  workers must have roadvib installed and see the dataset folder at the same path.

The first failing task cancels the ones not yet started and its error is raised here; a
worker that dies (out of memory, a native crash) or a lost scheduler is an ExecutorError.
Setup (one render thread, the dataset path check) reaches the workers present when the
run starts; workers that join later get neither.

Killing the parent of ``--workers N`` also stops its workers, so no orphan keeps writing
into the dataset: a pool worker asks Linux for SIGKILL when its parent dies
(``PR_SET_PDEATHSIG``) and a watchdog thread exits it within ``WATCH_S`` once its parent pid
changes (that also covers a parent that died before the worker started, and non-Linux
systems). LocalCluster workers exit on their own when the process holding their nanny
dies (distributed's parent-alive pipe), and get the same watchdog; workers of a
``--scheduler`` cluster belong to that cluster and are left alone.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import dataclasses
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from multiprocessing import get_context
from pathlib import Path

from pipeline.config import ConfigError, check_int

KINDS = ("local", "dask")
WORKER_WAIT_S = 60.0
WATCH_S = 0.5  # how often a worker checks that its parent is alive (s)
PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>
RESUME = "rerun the same command to resume: finished drives are kept"
WORKER_DIED = ("a worker process died while running a task (out of memory, or a crash in a native "
               f"library); {RESUME}")


class ExecutorError(RuntimeError):
    """The workers could not be started, reached or kept alive."""


@dataclasses.dataclass(frozen=True)
class Executor:
    kind: str = "local"  # "local" (process pool) or "dask"
    workers: int = 1  # local processes, or LocalCluster workers
    scheduler: str | None = None  # address of a running Dask scheduler


IN_PROCESS = Executor()  # the default: tasks run one after another in this process


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=1,
                   help="worker processes here, local pool or LocalCluster (default 1)")
    p.add_argument("--executor", default="local", choices=KINDS,
                   help="local process pool (default) or dask (a LocalCluster of --workers)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (implies --executor dask)")


def from_args(args: argparse.Namespace) -> Executor:
    workers = check_int("--workers", args.workers, 1, 256)
    kind = "dask" if args.scheduler else args.executor  # argparse keeps --executor to KINDS
    return Executor(kind=kind, workers=workers, scheduler=args.scheduler or None)


def run_tasks(fn: Callable, arg_tuples: Sequence[tuple], executor: Executor, root: Path,
              on_done: Callable[[object], None] = lambda _: None) -> list:
    """Run ``fn(*args)`` for every tuple; ``on_done`` sees each result as it arrives.
    ``root`` is the dataset folder, which Dask workers must be able to see."""
    results = []
    with contextlib.closing(_results(fn, list(arg_tuples), executor, Path(root))) as done:
        for r in done:  # closing: the pool or cluster is shut down even if on_done raises
            on_done(r)
            results.append(r)
    return results


def _results(fn: Callable, arg_tuples: list[tuple], ex: Executor, root: Path) -> Iterator:
    if not arg_tuples:
        return
    if ex.kind == "dask":
        yield from _dask_results(fn, arg_tuples, ex, root)
    elif ex.workers <= 1:
        for a in arg_tuples:
            yield fn(*a)
    else:
        pool = local_pool(ex.workers)
        try:
            for f in as_completed([pool.submit(fn, *a) for a in arg_tuples]):
                try:
                    yield f.result()
                except BrokenProcessPool:
                    raise ExecutorError(WORKER_DIED) from None
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def local_pool(workers: int) -> ProcessPoolExecutor:
    """``workers`` spawned processes that render with one thread each and die with this one.
    Call it from a thread that outlives the pool: Linux sends the death signal when the
    thread that started a worker exits."""
    return ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_init_worker,
                               initargs=(os.getpid(),))


def _init_worker(parent_pid: int) -> None:
    _one_render_thread()
    _die_with_parent(parent_pid, pdeathsig=True)


def _one_render_thread() -> None:
    """Workers share the cores: one Mesa llvmpipe thread each instead of one per core."""
    os.environ.setdefault("LP_NUM_THREADS", "1")


def _die_with_parent(parent_pid: int, pdeathsig: bool = False) -> None:
    """Exit this worker as soon as ``parent_pid`` is no longer its parent.

    ``pdeathsig``: also have Linux SIGKILL it the moment the parent dies. Not for Dask
    workers, whose starting thread in the parent may end while they run."""
    if pdeathsig and sys.platform.startswith("linux"):
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    if os.getppid() != parent_pid:  # it died before the signal was armed
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent_pid,), name="roadvib-parent-watch", daemon=True).start()


def _watch_if_child(parent_pid: int) -> None:
    """A Dask worker's watchdog, if ``parent_pid`` started it (never exits it at once)."""
    if os.getppid() == parent_pid:
        _die_with_parent(parent_pid)


def _watch_parent(parent_pid: int) -> None:
    while os.getppid() == parent_pid:
        time.sleep(WATCH_S)
    os._exit(1)


def _dask_results(fn: Callable, arg_tuples: list[tuple], ex: Executor, root: Path) -> Iterator:
    from distributed import Client, LocalCluster
    from distributed import as_completed as dask_completed
    from distributed.comm.core import CommClosedError
    from distributed.scheduler import KilledWorker

    cluster = client = None
    try:
        if ex.scheduler:
            try:
                client = Client(ex.scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise ConfigError(f"--scheduler: cannot reach a Dask scheduler at {ex.scheduler} ({exc})") from None
        else:
            try:
                cluster = LocalCluster(n_workers=ex.workers, threads_per_worker=1, processes=True,
                                       dashboard_address=":0", silence_logs=logging.ERROR)
                client = Client(cluster)
            except (OSError, TimeoutError, RuntimeError) as exc:
                raise ExecutorError(f"--executor dask: the LocalCluster did not start ({exc})") from None
        _check_workers(client, root, ex)
        client.run(_one_render_thread)
        if cluster is not None:  # our own LocalCluster: its workers are our children
            client.run(_watch_if_child, os.getpid())
        futures = [client.submit(fn, *a, pure=False) for a in arg_tuples]
        try:
            for f in dask_completed(futures):
                try:
                    yield f.result()
                except KilledWorker:
                    raise ExecutorError(WORKER_DIED) from None
                except CommClosedError as exc:
                    raise ExecutorError(f"lost the Dask scheduler ({exc}); {RESUME}") from None
        finally:
            client.cancel(futures)
    finally:
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def _check_workers(client, root: Path, ex: Executor) -> None:
    where = ex.scheduler or "the LocalCluster"
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except TimeoutError:
        raise ExecutorError(f"no Dask worker joined {where} within {WORKER_WAIT_S:g} s") from None
    path = os.path.abspath(root)
    seen = client.run(os.path.isdir, path)
    blind = sorted(w for w, ok in seen.items() if not ok)
    if blind:
        raise ConfigError(f"Dask workers {', '.join(blind)} cannot see {path}; the dataset folder "
                          "must be on a filesystem that every worker mounts at the same path")
