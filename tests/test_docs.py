"""
The documentation's Python examples run: every fenced ```` ```python ```` block of the README, the
DSAC module page and the guides is executed, so that a renamed argument breaks a test, not a reader.

Each block runs on its own in a fresh namespace and a temporary folder, with every ``learn()`` cut to
``BUDGET`` env steps. A block that is not meant to run (a fragment, a long job) is written as a MyST
directive, ```` ```{code-block} python ````, which renders the same and is not collected here.
"""

import re
from pathlib import Path

import pytest
from stable_baselines3.common.off_policy_algorithm import OffPolicyAlgorithm

ROOT = Path(__file__).resolve().parent.parent
PAGES = [ROOT / "README.md", ROOT / "docs" / "index.md", ROOT / "docs" / "modules" / "dsac.md"]
PAGES += sorted((ROOT / "docs" / "guide").glob("*.md"))
#: Env steps of each ``learn()`` call in an example
BUDGET = 200

FENCE = re.compile(r"^```python\n(.*?)^```$", re.DOTALL | re.MULTILINE)


def python_blocks() -> list:
    blocks = []
    for page in PAGES:
        text = page.read_text()
        for match in FENCE.finditer(text):
            line = text[: match.start()].count("\n") + 1
            name = f"{page.relative_to(ROOT)}:{line}"
            blocks.append(pytest.param(match.group(1), id=name))
    return blocks


def test_the_pages_have_examples():
    names = {param.id.split(":")[0] for param in python_blocks()}
    assert {"README.md", "docs/modules/dsac.md", "docs/guide/controllers.md"} <= names


@pytest.mark.parametrize("code", python_blocks())
def test_the_example_runs(code, tmp_path, monkeypatch):
    learn = OffPolicyAlgorithm.learn

    def short_learn(self, total_timesteps, *args, **kwargs):
        return learn(self, min(int(total_timesteps), BUDGET), *args, **kwargs)

    monkeypatch.setattr(OffPolicyAlgorithm, "learn", short_learn)
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "<example>", "exec"), {"__name__": "__example__"})
