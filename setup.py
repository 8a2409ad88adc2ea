"""Only for the start-up hook: metadata and dependencies are in setup.cfg."""

import os

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithStartupHook(build_py):
    """
    Put ``sb3_dsac_zoo.pth`` at the root of the wheel (site-packages), as pytest-cov does. An editable
    install (``pip install -e``) builds its wheel from install's ``install_lib``, where ``build_lib`` is
    left out of it, so the hook goes there; setuptools warns and installs without it where that fails.
    """

    def run(self) -> None:
        super().run()
        root = self.get_finalized_command("install").install_lib if self.editable_mode else self.build_lib
        self.copy_file("sb3_dsac_zoo.pth", os.path.join(root, "sb3_dsac_zoo.pth"))


setup(cmdclass={"build_py": BuildPyWithStartupHook})
