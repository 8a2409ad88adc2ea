"""
rl-zoo3's ``train`` with DSAC registered: ``python -m sb3_dsac.train --algo dsac --env Pendulum-v1``.

Every rl-zoo3 ``train`` argument works. Use it where the start-up hook is not installed (an
editable install or a checkout on ``PYTHONPATH``); after ``pip install sb3-dsac[zoo]`` the bare
``python -m rl_zoo3.train --algo dsac`` works as well.
"""

from sb3_dsac.zoo import register_rl_zoo3


def main() -> None:
    register_rl_zoo3()
    from rl_zoo3.train import train

    train()


if __name__ == "__main__":
    main()
