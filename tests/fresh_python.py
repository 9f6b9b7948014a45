"""Running a snippet in a fresh interpreter: what a process imports, or
does at its exit, shows only in a process of its own."""
from __future__ import annotations

import subprocess
import sys


def fresh_python(code: str, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python -c code`` in a new process; it must exit 0 (its stderr is the message)."""
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=timeout)
    assert res.returncode == 0, res.stderr
    return res
