"""``python -m sb3_dsac.record_video``: rl-zoo3's ``record_video`` with DSAC registered (see :mod:`sb3_dsac.train`)."""

from sb3_dsac.train import run

if __name__ == "__main__":
    run("record_video")
