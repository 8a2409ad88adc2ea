"""``python -m sb3_dsac``: a seeded run prints the same return twice; bad arguments are usage errors naming the flag."""

import subprocess
import sys

import pytest

from sb3_dsac.__main__ import main


def test_a_seeded_run_prints_the_same_return_twice(capsys, tmp_path):
    args = ["--timesteps", "150", "--eval-episodes", "2", "--seed", "3"]
    main([*args, "--save", str(tmp_path / "model")])
    first = capsys.readouterr().out.strip().splitlines()[-1]
    main(args)
    assert capsys.readouterr().out.strip().splitlines()[-1] == first  # the evaluation env was unseeded before
    assert first.startswith("Pendulum-v1: evaluation return ") and first.endswith(" over 2 episodes")
    assert (tmp_path / "model.zip").is_file()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--timesteps", "-5"], "argument --timesteps: must be > 0, got -5"),
        (["--timesteps", "1.5"], "argument --timesteps: invalid int value: '1.5'"),
        (["--eval-episodes", "0"], "argument --eval-episodes: must be > 0, got 0"),
        (["--threads", "-1"], "argument --threads: must be > 0, got -1"),
        (["--learning-rate", "-1"], "argument --learning-rate: must be finite and > 0, got -1"),
        (["--learning-rate", "inf"], "argument --learning-rate: must be finite and > 0, got inf"),
        (["--learning-rate", "nan"], "argument --learning-rate: must be finite and > 0, got nan"),
        (["--seed", "-1"], "argument --seed: must be in [0, 4294967294], got -1"),
        (["--seed", "4294967295"], "argument --seed: must be in [0, 4294967294], got 4294967295"),
        (["--seed", "x"], "argument --seed: invalid seed value: 'x'"),
        (["--env", "NoSuchEnv-v0"], "argument --env: Environment `NoSuchEnv` doesn't exist."),
        (["--env", "CartPole-v1"], "argument --env: CartPole-v1: DSAC needs a continuous action space"),
    ],
)
def test_bad_arguments_are_usage_errors_that_name_the_flag(capsys, argv, message):
    with pytest.raises(SystemExit) as exit_info:
        main(["--timesteps", "10", *argv])  # the last --timesteps counts
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: python -m sb3_dsac") and message in err and "Traceback" not in err


def test_the_module_runs_as_a_script():
    result = subprocess.run([sys.executable, "-m", "sb3_dsac", "--help"], capture_output=True, text=True, check=True)
    assert result.stdout.startswith("usage: python -m sb3_dsac") and "--timesteps" in result.stdout
