"""Where the golden data of the tests lives: ``$GRASPDENS_SHARED_DATA`` if set, else
``../shared/data`` beside the repository (it ships there, not in it)."""
from __future__ import annotations

import os
from pathlib import Path

SHARED_DATA = Path(os.environ.get("GRASPDENS_SHARED_DATA")
                   or Path(__file__).resolve().parents[1].parent / "shared" / "data")
