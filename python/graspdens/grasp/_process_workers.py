"""Parent side of the grasp-trial worker processes (protocol in :mod:`._worker`).

Each worker is ``python -c <bootstrap>`` importing :mod:`graspdens.grasp._worker` (never the
user's main module), fed by a writer thread and drained by a reader thread, so the scheduler
in the calling thread never blocks on a pipe: it waits on one event queue for results, errors
and deaths. A chunk is given to one worker at a time; if the worker dies (segfault, OOM kill,
``os._exit``) the chunk goes once more, in streaming mode, to a fresh worker; a second death
raises :class:`WorkerCrashError` naming the pose it was running. Workers killed or closed are
always reaped (``wait``), so none is left running or as a zombie.
"""

from __future__ import annotations

import collections
import os
import queue
import signal
import subprocess
import sys
import threading
import warnings
import weakref
from dataclasses import dataclass

from ._worker import MAGIC, SINGLE_THREAD_ENV, frame, read_frame

# Insert graspdens' own root into the worker's path only when a fresh interpreter would not
# see it: an installed graspdens is found as usual, a source tree put on sys.path at run time
# is found too, and a site-packages directory is never moved ahead of the standard library.
_BOOTSTRAP = ("import sys; r = sys.argv[1]; r in sys.path or sys.path.insert(0, r); "
              "from graspdens.grasp._worker import main; main()")
_GRASPDENS_ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
#: Seconds a closed worker gets to exit on its own before it is killed.
_EXIT_GRACE = 2.0
_POLL = 0.25   # s between checks for Ctrl-C while waiting (signals also interrupt the wait)


class WorkerCrashError(RuntimeError):
    """A trial chunk killed its worker process twice (or a worker could not start)."""

    __module__ = "graspdens.grasp.parallel"   # where it is documented and exported


class WorkerDiedWarning(RuntimeWarning):
    """A worker died and the chunk it held is being retried on a fresh one."""

    __module__ = "graspdens.grasp.parallel"


@dataclass
class Chunk:
    """Poses ``start .. stop-1`` of the call; ``attempt`` 0 first, 1 the retry after a death."""

    start: int
    stop: int
    attempt: int = 0
    first_death: str = ""
    first_start: int = -1      # the chunk's start at its first attempt


def describe_exit(returncode) -> str:
    if returncode is None:
        return "did not exit"
    if returncode < 0:
        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        hint = {"SIGKILL": " (out of memory, or killed from outside)",
                "SIGSEGV": " (segmentation fault)", "SIGABRT": " (abort)"}.get(name, "")
        return f"killed by {name}{hint}"
    return f"exit code {returncode}"


class _Worker:
    """One worker process with its writer and reader threads."""

    def __init__(self, argv, env, sim_frame: bytes, events: queue.SimpleQueue):
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env)
        self.pid = self.proc.pid
        self.ready = False
        self.retired = False
        self.chunk: Chunk | None = None
        self.next = 0                  # first pose of the current chunk without a result yet
        self._outbox: queue.SimpleQueue = queue.SimpleQueue()
        self._outbox.put(sim_frame)
        threading.Thread(target=self._write_loop, daemon=True,
                         name=f"graspdens-trial-writer-{self.pid}").start()
        threading.Thread(target=self._read_loop, args=(events,), daemon=True,
                         name=f"graspdens-trial-reader-{self.pid}").start()

    def send_chunk(self, chunk: Chunk, poses) -> None:
        self.chunk, self.next = chunk, chunk.start
        self._outbox.put(frame(("run", chunk.start, poses[chunk.start:chunk.stop].copy(),
                                chunk.attempt > 0)))

    def close(self) -> None:
        """Ask the worker to exit (end of file on its input): it stops even mid-chunk."""
        self._outbox.put(None)

    def _write_loop(self) -> None:
        stdin = self.proc.stdin
        try:
            while (data := self._outbox.get()) is not None:
                stdin.write(data)
                stdin.flush()
        except (OSError, ValueError):  # the worker died: its reader reports it
            pass
        finally:
            try:
                stdin.close()
            except OSError:
                pass

    def _read_loop(self, events) -> None:
        stdout = self.proc.stdout
        try:
            _skip_to_magic(stdout)
            while True:
                events.put((self, read_frame(stdout)))
        except Exception:              # EOF, or a stream we cannot trust any more
            pass
        finally:
            events.put((self, ("eof",)))

    def reap(self, grace: float = 0.0) -> int:
        """Wait for the process to end (killing it after ``grace`` s); return its exit code."""
        self.retired = True
        self.close()
        try:
            return self.proc.wait(timeout=grace) if grace > 0 else self._kill_wait()
        except subprocess.TimeoutExpired:
            return self._kill_wait()

    def _kill_wait(self) -> int:
        if self.proc.poll() is None:
            try:
                self.proc.kill()
            except OSError:
                pass
        return self.proc.wait()


def _skip_to_magic(stream) -> None:
    """Pass anything the worker printed to stdout before its protocol started on to stderr."""
    window = b""
    junk = bytearray()
    while True:
        byte = stream.read(1)
        if not byte:
            raise EOFError
        window = (window + byte)[-len(MAGIC):]
        junk += byte
        if window == MAGIC:
            del junk[-len(MAGIC):]
            break
    if junk:
        err = getattr(sys.stderr, "buffer", None)
        if err is not None:
            err.write(bytes(junk))
            err.flush()
        else:
            sys.stderr.write(junk.decode(errors="replace"))


def _stop(workers: list, grace: float) -> None:
    for w in workers:
        w.close()
    for w in workers:
        w.reap(grace)
    workers.clear()


def worker_command() -> tuple[list[str], dict]:
    if not sys.executable:
        raise RuntimeError("cannot start grasp-trial worker processes: sys.executable is empty "
                           "(embedded interpreter); use workers=1 or executor='ray'")
    env = dict(os.environ)
    for k, v in SINGLE_THREAD_ENV.items():
        env.setdefault(k, v)
    env.pop("PYTHONINSPECT", None)     # would leave the worker in an interactive prompt
    return [sys.executable, "-c", _BOOTSTRAP, _GRASPDENS_ROOT], env


class ProcessWorkers:
    """``size`` worker processes holding the simulator ``sim``, started now, reused by runs."""

    def __init__(self, sim, size: int):
        self.size = size
        self._argv, self._env = worker_command()
        self._sim_frame = _sim_frame(sim)
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._workers: list[_Worker] = []
        # Workers stop with the pool, or at interpreter exit if the pool was never closed.
        self._finalizer = weakref.finalize(self, _stop, self._workers, 0.0)
        for _ in range(size):
            self._spawn()

    @property
    def pids(self) -> list[int]:
        return [w.pid for w in self._workers if not w.retired]

    def close(self) -> None:
        _stop(self._workers, _EXIT_GRACE)

    def _spawn(self) -> _Worker:
        w = _Worker(self._argv, self._env, self._sim_frame, self._events)
        self._workers.append(w)
        return w

    def _retire(self, w: _Worker, grace: float = _EXIT_GRACE) -> int:
        rc = w.reap(grace)
        if w in self._workers:
            self._workers.remove(w)
        return rc

    def run(self, poses, chunks):
        """Yield ``(first_index, results)`` in completion order for ``chunks`` of ``poses``."""
        todo = collections.deque(Chunk(a, b, first_start=a) for a, b in chunks)
        try:
            while True:
                self._assign(todo, poses)
                if not todo and all(w.chunk is None for w in self._workers):
                    return
                w, msg = self._next_event()
                if w.retired:
                    continue           # late news from a worker already stopped
                kind = msg[0]
                if kind == "ready":
                    w.ready = True
                elif kind == "results":
                    _, first, res, done = msg
                    w.next = first + len(res)
                    if done:
                        w.chunk = None
                        self._assign(todo, poses)   # keep it busy while the caller works
                    if res:
                        yield first, res
                elif kind == "eof":
                    self._handle_death(w, todo)
                elif kind == "error":
                    _, _start, exc, tb = msg
                    raise _remote_error(exc, tb)
                elif kind == "init_error":
                    raise WorkerCrashError("a grasp-trial worker could not rebuild the simulator:\n"
                                           + msg[1])
        except BaseException as exc:
            # The chunks in flight are wanted no more: stop their workers at once (idle ones
            # stay for the next run); on Ctrl-C stop every worker.
            for w in list(self._workers):
                if isinstance(exc, KeyboardInterrupt) or w.chunk is not None:
                    self._retire(w, 0.0)
            raise

    def _assign(self, todo, poses) -> None:
        for w in list(self._workers):
            if w.chunk is None and w.proc.poll() is not None:
                self._retire(w)        # died while idle: replace it, no chunk lost
        idle = [w for w in self._workers if w.chunk is None]
        while todo and (idle or len(self._workers) < self.size):
            w = idle.pop() if idle else self._spawn()
            w.send_chunk(todo.popleft(), poses)

    def _next_event(self):
        while True:
            try:
                return self._events.get(timeout=_POLL)
            except queue.Empty:
                continue

    def _handle_death(self, w: _Worker, todo) -> None:
        how = describe_exit(self._retire(w))
        c = w.chunk
        w.chunk = None
        if c is None:
            return                     # died between chunks: _assign replaces it
        if c.attempt == 0:             # once more, streamed, on a fresh worker
            how = how if w.ready else how + " while starting"
            warnings.warn(f"a grasp-trial worker process died ({how}) holding poses "
                          f"{c.start}..{c.stop - 1}; retrying them on a fresh worker",
                          WorkerDiedWarning, stacklevel=2)
            todo.appendleft(Chunk(w.next, c.stop, 1, how, c.first_start))
            return
        if not w.ready:                # two deaths before any trial ran: start-up is broken
            raise WorkerCrashError(
                f"grasp-trial worker processes fail to start ({c.first_death}, then {how}); "
                f"their error output, if any, is above. Command: {self._argv[0]} -c "
                f"{self._argv[2]!r} {self._argv[3]}")
        raise WorkerCrashError(
            f"grasp trials of poses {c.first_start}..{c.stop - 1}: the worker process running "
            f"them died ({c.first_death}); retried on a fresh worker, the trial of pose {w.next} "
            f"killed it too ({how}). That pose crashes the simulator (any traceback the worker "
            f"printed is above); leave it out or report it.")


def _sim_frame(sim) -> bytes:
    import pickle
    try:
        return frame(sim)
    except (pickle.PicklingError, TypeError, AttributeError) as exc:
        raise TypeError(f"the simulator cannot be sent to worker processes ({exc}); "
                        "use workers=1") from exc


class _RemoteTraceback(Exception):
    def __init__(self, tb: str):
        super().__init__(tb)
        self.tb = tb

    def __str__(self) -> str:
        return "\n\nin the grasp-trial worker process:\n" + self.tb


def _remote_error(exc, tb: str) -> BaseException:
    if exc is None:
        return RuntimeError("a grasp trial failed in a worker process:\n" + tb)
    exc.__cause__ = _RemoteTraceback(tb)
    return exc
