"""Where the project's shared development bags live: ../shared/bags beside the checkout (as in CI)."""
from __future__ import annotations

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SHARED_BAGS = (REPO.parent / "shared" / "bags").resolve()
