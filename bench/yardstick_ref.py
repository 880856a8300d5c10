"""The shared timing yardstick (`../shared/bench/yardstick.py`, a plain-numpy thesis scenario) for bench scripts.

Every bench runs it before and after its own measurement and prints `ratio_to_yardstick=`, so a figure
measured on a busy machine can be compared with one measured elsewhere.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
# ../shared/bench/yardstick.py beside the checkout (or beside a parent folder, for a git worktree)
SCRIPT = next((p / "shared" / "bench" / "yardstick.py" for p in ROOT.parents
               if (p / "shared" / "bench" / "yardstick.py").exists()), ROOT.parent / "shared" / "bench" / "yardstick.py")


def yardstick_evals_per_s(reps: int = 1) -> float | None:
    """ref_evals_per_s of one yardstick run in a fresh process, or None where the shared script is absent."""
    if not SCRIPT.exists():
        return None
    out = subprocess.run([sys.executable, str(SCRIPT), str(reps)], capture_output=True, text=True, timeout=600)
    m = re.search(r"ref_evals_per_s=([0-9.]+)", out.stdout)
    return float(m.group(1)) if m else None


def ratio_line(before: float | None, after: float | None, figure_per_s: float, what: str) -> str:
    """`ratio_to_yardstick=` for a rate (higher is faster): figure / the mean of the two yardstick runs."""
    runs = [v for v in (before, after) if v]
    if not runs:
        return f"ratio_to_yardstick=n/a ({SCRIPT} not found)"
    ref = sum(runs) / len(runs)
    return (f"ratio_to_yardstick={figure_per_s / ref:.4g}  ({what} / yardstick {ref:.2f} evals/s; "
            f"before {before or float('nan'):.2f}, after {after or float('nan'):.2f})")
