"""The one place that imports open3d.

open3d's wheel links against the system library ``libusb-1.0.so.0``, which a minimal
Debian machine lacks. The PyPI package ``libusb-package`` ships it; loading it with
RTLD_GLOBAL before the import lets the dynamic linker resolve open3d's dependency
without any system install.
"""

from __future__ import annotations

import ctypes
import functools
import logging
from types import ModuleType

log = logging.getLogger(__name__)


def _preload_libusb() -> None:
    try:
        import libusb_package
    except ImportError:
        return
    path = libusb_package.get_library_path()
    if path is None:
        log.debug("libusb-package ships no library for this platform")
        return
    ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


@functools.cache
def import_open3d() -> ModuleType:
    """Import and return open3d, preloading the bundled libusb first."""
    _preload_libusb()
    import open3d

    open3d.utility.set_verbosity_level(open3d.utility.VerbosityLevel.Error)
    return open3d
