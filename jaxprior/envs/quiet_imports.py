"""Imports of MuJoCo MJX and Brax without the lines they print.

mujoco >= 3.3 prints ``Failed to import warp: ...`` and ``Failed to import mujoco_warp: ...`` on stdout the
first time ``mujoco.mjx`` is imported on a machine without NVIDIA Warp, an optional GPU backend that
jaxprior never uses. Brax imports MJX, so every command that touched an MJX or Brax environment printed
both lines. :func:`quiet_import` imports a module with exactly those two lines taken out of its output
(anything else it prints is passed on) and with its import-time warnings silenced.
"""

import contextlib
import importlib
import io
import sys
import warnings
from types import ModuleType

_NOISE = ("Failed to import warp:", "Failed to import mujoco_warp:")


def quiet_import(name: str) -> ModuleType:
    """``importlib.import_module(name)``, minus the Warp notices; a module already imported is returned as is."""
    if name in sys.modules:
        return sys.modules[name]
    out = io.StringIO()
    with contextlib.redirect_stdout(out), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        module = importlib.import_module(name)
    for line in out.getvalue().splitlines():
        if not line.startswith(_NOISE):
            print(line)
    return module
