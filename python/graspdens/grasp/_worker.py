"""Grasp-trial worker process: ``python -m graspdens.grasp._worker`` (started by the pool).

Why a process of our own rather than ``multiprocessing``: a ``spawn`` worker re-imports the
user's main module, which fails (and used to hang the parent) for an unguarded script, a script
read on standard input or ``python -c``. This worker imports only graspdens, so it starts the
same way whatever the parent is.

Protocol (both directions): frames of an 8-byte little-endian length followed by a pickle.

* parent → worker, on standard input: first the simulator (it pickles as its constructor
  inputs, so the worker rebuilds its own MuJoCo model), then ``("run", start, poses, stream)``
  for each chunk. End of file — the parent closed the pipe or died — ends the worker at once,
  even in the middle of a chunk: a worker never outlives its parent.
* worker → parent, on the original standard output: :data:`MAGIC` once (anything that a
  library printed to stdout while graspdens was being imported comes before it and is passed
  on to stderr by the parent), then ``("ready", pid)``, then for each chunk one or more
  ``("results", first_index, [TrialResult, ...], chunk_done)``; with ``stream`` each trial is
  sent as it finishes, so that if the worker dies the parent knows which pose it was running.
  A Python exception in a trial is sent as ``("error", start, exception_or_None, traceback)``;
  a failure to build the simulator as ``("init_error", traceback)``, after which it exits.

After the magic, file descriptor 1 points to stderr, so stray prints cannot corrupt the frames.
The worker ignores SIGINT: Ctrl-C in a terminal reaches the whole process group, and the pool
(in the parent) is the one that stops workers, by closing their pipes.

Test-only crash hook (read once at import, costs one comparison per chunk): with
``GRASPDENS_TEST_CRASH_AT_POSE=k`` a worker (or Ray actor) about to run pose ``k`` of a call
exits with ``os._exit(CRASH_EXIT_CODE)``, as a segfault or an OOM kill would end it; with
``GRASPDENS_TEST_CRASH_ONCE_FILE=path`` as well, only the first worker to get there crashes
(it creates ``path`` exclusively), so the retry succeeds. Never set these outside tests.
"""

from __future__ import annotations

import os
import pickle
import signal
import struct
import sys
import threading
import traceback

MAGIC = b"\x00graspdens-trial-worker-v1\x00"
_LENGTH = struct.Struct("<Q")
#: Largest frame either side accepts (1 GiB): a corrupted length must fail, not allocate.
MAX_FRAME = 1 << 30

# One BLAS thread per worker: a trial's linear algebra is tiny (7×7 systems, 6-D hulls), and
# BLAS threads spinning on the same cores as the other workers cost more than they bring.
# Workers get these unless the user set them.
SINGLE_THREAD_ENV = {k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                      "MKL_NUM_THREADS", "RAYON_NUM_THREADS")}

CRASH_AT_ENV = "GRASPDENS_TEST_CRASH_AT_POSE"
CRASH_ONCE_ENV = "GRASPDENS_TEST_CRASH_ONCE_FILE"
CRASH_EXIT_CODE = 86
_CRASH_AT = int(os.environ[CRASH_AT_ENV]) if os.environ.get(CRASH_AT_ENV) else None
_CRASH_ONCE = os.environ.get(CRASH_ONCE_ENV) or None


# ----------------------------------------------------------------------------- framing
def frame(obj) -> bytes:
    """``obj`` pickled, prefixed by its length: one frame of the protocol."""
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    return _LENGTH.pack(len(data)) + data


def write_frame(stream, obj) -> None:
    stream.write(frame(obj))
    stream.flush()


def read_frame(stream):
    """Read one frame and unpickle it; ``EOFError`` at a clean or truncated end of stream."""
    head = _read_exactly(stream, _LENGTH.size)
    (size,) = _LENGTH.unpack(head)
    if size > MAX_FRAME:
        raise OSError(f"corrupted trial-worker stream: frame of {size} bytes announced")
    return pickle.loads(_read_exactly(stream, size))


def _read_exactly(stream, size: int) -> bytes:
    buf = bytearray()
    while len(buf) < size:
        part = stream.read(size - len(buf))
        if not part:
            raise EOFError("trial-worker stream ended")
        buf += part
    return bytes(buf)


# ----------------------------------------------------------------------------- trials
def run_chunk(sim, start: int, poses, emit=None) -> list:
    """Trials of ``poses`` (m, 7) whose first row is pose ``start`` of the call.

    With ``emit``, each result is also passed to ``emit(index, result)`` as soon as it exists.
    Shared by process workers and Ray actors (so the test crash hook covers both).
    """
    if _CRASH_AT is not None and start <= _CRASH_AT < start + len(poses):
        return _run_until_crash(sim, start, poses, emit)
    out = []
    for k, pose in enumerate(poses):
        out.append(sim._trial(pose))
        if emit is not None:
            emit(start + k, out[-1])
    return out


def _run_until_crash(sim, start, poses, emit) -> list:
    out = []
    for k, pose in enumerate(poses):
        if start + k == _CRASH_AT and _claim_crash():
            os._exit(CRASH_EXIT_CODE)
        out.append(sim._trial(pose))
        if emit is not None:
            emit(start + k, out[-1])
    return out


def _claim_crash() -> bool:
    if _CRASH_ONCE is None:
        return True
    try:
        os.close(os.open(_CRASH_ONCE, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:
        return False
    return True


# ----------------------------------------------------------------------------- process main
def _protocol_streams():
    """Keep private copies of stdin/stdout for the frames; point fd 0 at devnull, fd 1 at stderr."""
    if sys.platform == "win32":   # frames are binary: no newline translation on the pipes
        import msvcrt
        msvcrt.setmode(0, os.O_BINARY)
        msvcrt.setmode(1, os.O_BINARY)
    fd_in, fd_out = os.dup(0), os.dup(1)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    if sys.stdout is not None:
        sys.stdout.flush()
    os.dup2(2, 1)
    return os.fdopen(fd_in, "rb"), os.fdopen(fd_out, "wb")


def _read_commands(stream, commands: list, ready: threading.Condition) -> None:
    """Reader thread: queue the parent's commands; end the process when the parent is gone."""
    while True:
        try:
            msg = read_frame(stream)
        except BaseException:      # EOF (parent closed the pipe or died) or a broken stream
            os._exit(0)
        with ready:
            commands.append(msg)
            ready.notify()


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import faulthandler
    faulthandler.enable()          # a segfault in MuJoCo or the core prints where it happened
    fin, fout = _protocol_streams()
    fout.write(MAGIC)
    fout.flush()
    try:
        sim = read_frame(fin)
    except EOFError:
        return
    except BaseException:
        write_frame(fout, ("init_error", traceback.format_exc()))
        return
    write_frame(fout, ("ready", os.getpid()))

    commands: list = []
    ready = threading.Condition()
    threading.Thread(target=_read_commands, args=(fin, commands, ready), daemon=True,
                     name="graspdens-trial-commands").start()
    while True:
        with ready:
            while not commands:
                ready.wait()
            _kind, start, poses, stream = commands.pop(0)
        try:
            if stream:
                run_chunk(sim, start, poses,
                          emit=lambda i, r: write_frame(fout, ("results", i, [r], False)))
                write_frame(fout, ("results", start + len(poses), [], True))
            else:
                write_frame(fout, ("results", start, run_chunk(sim, start, poses), True))
        except BrokenPipeError:
            os._exit(0)            # the parent is gone
        except Exception as exc:   # a bug in a trial: the parent re-raises it
            try:
                _send_error(fout, start, exc)
            except OSError:
                os._exit(0)


def _send_error(fout, start, exc) -> None:
    tb = traceback.format_exc()
    try:
        pickle.dumps(exc)
    except Exception:
        exc = None
    write_frame(fout, ("error", start, exc, tb))


if __name__ == "__main__":
    main()
