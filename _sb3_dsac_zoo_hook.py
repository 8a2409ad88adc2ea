"""
Start-up hook of sb3-dsac (run by ``sb3_dsac_zoo.pth``): registers DSAC with rl-zoo3 when, and
only when, ``rl_zoo3`` is imported. Standard library only, so it costs nothing to other programs.
Set ``SB3_DSAC_NO_ZOO_REGISTRATION=1`` to switch it off (unset, empty or ``0``: on).
"""

import importlib.util
import os
import sys
import threading
import warnings
from importlib.abc import MetaPathFinder
from types import ModuleType


class _RegisterOnImport(MetaPathFinder):
    """
    Finds ``rl_zoo3`` with the other finders, then registers DSAC right after it has executed. It
    leaves ``sys.meta_path`` when ``rl_zoo3`` executes, not when it is only looked up
    (``importlib.util.find_spec("rl_zoo3")``, an "is it installed?" check, imports nothing).
    """

    def __init__(self) -> None:
        self._finding = threading.local()  # per thread: another thread's lookup is its own

    def find_spec(self, fullname, path=None, target=None):  # type: ignore[no-untyped-def]
        if fullname != "rl_zoo3" or getattr(self._finding, "active", False):
            return None
        self._finding.active = True  # the other finders' lookup below comes back here
        try:
            spec = importlib.util.find_spec(fullname)
        finally:
            self._finding.active = False
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        exec_module = spec.loader.exec_module

        def exec_and_register(module: ModuleType) -> None:
            if self in sys.meta_path:
                sys.meta_path.remove(self)  # once: rl_zoo3 is being imported
            exec_module(module)
            try:
                from sb3_dsac.zoo import register_rl_zoo3

                register_rl_zoo3()
            except Exception as error:  # never break rl-zoo3 for other algorithms
                warnings.warn(f"sb3-dsac could not register DSAC with rl-zoo3: {error!r}", stacklevel=2)

        spec.loader.exec_module = exec_and_register  # type: ignore[method-assign]
        return spec


def install() -> None:
    if os.environ.get("SB3_DSAC_NO_ZOO_REGISTRATION", "0") not in ("", "0") or "rl_zoo3" in sys.modules:
        return
    if not any(isinstance(finder, _RegisterOnImport) for finder in sys.meta_path):
        sys.meta_path.insert(0, _RegisterOnImport())


install()
