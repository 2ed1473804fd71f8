"""Run every benchmark, one after the other (they measure; they assert nothing).

    python benches/run_all.py [--only density pose trials] [--out out/bench]

Each benchmark prints its table and writes ``<out>/<name>.json``.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = {"density": "bench_density.py", "pose": "bench_pose.py", "trials": "bench_trials.py",
           "initial": "bench_initial.py", "learning": "bench_learning.py"}
#: The flag each benchmark takes for its JSON output.
JSON_FLAG = {"density": "--json", "pose": "--out", "trials": "--json", "initial": "--json", "learning": "--json"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", nargs="+", choices=sorted(BENCHES), default=list(BENCHES))
    ap.add_argument("--out", type=Path, default=Path("out/bench"))
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    failed = []
    for name in args.only:
        print(f"\n=== {name} ===", flush=True)
        rc = subprocess.call([sys.executable, str(HERE / BENCHES[name]), JSON_FLAG[name], str(args.out / f"{name}.json")])
        if rc:
            failed.append(name)
    if failed:
        print(f"benchmarks that failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
