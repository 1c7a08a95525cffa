"""Starting "spawn" children (the LiDAR worker, the sweep's Dask workers) without re-running the
caller's script.

"Spawn" imports the parent's ``__main__`` in the child (to unpickle what it defines), which re-runs
a script that has no ``if __name__ == "__main__"`` guard, ``python -m fgquad`` included. What the
children run lives in fgquad, so they need nothing from ``__main__``; multiprocessing reads its
``__spec__`` and ``__file__`` when it starts a child, and they are hidden for as long as children may
start (a Dask nanny restarting a worker spawns then too).
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator


@contextlib.contextmanager
def main_module_hidden() -> Iterator[None]:
    """``__main__`` without ``__spec__`` (None) and ``__file__`` inside the block; both restored after."""
    main = sys.modules.get("__main__")
    missing = object()
    saved = {k: main.__dict__.get(k, missing) for k in ("__spec__", "__file__")} if main is not None else {}
    try:
        if main is not None:
            main.__spec__ = None
            main.__dict__.pop("__file__", None)
        yield
    finally:
        for k, v in saved.items():
            if v is missing:
                main.__dict__.pop(k, None)
            else:
                main.__dict__[k] = v
