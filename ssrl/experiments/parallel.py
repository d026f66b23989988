"""One Follower per process: the worker pool, stop requests and the watch on the parent.

`run_members` runs a job (one Follower's whole run, `runs.run_member` underneath) for each
Follower, in this process or in a pool of spawned worker processes. SIGINT/SIGTERM only request
a stop (`StopRequest`): every Follower finishes its current trial, checkpoints there, and the
run raises `runs.RunInterrupted`. Workers ignore the Ctrl-C that a terminal sends the whole
process group (the parent tells them through an event), and a worker whose parent was killed
outright notices, stops at its next trial boundary and exits.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from pathlib import Path

from ssrl.experiments.runs import RunInterrupted, signal_name

# job(config_dict, name, run_dir, report, stop): one Follower's run; module-level (picklable).
Job = Callable[..., None]
Report = Callable[[str, int, int, float], None]


class WorkerDied(RuntimeError):
    """A pool worker process was killed (out of memory, a signal); the checkpoints are intact."""


class StopRequest:
    """SIGINT/SIGTERM handlers that ask for a stop at the next trial boundary.

    The handler only records the signal (printing from a handler could re-enter a stream
    that the interrupted code was writing); the first poll that sees it announces it. The
    previous handler is put back at once, so a second Ctrl-C interrupts immediately (files
    stay intact: every write is atomic). A signal whose handler is SIG_IGN is left ignored: the
    process running us chose so.
    """

    def __init__(self, announce: bool, unit: str = "trial") -> None:
        self.signum: int | None = None
        self._announced = not announce
        self._previous: dict[int, object] = {}
        self.unit = unit

    def _handle(self, signum, frame) -> None:
        self.signum = signum
        self._restore(signum)

    def _restore(self, signum: int) -> None:
        previous = self._previous.pop(signum, None)
        if previous is not None:
            signal.signal(signum, previous)

    def __call__(self) -> int | None:
        if self.signum is not None and not self._announced:
            self._announced = True
            print(
                f"\nssrl: {signal_name(self.signum)}: stopping after the current {self.unit} "
                f"and saving checkpoints (Ctrl-C again stops at once, losing only the "
                f"{self.unit}s since the last checkpoint)",
                file=sys.stderr,
                flush=True,
            )
        return self.signum

    @contextmanager
    def installed(self) -> Iterator[StopRequest]:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                current = signal.getsignal(signum)
                if current is signal.SIG_IGN:
                    continue
                self._previous[signum] = signal.SIG_DFL if current is None else current
                signal.signal(signum, self._handle)
        try:
            yield self
        finally:
            for signum in list(self._previous):
                self._restore(signum)


class _WorkerState:
    """What a pool worker shares with its parent: set once by `_init_worker`."""

    queue = None
    stop_event = None
    parent_pid: int | None = None
    terminated = 0
    busy = False  # inside a job: files may be being written
    lock = threading.Lock()  # guards `busy` against the watchdog's exit


def _init_worker(queue, stop_event, parent_pid: int) -> None:
    # Ctrl-C in a terminal reaches the whole process group; the parent decides when workers
    # stop (through stop_event), so a worker never dies mid-trial of it. SIGTERM sent to a
    # worker alone stops it the same way, at its next trial boundary.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WorkerState.queue, _WorkerState.stop_event = queue, stop_event
    _WorkerState.parent_pid = parent_pid

    def on_term(signum, frame) -> None:
        if not _WorkerState.busy:  # idle between tasks: nothing is being written
            os._exit(128 + signum)
        _WorkerState.terminated = signum

    signal.signal(signal.SIGTERM, on_term)
    if os.name == "posix":
        threading.Thread(target=_watch_parent, name="ssrl-watch-parent", daemon=True).start()


def _watch_parent() -> None:
    # A worker whose parent was SIGKILLed would otherwise wait forever for its next task (the
    # pool's queues never see end-of-file while sibling workers hold them open). It finishes
    # the Follower it is training up to the next trial boundary (see _worker_stop), then exits.
    w = _WorkerState
    while True:
        time.sleep(0.5)
        if os.getppid() != w.parent_pid:
            w.terminated = w.terminated or signal.SIGTERM
            with w.lock:
                if not w.busy:
                    os._exit(1)


def _worker_stop() -> int | None:
    w = _WorkerState
    if w.terminated:
        return w.terminated
    if w.stop_event is not None and w.stop_event.is_set():
        return signal.SIGINT
    # The parent was killed (SIGKILL leaves no time to tell us): stop, so that a run restarted
    # in its place does not wait long for this Follower's lock.
    if w.parent_pid is not None and os.getppid() != w.parent_pid:
        return signal.SIGTERM
    return None


def _worker(args) -> tuple[str, int, int, int | None]:
    """Runs one Follower's job in a pool worker: (name, trials saved, trials planned, signal)."""
    job, config_dict, name, run_dir, total = args
    queue = _WorkerState.queue

    def report(name, done, total, rate):
        if queue is not None and (done % 10 == 0 or done == total):
            queue.put((name, done, total, rate))

    with _WorkerState.lock:
        _WorkerState.busy = True
    try:
        job(config_dict, name, run_dir, report, _worker_stop)
    except RunInterrupted as e:
        done, total = e.saved[name]
        return name, done, total, e.signum
    finally:
        with _WorkerState.lock:
            _WorkerState.busy = False
    return name, total, total, None


Interrupted = Callable[[int, dict[str, tuple[int, int]]], RunInterrupted]


def run_members(
    job: Job,
    config_dict: dict,
    names: Sequence[str],
    run_dir: Path,
    total: int,
    workers: int,
    progress: Report | None,
    stop: StopRequest,
    interrupted: Interrupted,
) -> None:
    """Runs `job` for every Follower, `workers` at a time; `interrupted(signum, saved)` builds
    the RunInterrupted raised when a stop request stopped the run before it finished."""
    if workers == 1:
        _run_sequential(job, config_dict, names, run_dir, total, progress, stop, interrupted)
    else:
        _run_parallel(job, config_dict, names, run_dir, total, progress, stop, interrupted, workers)


def _run_sequential(job, config_dict, names, run_dir, total, progress, stop, interrupted) -> None:
    saved: dict[str, tuple[int, int]] = {}
    for name in names:
        if stop():
            raise interrupted(stop.signum, saved)
        try:
            job(config_dict, name, str(run_dir), progress, stop)
        except RunInterrupted as e:
            saved.update(e.saved)
            raise interrupted(e.signum, saved) from None
        saved[name] = (total, total)


def _run_parallel(
    job, config_dict, names, run_dir, total, progress, stop, interrupted, workers
) -> None:
    import multiprocessing as mp
    import queue as queue_module

    ctx = mp.get_context("spawn")  # a fresh interpreter: no inherited MuJoCo/GL state
    # Plain multiprocessing objects handed over at worker start: a Manager would be one more
    # process, and one that dies on the Ctrl-C meant for us.
    messages = ctx.Queue()
    stop_event = ctx.Event()

    def drain() -> None:
        while True:
            try:
                msg = messages.get_nowait()
            except queue_module.Empty:
                return
            if progress:
                progress(*msg)

    saved: dict[str, tuple[int, int]] = {}
    failure: BaseException | None = None
    signum: int | None = None
    with ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_init_worker,
        initargs=(messages, stop_event, os.getpid()),
    ) as pool:
        args = [(job, config_dict, n, str(run_dir), total) for n in names]
        futures = {pool.submit(_worker, a): a[2] for a in args}
        pending = set(futures)
        while pending:
            drain()
            if (stop() or failure is not None) and not stop_event.is_set():
                # Running workers stop at their next trial boundary; the rest never start.
                stop_event.set()
                for f in pending:
                    f.cancel()
            done, pending = wait(pending, timeout=0.2, return_when=FIRST_COMPLETED)
            for f in done:
                if f.cancelled():
                    continue
                e = f.exception()
                if e is not None:
                    failure = failure or e
                    continue
                name, n_saved, n_total, sig = f.result()
                saved[name] = (n_saved, n_total)
                signum = signum or sig
        drain()
    messages.close()
    if failure is not None:
        if isinstance(failure, BrokenProcessPool):
            raise WorkerDied(
                f"a worker process died unexpectedly ({failure}); the checkpoints in {run_dir} "
                "are intact: run the same command again to resume"
            ) from None
        raise failure
    # A stop that came after every Follower had finished stops nothing: go on to the summary.
    finished = all(saved.get(n, (0, 1))[0] == total for n in names)
    if (stop() or signum) and not finished:
        raise interrupted(stop() or signum, saved)
