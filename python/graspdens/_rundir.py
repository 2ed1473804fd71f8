"""A directory that holds one long run, named by an identity file written when it is claimed.

Every resumable run (``sim.trials(out=)``, learning run directories) claims its folder with the
JSON description of what it computes; a later call reads it back and compares before resuming, so
two different runs never mix their results in one folder.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from ._atomic import atomic_write_text

__all__ = ["claim_directory"]


def claim_directory(root: str | os.PathLike[str], filename: str, identity: dict, *,
                    what: str = "run directory") -> dict | None:
    """The identity stored in ``root/filename`` (``None`` if the folder was new and is now
    claimed for ``identity``, written atomically). ``identity`` is canonicalised through JSON, so
    compare the result with ``json.loads(json.dumps(identity))``."""
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise NotADirectoryError(f"{what} {root} exists and is not a directory")
    path = root / filename
    if path.exists():
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise ValueError(f"{path}: unreadable ({e}); delete the directory to start afresh") from None
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_text(path, json.dumps(identity, indent=2, sort_keys=True))
    return None
