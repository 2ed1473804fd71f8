"""Fuzz every graspdens reader in subprocesses: 0 crashes and 0 hangs, or the cases that are.

    python benches/fuzz_readers.py [--cases 2000] [--batch 200] [--timeout 10] [--json PATH]

For each reader (read_ply, read_pcd, read_xyz, read_nuklei_txt, read_segments, read_mesh) the
cases are: its valid seed files (written by our writers, see tests/_reader_fuzz.py), neutral
variants of them (must read to the clean data), a FIFO and /dev/zero (must be refused at
once), and seeded random mutations (byte flips and sets, truncations, hostile tokens,
duplicated and deleted lines, declared counts replaced by -1 … 10**23).

Each batch runs in its own Python process under an address-space limit (``--mem-limit-gb``,
so an unbounded allocation shows as a MemoryError instead of swapping the machine). The
parent waits at most ``--timeout`` seconds per case: a case that exceeds it is a *hang* (the
worker is killed and the batch resumes after the case); a worker that dies (signal, abort)
is a *crash* of the case it was running. Outcomes:

* ``ok``: read, the result well-formed (finite points, unit normals, faces in range);
* ``error``: a documented exception (ValueError, FileNotFoundError, IsADirectoryError);
  ``precise`` when its message names the file;
* ``undocumented``: any other exception (IndexError, MemoryError, …);
* ``mismatch``: a neutral variant not read as the clean data, or a truncated file whose
  header declares its size read without error to a different number of records.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import selectors
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

OUTCOMES = ("ok", "error", "undocumented", "mismatch", "crash", "hang")


# ----------------------------------------------------------------------------- cases

def make_cases(n_per_reader: int, seed: int) -> list[dict]:
    """Deterministic case list: per reader, seeds, neutral variants, special files, mutations."""
    import _reader_fuzz as F
    with tempfile.TemporaryDirectory() as tmp:
        corpus = F.build_corpus(Path(tmp))
    cases = []
    for reader in sorted({s.reader for s in corpus}):
        seeds = [s.name for s in corpus if s.reader == reader]
        rnd = random.Random(f"{seed}-{reader}")
        mine = [{"reader": reader, "seed": name, "kind": "clean"} for name in seeds]
        mine += [{"reader": reader, "seed": name, "kind": "fifo"} for name in seeds[:1]]
        mine += [{"reader": reader, "seed": name, "kind": "device"} for name in seeds[:1]]
        n_neutral = max(len(seeds), n_per_reader // 20)
        mine += [{"reader": reader, "seed": rnd.choice(seeds), "kind": "neutral", "rnd": rnd.randrange(2**31)}
                 for _ in range(n_neutral)]
        while len(mine) < n_per_reader:
            mine.append({"reader": reader, "seed": rnd.choice(seeds), "kind": "mutate",
                         "ops": F.random_ops(rnd)})
        cases += mine
    for i, case in enumerate(cases):
        case["id"] = i
    return cases


# ----------------------------------------------------------------------------- worker

def _run_case(F, seeds: dict, tmp: Path, case: dict) -> dict:
    seed = seeds[(case["reader"], case["seed"])]
    path = tmp / f"case{Path(seed.name).suffix}"
    if path.exists() or path.is_symlink():
        path.unlink()
    kind = case["kind"]
    data = seed.data
    if kind == "fifo":
        os.mkfifo(path)
    elif kind == "device":
        path = Path("/dev/zero")
    else:
        if kind == "neutral":
            data = F.neutral_variant(seed, random.Random(case["rnd"]))
        elif kind == "mutate":
            data = F.apply_ops(seed.data, [tuple(op) for op in case["ops"]])
        path.write_bytes(data)
    try:
        result = F.reader_call(case["reader"], path)
    except F.DOCUMENTED as exc:
        if kind in ("clean", "neutral"):
            return {"outcome": "mismatch", "detail": f"refused: {type(exc).__name__}: {exc}"}
        return {"outcome": "error", "precise": str(path) in str(exc), "detail": f"{type(exc).__name__}: {exc}"[:300]}
    except Exception as exc:  # noqa: BLE001 - that is what is being counted
        return {"outcome": "undocumented",
                "detail": f"{type(exc).__name__}: {exc}"[:300] + " | " + traceback.format_exc(limit=-2)[-500:]}
    if kind in ("fifo", "device"):
        return {"outcome": "mismatch", "detail": f"{kind} read without error"}
    try:
        F.check_result(case["reader"], result)
        if kind in ("clean", "neutral") or data == seed.data:
            F.agrees(seed, result)
        elif kind == "mutate" and F.declares_its_size(seed) and len(data) < len(seed.data) \
                and all(op[0] == "truncate" for op in case["ops"]):
            got = len(result.faces) if case["reader"] == "read_mesh" else len(result) + result.dropped_nan
            want = len(seed.expect["faces"]) if case["reader"] == "read_mesh" else len(seed.expect["points"])
            if F.is_binary(seed) or got != want:
                return {"outcome": "mismatch", "detail": f"truncated to {len(data)} bytes, read {got} records"}
    except AssertionError as exc:
        return {"outcome": "mismatch", "detail": str(exc)[:300]}
    return {"outcome": "ok"}


def worker(mem_limit_gb: float) -> None:
    """Read cases (JSON lines) from stdin; after each, one JSON line on stdout."""
    if mem_limit_gb > 0:
        import resource
        limit = int(mem_limit_gb * 2**30)
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    import _reader_fuzz as F
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        seeds = {(s.reader, s.name): s for s in F.build_corpus(tmp)}
        print(json.dumps({"ready": True}), flush=True)
        for line in sys.stdin:
            case = json.loads(line)
            t0 = time.perf_counter()
            rec = _run_case(F, seeds, tmp, case)
            rec.update(id=case["id"], seconds=time.perf_counter() - t0)
            print(json.dumps(rec), flush=True)


# ----------------------------------------------------------------------------- parent

def _spawn(cases: list[dict], mem_limit_gb: float) -> subprocess.Popen:
    """A worker reading ``cases`` from a file (a pipe could fill both ways and deadlock)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    with tempfile.TemporaryFile("w+") as stdin:
        stdin.write("".join(json.dumps(c) + "\n" for c in cases))
        stdin.seek(0)
        return subprocess.Popen([sys.executable, __file__, "--worker", "--mem-limit-gb", str(mem_limit_gb)],
                                stdin=stdin, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                text=True, env=env)


def _readline(proc: subprocess.Popen, timeout: float) -> str | None:
    """One line of the worker's output, or None on timeout / end of output."""
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ)
    try:
        if not sel.select(timeout):
            return None
        return proc.stdout.readline() or None
    finally:
        sel.close()


def run_batch(batch: list[dict], timeout: float, mem_limit_gb: float, startup_timeout: float = 120.0) -> list[dict]:
    """Outcomes of ``batch``, restarting the worker after a crash or hang."""
    results, pending = [], list(batch)
    while pending:
        proc = _spawn(pending, mem_limit_gb)
        try:
            if _readline(proc, startup_timeout) is None:
                raise RuntimeError("worker failed to start (import error?)")
            done = 0
            for case in pending:
                line = _readline(proc, timeout)
                if line is None:
                    alive = proc.poll() is None
                    if alive:
                        proc.kill()
                    proc.wait()
                    outcome = "hang" if alive else "crash"
                    results.append({**case, "outcome": outcome,
                                    "detail": f"exit status {proc.returncode}" if not alive else f"> {timeout} s"})
                    done += 1
                    break
                rec = json.loads(line)
                assert rec["id"] == case["id"]
                results.append({**case, **rec})
                done += 1
            pending = pending[done:]
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait()
    return results


def summarise(results: list[dict]) -> dict:
    table = {}
    for r in results:
        row = table.setdefault(r["reader"], {k: 0 for k in ("cases", *OUTCOMES, "precise", "max_s")})
        row["cases"] += 1
        row[r["outcome"]] += 1
        row["precise"] += bool(r.get("precise"))
        row["max_s"] = max(row["max_s"], r.get("seconds", 0.0))
    return table


def print_table(table: dict) -> None:
    cols = ("cases", "ok", "error", "precise", "undocumented", "crash", "hang", "mismatch", "max_s")
    print(f"{'reader':<17}" + "".join(f"{c:>13}" for c in cols))
    for reader, row in table.items():
        print(f"{reader:<17}" + "".join(f"{row[c]:>13.3f}" if c == "max_s" else f"{row[c]:>13}" for c in cols))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=2000, help="cases per reader (default 2000)")
    ap.add_argument("--batch", type=int, default=250, help="cases per worker process")
    ap.add_argument("--timeout", type=float, default=10.0, help="seconds per case before it counts as a hang")
    ap.add_argument("--mem-limit-gb", type=float, default=4.0, help="address-space limit of a worker (0: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="write the summary and every non-ok case here")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        worker(args.mem_limit_gb)
        return 0
    t0 = time.perf_counter()
    cases = make_cases(args.cases, args.seed)
    results = []
    for k in range(0, len(cases), args.batch):
        results += run_batch(cases[k:k + args.batch], args.timeout, args.mem_limit_gb)
        print(f"  {len(results)}/{len(cases)} cases", file=sys.stderr, flush=True)
    table = summarise(results)
    print_table(table)
    wall = time.perf_counter() - t0
    bad = [r for r in results if r["outcome"] in ("undocumented", "crash", "hang", "mismatch")]
    print(f"{len(results)} cases in {wall:.0f} s; {len(bad)} undocumented/crash/hang/mismatch")
    for r in bad[:20]:
        print(f"  {r['reader']} {r['seed']} {r['kind']} {r.get('ops', '')}: {r['outcome']}: {r.get('detail', '')}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            "command": " ".join([Path(sys.argv[0]).name, *(argv or sys.argv[1:])]),
            "cases_per_reader": args.cases, "seed": args.seed, "timeout_s": args.timeout,
            "mem_limit_gb": args.mem_limit_gb, "wall_s": wall, "summary": table,
            "not_ok": [r for r in results if r["outcome"] != "ok" and r["outcome"] != "error"],
            "error_examples": [r for r in results if r["outcome"] == "error"][:50],
        }, indent=1, default=str))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
