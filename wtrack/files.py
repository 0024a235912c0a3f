"""Reading input files so that any problem is one line naming the file (the CLI reports it with exit code 2)."""

from __future__ import annotations

import json
import os
import sys
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def quiet_fd(fd: int = 2):
    """File descriptor ``fd`` (2: stderr, 1: stdout) sent to /dev/null for the block: for what native code (Warp's
    driver probe, OpenCV, Blender) prints directly, bypassing Python's streams."""
    (sys.stdout if fd == 1 else sys.stderr).flush()
    saved = os.dup(fd)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), fd)
            yield
    finally:
        os.dup2(saved, fd)
        os.close(saved)


def load_json(path: str | Path, what: str = "JSON") -> object:
    """The parsed JSON document at ``path``; ValueError naming the file for a missing, special, unreadable, non-text,
    malformed or absurdly nested file. ``what`` names the kind of file in the messages ("camera file", ...)."""
    p = Path(path)
    if p.exists() and not p.is_file():  # a FIFO would block, a folder is not a file
        raise ValueError(f"{p}: not a regular {what}")
    try:
        return json.loads(p.read_text())
    except OSError as e:
        raise ValueError(f"{p}: cannot read {what}: {e.strerror or e}") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not valid JSON: {e.msg} at line {e.lineno} column {e.colno}") from None
    except UnicodeDecodeError:
        raise ValueError(f"{p}: not a text (JSON) {what}") from None
    except RecursionError:
        raise ValueError(f"{p}: nested too deeply to be a {what}") from None
