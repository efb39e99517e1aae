"""Regression tests of the defects listed in issue 12 (bad input found by trying lmaps as a
new user would); each failed before its fix."""

from __future__ import annotations

import shlex
import subprocess
import sys
from pathlib import Path

import pytest

_RUN = "import sys; from lmaps.cli.main import run; sys.argv = ['lmaps', *sys.argv[1:]]; run()"


@pytest.mark.parametrize("args", [(), ("map",), ("calibrate", "pivot")])
def test_help_into_a_closed_pipe_exits_quietly(args: tuple[str, ...], tmp_path: Path) -> None:
    """``lmaps ... --help | head -1``: no 'Broken pipe' message, exit 0 or 141 (SIGPIPE)."""
    cmd = shlex.join([sys.executable, "-c", _RUN, *args, "--help"])
    r = subprocess.run(["bash", "-c", f"{cmd} 2>err.txt | head -1 >/dev/null; "
                        "echo ${PIPESTATUS[0]}"], capture_output=True, text=True, cwd=tmp_path)
    err = (tmp_path / "err.txt").read_text()
    assert int(r.stdout.strip()) in (0, 141) and err == "", (r.stdout, err)
