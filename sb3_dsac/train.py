"""
rl-zoo3's commands with DSAC registered, where the start-up hook is not installed (a checkout on
``PYTHONPATH``) or is switched off::

    python -m sb3_dsac.train --algo dsac --env Pendulum-v1        # rl_zoo3.train
    python -m sb3_dsac.enjoy --algo dsac --env Pendulum-v1 -f logs  # rl_zoo3.enjoy
    python -m sb3_dsac.record_video --algo dsac --env Pendulum-v1 -f logs -n 200  # rl_zoo3.record_video

``record_video`` renders MuJoCo envs headless with ``MUJOCO_GL=egl``; classic-control envs such as
Pendulum-v1 render with pygame, which the ``zoo`` extra does not install (``pip install
"gymnasium[classic_control]"``).

Every argument of the rl-zoo3 command works; ``--algo`` defaults to ``dsac`` here. After ``pip install sb3-dsac[zoo]`` the bare
``python -m rl_zoo3.train --algo dsac`` (and ``enjoy``, ``record_video``) work as well.
"""

import runpy
import sys

from sb3_dsac.zoo import register_rl_zoo3

#: The rl-zoo3 commands that have a wrapper
COMMANDS = ("train", "enjoy", "record_video")


def run(command: str) -> None:
    """
    Register DSAC with rl-zoo3, then run ``python -m rl_zoo3.<command>`` on ``sys.argv``, with
    ``--algo dsac`` where it names no ``--algo`` (rl-zoo3's default is ppo).
    """
    if command not in COMMANDS:
        raise ValueError(f"command must be one of {COMMANDS}, got {command!r}")
    if not any(arg == "--algo" or arg.startswith("--algo=") for arg in sys.argv[1:]):
        sys.argv[1:1] = ["--algo", "dsac"]
    register_rl_zoo3()
    runpy.run_module(f"rl_zoo3.{command}", run_name="__main__", alter_sys=True)


def main() -> None:
    run("train")


if __name__ == "__main__":
    main()
