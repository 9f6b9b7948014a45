"""Importing ``flows`` turns numpy's huge pages off, unless the user chose."""
from __future__ import annotations

import os
import subprocess
import sys

_PROBE = ("import flows\n"
          "from numpy._core import multiarray\n"
          "print(multiarray._set_madvise_hugepage(True))")


def _setting_after_import(env_value: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    if env_value is not None:
        env["NUMPY_MADVISE_HUGEPAGE"] = env_value
    done = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                          text=True, check=True)
    return done.stdout.strip()


def test_importing_flows_turns_huge_pages_off():
    assert _setting_after_import(None) == "False"


def test_the_users_choice_is_kept():
    assert _setting_after_import("1") == "True"
    assert _setting_after_import("0") == "False"


def test_the_switch_gives_the_old_setting():
    from flows import numpy_huge_pages
    old = numpy_huge_pages(True)
    try:
        assert numpy_huge_pages(False) is True
    finally:
        numpy_huge_pages(bool(old))
