"""Atomic file writes: a new file appears complete or not at all (the old one stays until then)."""
from __future__ import annotations

import os
import tempfile


def replace_atomically(path, write) -> str:
    """Call ``write(tmp)`` on a temporary file in the folder of ``path`` (created if needed), then move it
    onto ``path`` in one step (``os.replace``); on any error, Ctrl-C included, the temporary file is removed
    and ``path`` is untouched. The file gets the usual permissions (mkstemp creates 0600). Returns the path."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".~" + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:  # includes KeyboardInterrupt: never leave the temporary file
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path
