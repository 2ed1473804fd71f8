#!/usr/bin/env python3
"""Gather the project's Rust crates from Debian when crates.io cannot be reached.

Why: some build machines reach PyPI and Debian's archive but not crates.io. Debian ships crate
sources in its ``librust-<crate>-dev`` packages (``usr/share/cargo/registry/<crate>-<version>/``),
so cargo can build from a *directory source* made of them.

What it does, idempotently:

1. If crates.io answers (and ``--force`` is not given) it does nothing: a plain
   ``pip install .`` works there.
2. Otherwise it keeps a private apt state (sources list, lists, status, archives) under the cache
   directory, pointed at Debian *unstable* (whose crates are current), and never reads or writes
   the system's apt configuration.
3. It writes a git-ignored ``.cargo/config.toml`` replacing crates-io with the directory, then
   asks cargo to resolve the workspace; each "no matching package named `x`" or "failed to select
   a version for the requirement `x = ...`" error names a crate to fetch. It downloads that
   package alone (never letting apt resolve dependencies: these packages depend on every optional
   feature's crates), unpacks the crate directory, and tries again until cargo resolves.

The cache (``$GRASPDENS_CRATE_CACHE``, default ``~/.cache/graspdens/debian-crates``) survives
clean clones, so a second run costs a second or two.

Exit status: 0 when cargo can resolve the workspace (or crates.io is reachable), 1 with a message
saying what is missing otherwise.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CONFIG = ROOT / ".cargo" / "config.toml"
MARKER = "# written by scripts/offline_crates.py"
DEBIAN_MIRROR = os.environ.get("GRASPDENS_DEBIAN_MIRROR", "http://deb.debian.org/debian")
SUITE = os.environ.get("GRASPDENS_DEBIAN_SUITE", "sid")
KEYRING = "/usr/share/keyrings/debian-archive-keyring.gpg"
LISTS_MAX_AGE_S = 7 * 24 * 3600
MAX_ROUNDS = 200

MISSING_RE = re.compile(
    r"no matching package named `([A-Za-z0-9_\-]+)` found|searched package name: `([A-Za-z0-9_\-]+)`"
)
VERSION_RE = re.compile(r"failed to select a version for the requirement `([A-Za-z0-9_\-]+) = \"([^\"]+)\"`")


def say(msg: str) -> None:
    print(f"[offline-crates] {msg}", flush=True)


def fail(msg: str) -> "NoReturn":  # type: ignore[name-defined]
    print(f"[offline-crates] error: {msg}", file=sys.stderr, flush=True)
    sys.exit(1)


def crates_io_reachable() -> bool:
    try:
        urllib.request.urlopen("https://index.crates.io/config.json", timeout=5)
        return True
    except Exception:
        return False


class PrivateApt:
    """apt-get/apt-cache with every state path inside ``root`` (the system's apt is untouched)."""

    def __init__(self, root: Path) -> None:
        self.root = root
        (root / "lists" / "partial").mkdir(parents=True, exist_ok=True)
        (root / "cache" / "archives" / "partial").mkdir(parents=True, exist_ok=True)
        (root / "debs").mkdir(exist_ok=True)
        self.sources = root / "sources.list"
        signed = f"[signed-by={KEYRING}] " if Path(KEYRING).exists() else ""
        self.sources.write_text(f"deb {signed}{DEBIAN_MIRROR} {SUITE} main\n")
        (root / "status").touch()

    def _opts(self) -> list[str]:
        r = self.root
        return [
            f"-oDir::Etc::SourceList={self.sources}",
            "-oDir::Etc::SourceParts=/dev/null",
            f"-oDir::State::Lists={r / 'lists'}",
            f"-oDir::State::status={r / 'status'}",
            f"-oDir::Cache={r / 'cache'}",
            "-oAPT::Sandbox::User=root",
        ]

    def update(self) -> None:
        stamp = self.root / "lists" / ".updated"
        if stamp.exists() and time.time() - stamp.stat().st_mtime < LISTS_MAX_AGE_S:
            return
        say(f"reading Debian {SUITE}'s package lists (private apt state in {self.root})")
        res = subprocess.run(["apt-get", *self._opts(), "update"], capture_output=True, text=True)
        if res.returncode != 0:
            fail(f"apt-get update against {DEBIAN_MIRROR} {SUITE} failed:\n{res.stderr.strip()}")
        stamp.touch()

    def version_of(self, package: str) -> str | None:
        res = subprocess.run(["apt-cache", *self._opts(), "show", package], capture_output=True, text=True)
        if res.returncode != 0:
            return None
        m = re.search(r"^Version: (\S+)", res.stdout, re.M)
        return m.group(1) if m else None

    def download(self, package: str) -> Path | None:
        debs = self.root / "debs"
        have = sorted(debs.glob(f"{package}_*.deb"))
        if have:
            return have[-1]
        res = subprocess.run(["apt-get", *self._opts(), "download", package], cwd=debs,
                             capture_output=True, text=True)
        if res.returncode != 0:
            return None
        have = sorted(debs.glob(f"{package}_*.deb"))
        return have[-1] if have else None


def debian_names(crate: str, requirement: str | None) -> list[str]:
    """Debian package names that may hold ``crate`` at ``requirement``, most specific first."""
    base = crate.lower().replace("_", "-")
    names = []
    if requirement:
        m = re.search(r"(\d+)(?:\.(\d+))?", requirement)
        if m:
            major, minor = m.group(1), m.group(2)
            if major == "0" and minor is not None:
                names.append(f"librust-{base}-0.{minor}-dev")
            else:
                names.append(f"librust-{base}-{major}-dev")
    names.append(f"librust-{base}-dev")
    return names


def unpack_crates(deb: Path, registry: Path) -> list[str]:
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(["dpkg-deb", "-x", str(deb), tmp], check=True)
        src = Path(tmp) / "usr" / "share" / "cargo" / "registry"
        added = []
        for crate_dir in sorted(src.glob("*")) if src.exists() else []:
            if not (crate_dir / "Cargo.toml").exists():
                continue
            dest = registry / crate_dir.name
            if dest.exists():
                continue
            shutil.copytree(crate_dir, dest, symlinks=False)
            checksum = dest / ".cargo-checksum.json"
            if not checksum.exists():
                checksum.write_text(json.dumps({"package": None, "files": {}}))
            added.append(crate_dir.name)
        return added


def write_config(registry: Path) -> None:
    CONFIG.parent.mkdir(exist_ok=True)
    CONFIG.write_text(
        f"{MARKER} (machine-local, git-ignored): crates.io is replaced by Debian's crate sources.\n"
        "[source.crates-io]\n"
        'replace-with = "debian-crates"\n\n'
        "[source.debian-crates]\n"
        f'directory = "{registry}"\n\n'
        "[net]\n"
        "offline = true\n"
    )


def cargo_resolve() -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        ["cargo", "metadata", "--format-version", "1", "--manifest-path", str(ROOT / "Cargo.toml")],
        capture_output=True, text=True, cwd=ROOT,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--force", action="store_true", help="use Debian's crates even if crates.io is reachable")
    ap.add_argument("--remove", action="store_true", help="delete the generated .cargo/config.toml and exit")
    args = ap.parse_args()

    if args.remove:
        if CONFIG.exists() and MARKER in CONFIG.read_text():
            CONFIG.unlink()
            say(f"removed {CONFIG}")
        return
    if CONFIG.exists() and MARKER not in CONFIG.read_text():
        say(f"{CONFIG} was written by someone else; leaving it alone")
        return
    if not args.force and not CONFIG.exists() and os.environ.get("GRASPDENS_OFFLINE_CRATES") != "1":
        if crates_io_reachable():
            say("crates.io is reachable: cargo fetches crates itself, nothing to do")
            return
    if shutil.which("cargo") is None:
        fail("cargo is not on PATH: install Rust (>= 1.83) first")
    for tool in ("apt-get", "apt-cache", "dpkg-deb"):
        if shutil.which(tool) is None:
            fail(f"crates.io is unreachable and `{tool}` is missing: this fallback needs a Debian-like system")

    cache = Path(os.environ.get("GRASPDENS_CRATE_CACHE", Path.home() / ".cache" / "graspdens" / "debian-crates"))
    registry = cache / "registry"
    registry.mkdir(parents=True, exist_ok=True)
    write_config(registry)
    lock = ROOT / "Cargo.lock"

    apt: PrivateApt | None = None
    tried: set[str] = set()
    started = time.time()
    for _ in range(MAX_ROUNDS):
        res = cargo_resolve()
        if res.returncode == 0:
            n = sum(1 for _ in registry.iterdir())
            say(f"cargo resolves the workspace from {registry} ({n} crates, {time.time() - started:.0f} s)")
            return
        err = res.stderr
        want: list[tuple[str, str | None]] = [(a or b, None) for a, b in MISSING_RE.findall(err)]
        want += VERSION_RE.findall(err)
        if not want:
            if "lock file" in err and lock.exists():
                say("Cargo.lock does not match the local crates; regenerating it")
                lock.unlink()
                continue
            fail(f"cargo cannot resolve the workspace, and not for a missing crate:\n{err.strip()}")
        if apt is None:
            apt = PrivateApt(cache / "apt")
            apt.update()
        progress = False
        for crate, req in want:
            for name in debian_names(crate, req):
                if name in tried:
                    continue
                tried.add(name)
                if apt.version_of(name) is None:
                    continue
                deb = apt.download(name)
                if deb is None:
                    continue
                added = unpack_crates(deb, registry)
                if added:
                    say(f"{crate} {req or ''} <- {name}: {', '.join(added)}")
                    progress = True
                    break
        if not progress:
            names = ", ".join(f"{c} {r or ''}".strip() for c, r in want)
            fail(f"Debian {SUITE} has no package providing: {names}\ncargo said:\n{err.strip()}")
    fail("gave up after too many rounds")


if __name__ == "__main__":
    main()
