"""``python -m sb3_dsac.enjoy``: rl-zoo3's ``enjoy`` with DSAC registered (see :mod:`sb3_dsac.train`)."""

from sb3_dsac.train import run

if __name__ == "__main__":
    run("enjoy")
