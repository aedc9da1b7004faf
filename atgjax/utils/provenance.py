"""Where results came from: the code's version and git commit (stored with results, part of resume keys)."""

from __future__ import annotations

import functools
import subprocess
from pathlib import Path


@functools.lru_cache(maxsize=1)
def git_sha() -> str | None:
    """The git commit of the atgjax checkout this module runs from, or None (an installed wheel, no git).

    Uncommitted edits are not detected: the commit is what a clean checkout would reproduce.
    """
    root = Path(__file__).resolve().parents[2]
    if not (root / "pyproject.toml").is_file():
        return None  # an installed wheel, not a source checkout: any enclosing repository is not ours
    try:
        out = subprocess.run(["git", "rev-parse", "--show-toplevel", "HEAD"], capture_output=True, text=True,
                             timeout=5, cwd=root)
    except (OSError, subprocess.SubprocessError):
        return None
    lines = out.stdout.split()
    if out.returncode != 0 or len(lines) != 2 or Path(lines[0]).resolve() != root:
        return None
    return lines[1]


def code_identity() -> dict[str, str | None]:
    """{"atgjax": package version, "git_sha": `git_sha()`, "xla_flags": $XLA_FLAGS}: results computed by other
    code differ from these. XLA's flags are part of it because they change float rounding (e.g. the CPU fast-compile
    flag of `atgjax.utils.jaxsetup`: ~1e-6 relative on the socket scene's physics and features), so a resumed run
    never mixes trials computed under different flags."""
    import os

    import atgjax

    return {"atgjax": atgjax.__version__, "git_sha": git_sha(), "xla_flags": os.environ.get("XLA_FLAGS", "")}
