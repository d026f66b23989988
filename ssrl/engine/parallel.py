"""One Follower per process: the worker pool, stop requests and the watch on the parent.

`run_members` runs a job (one Follower's whole run, `runs.run_member` underneath) for each
Follower, in this process or in a pool of spawned worker processes. SIGINT/SIGTERM only request
a stop (`StopRequest`): every Follower finishes its current trial, checkpoints there, and the
run raises `runs.RunInterrupted`. Workers ignore the Ctrl-C that a terminal sends the whole
process group (the parent tells them through an event), and a worker whose parent was killed
outright notices, stops at its next trial boundary and exits.

`LocalBackend` is the sweeps' pool: one task per spawned process, where a worker that dies
fails only its own task; `RayBackend` runs the same tasks on a Ray cluster.
`sigterm_interrupts` makes SIGTERM stop a sweep's driver as Ctrl-C does.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ssrl.engine.runs import RunInterrupted, signal_name

STOP_WAIT = 60.0  # s an interrupted sweep task gets to finish its trial and save its checkpoint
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


# -- a pool that outlives its workers' deaths (sweeps) -----------------------------------------

Event = tuple[int, bool, Any]  # (seed, ok, result or error text)
_READY = "ready"  # a pool process's first message: it got past its start-up
_START_HINT = (
    "worker process died while starting (exit code {code}); a script that runs a sweep must "
    "do so under `if __name__ == '__main__':`, since each worker re-imports it (spawn)"
)


def _pool_worker(conn, fn) -> None:
    """A local pool process: runs `fn(*args)` for each task from its pipe until told to stop."""
    # Ctrl-C reaches the whole process group; the driver decides and stops a busy worker with
    # SIGTERM (the experiment then checkpoints at its next trial boundary), an idle one by
    # closing its task pipe.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    conn.send(_READY)
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        seed, args = task
        try:
            result = fn(*args)
        except BaseException:  # noqa: B036 - reported to the driver, which decides
            conn.send((seed, False, traceback.format_exc()))
        else:
            conn.send((seed, True, result))


class LocalBackend:
    """A pool of spawned processes, one task (a sweep's seed) each at a time.

    Our own small pool rather than ProcessPoolExecutor: there, one worker that dies (a
    segfault, the OOM killer) breaks the whole pool and fails every seed in flight; here only
    its own seed fails, and the process is replaced.
    """

    name = "local"

    def __init__(self, workers: int, fn: Callable[..., Any]) -> None:
        import multiprocessing as mp

        self.workers = workers
        self.fn = fn  # module-level: a spawned process finds it again by name
        self._ctx = mp.get_context("spawn")  # a fresh interpreter: no inherited MuJoCo/GL state
        self._slots: list[_Slot] = []

    def capacity(self) -> int:
        return self.workers - sum(s.seed is not None for s in self._slots)

    def submit(self, seed: int, args: tuple) -> None:
        for slot in [s for s in self._slots if s.seed is None]:
            if slot.process.is_alive():
                try:
                    slot.conn.send((seed, args))
                except OSError:
                    pass
                else:
                    slot.seed = seed
                    return
            self._drop(slot)
        slot = self._start()
        slot.conn.send((seed, args))
        slot.seed = seed

    def _start(self) -> _Slot:
        parent, child = self._ctx.Pipe()
        process = self._ctx.Process(target=_pool_worker, args=(child, self.fn), daemon=True)
        process.start()
        child.close()  # the child's end lives in the child: EOF here once it is gone
        slot = _Slot(process, parent)
        self._slots.append(slot)
        return slot

    def _drop(self, slot: _Slot) -> None:
        slot.process.join(timeout=5)
        slot.conn.close()
        self._slots.remove(slot)

    def wait(self, timeout: float) -> list[Event]:
        from multiprocessing.connection import wait

        busy = [s for s in self._slots if s.seed is not None]
        if not busy:
            time.sleep(timeout)
            return []
        ready = set(wait([s.conn for s in busy] + [s.process.sentinel for s in busy], timeout))
        events: list[Event] = []
        for slot in busy:
            if slot.conn not in ready and slot.process.sentinel not in ready:
                continue
            message = None
            try:
                while slot.conn.poll():
                    message = slot.conn.recv()
                    if message != _READY:
                        break
                    slot.ready, message = True, None
            except (EOFError, OSError):
                pass
            if message is None and slot.process.is_alive():
                continue  # only the start-up message
            seed, slot.seed = slot.seed, None
            if message is None:
                slot.process.join(timeout=5)
                code = slot.process.exitcode
                text = f"worker process died (exit code {code})"
                message = (seed, False, text if slot.ready else _START_HINT.format(code=code))
            events.append(message)
            if not slot.process.is_alive():
                self._drop(slot)
        return events

    def close(self, interrupted: bool = False) -> None:
        for slot in self._slots:
            if interrupted and slot.seed is not None and slot.process.is_alive():
                os.kill(slot.process.pid, signal.SIGTERM)  # our child: stop at a trial boundary
            try:
                slot.conn.send(None)
            except OSError:
                pass
        for slot in self._slots:
            slot.process.join(timeout=STOP_WAIT)
            if slot.process.is_alive():  # stuck: ours to end; every file it wrote is whole
                slot.process.kill()
                slot.process.join()
            slot.conn.close()
        self._slots.clear()


@dataclass
class _Slot:
    process: Any
    conn: Any
    seed: int | None = None  # the seed it runs now
    ready: bool = False  # it got past its start-up


class RayBackend:
    """Tasks (a sweep's seeds) as Ray tasks of one CPU each, each running `fn`; Ray is imported
    only here (an optional extra), and its absence is an ImportError.

    Every node needs `ssrl` (and any user's follower module) installed. Each seed's run folder
    is written where its task runs: point `out` at a shared file system to resume on a cluster.
    The results themselves come back through Ray.
    """

    name = "ray"

    def __init__(self, fn: Callable[..., Any], address: str | None, workers: int | None) -> None:
        import ray

        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            kwargs: dict[str, Any] = {"address": address, "log_to_driver": False}
            if address is None:  # a local Ray of our own: as many CPUs as workers asked for
                kwargs.update(num_cpus=workers, include_dashboard=False)
            ray.init(**kwargs)
        self.workers = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        # Retries are the sweep's own (once, for every backend alike), so Ray's are off.
        self._remote = ray.remote(num_cpus=1, max_retries=0)(fn)
        self._refs: dict = {}

    def capacity(self) -> int:
        return self.workers - len(self._refs)

    def submit(self, seed: int, args: tuple) -> None:
        self._refs[self._remote.remote(*args)] = seed

    def wait(self, timeout: float) -> list[Event]:
        if not self._refs:
            time.sleep(timeout)
            return []
        ready, _ = self._ray.wait(list(self._refs), num_returns=len(self._refs), timeout=timeout)
        events: list[Event] = []
        for ref in ready:
            seed = self._refs.pop(ref)
            try:
                events.append((seed, True, self._ray.get(ref)))
            except Exception as e:  # RayTaskError (the seed's own), WorkerCrashedError, ...
                events.append((seed, False, str(e)))
        return events

    def close(self, interrupted: bool = False) -> None:
        for ref in self._refs:
            # Not forced: a KeyboardInterrupt inside the task, whose files are all whole.
            self._ray.cancel(ref, force=False)
        self._refs.clear()
        if self._owns:
            self._ray.shutdown()


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class _TermAsInterrupt(KeyboardInterrupt):
    def __init__(self, signum: int) -> None:
        super().__init__()
        self.signum = signum


@contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """In the driver, SIGTERM stops the sweep as Ctrl-C does (the workers get to checkpoint)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise _TermAsInterrupt(signum)

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
