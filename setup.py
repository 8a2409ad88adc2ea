"""Only for the start-up hook: metadata and dependencies are in setup.cfg."""

import os

from setuptools import setup
from setuptools.command.build_py import build_py


class BuildPyWithStartupHook(build_py):
    """Put ``sb3_dsac_zoo.pth`` at the root of the wheel (site-packages), as pytest-cov does."""

    def run(self) -> None:
        super().run()
        self.copy_file("sb3_dsac_zoo.pth", os.path.join(self.build_lib, "sb3_dsac_zoo.pth"))


setup(cmdclass={"build_py": BuildPyWithStartupHook})
