"""
The source distribution builds a wheel, and both install into a fresh venv where rl-zoo3 runs ``--algo dsac``;
so does an editable install of the checkout.
"""

import os
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
#: What an install of sb3-dsac puts in site-packages (editable or not)
OURS = ("sb3_dsac", "_sb3_dsac_zoo_hook", "__editable__.sb3_dsac", "__editable___sb3_dsac")


def run(command: list[str], **kwargs) -> str:
    result = subprocess.run(command, capture_output=True, text=True, timeout=900, **kwargs)
    assert result.returncode == 0, (command, result.stdout[-3000:], result.stderr[-3000:])
    return result.stdout + result.stderr


def fresh_venv_with(folder: Path, package: Path, editable: bool = False) -> Path:
    """
    A new venv with ``package`` installed (``pip install -e`` where ``editable``) in its own site-packages,
    and then the dependencies (torch, SB3, rl-zoo3, ...) of this interpreter appended through a plain path
    entry: a folder of links to this interpreter's site-packages without sb3-dsac's files. Such an entry
    does not run that folder's ``.pth`` files, so an sb3-dsac installed here (editable or not) stays
    invisible there; without the leaving out, a non-editable one here would come before the editable
    install's finder there (Python's path finder runs before the finders that installs add).
    """
    run([sys.executable, "-m", "venv", "--without-pip", str(folder)])
    python = folder / "bin" / "python"
    # An sdist is built in pip's isolated build env (setuptools from the package index)
    run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(python),
            "install",
            "--no-deps",
            *(["-e"] if editable else []),
            str(package),
        ]
    )
    site = run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"]).strip()
    dependencies = folder / "dependencies"
    dependencies.mkdir()
    for entry in Path(sysconfig.get_paths()["purelib"]).iterdir():
        if not entry.name.startswith(OURS):
            (dependencies / entry.name).symlink_to(entry)
    Path(site, "_dependencies.pth").write_text(f"{dependencies}\n")
    return python


#: The environment of the fresh venv's commands: no path into this checkout, DSAC's registration on
ENV = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "SB3_DSAC_NO_ZOO_REGISTRATION")}


def train_with_rl_zoo3(python: Path, folder: Path) -> str:
    """The bare rl-zoo3 command in the fresh venv, a tiny run into ``folder / "logs"``; its output."""
    train = ["-m", "rl_zoo3.train", "--algo", "dsac", "--env", "Pendulum-v1", "-n", "150", "--num-threads", "1"]
    tiny = ["-f", str(folder / "logs"), "-params", "learning_starts:50", "policy_kwargs:dict(net_arch=[16])"]
    output = run([str(python), *train, *tiny], cwd=folder, env=ENV)
    assert (folder / "logs" / "dsac" / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()
    return output


@pytest.fixture(scope="module")
def dist(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("dist")
    run([sys.executable, "-m", "build", "--outdir", str(folder), str(ROOT)])  # the wheel is built from the sdist
    return folder


@pytest.mark.parametrize("artifact", ["*.whl", "*.tar.gz"])
def test_a_fresh_venv_installs_the_package_and_runs_rl_zoo3_with_it(tmp_path, dist, artifact):
    (package,) = dist.glob(artifact)
    python = fresh_venv_with(tmp_path / "venv", package)
    where = run(
        [str(python), "-c", "import sb3_dsac, sb3_dsac.zoo; print(sb3_dsac.__file__, sb3_dsac.zoo.default_config_path())"],
        cwd=tmp_path,
        env=ENV,
    )
    assert str(tmp_path / "venv") in where and "site-packages/sb3_dsac/hyperparams/dsac.yml" in where
    # The bare rl-zoo3 command: the wheel's start-up hook registers DSAC
    assert "site-packages/sb3_dsac/hyperparams/dsac.yml" in train_with_rl_zoo3(python, tmp_path)


def test_an_editable_install_runs_rl_zoo3_with_dsac_from_the_checkout(tmp_path):
    """``pip install -e .`` puts the start-up hook in site-packages too: the bare command knows dsac."""
    python = fresh_venv_with(tmp_path / "venv", ROOT, editable=True)
    output = train_with_rl_zoo3(python, tmp_path)
    assert f"Loading hyperparameters from: {ROOT / 'hyperparams' / 'dsac.yml'}" in output
