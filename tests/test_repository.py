# The repository's promises: README's two set-up commands, and .ci/run running the README's test command.
import re

from tests.conftest import REPOSITORY


def _quick_start_commands():
    readme = (REPOSITORY / "README.md").read_text()
    section = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(?:sh|bash)?\n(.*?)\n```", section, flags=re.S)


#: The main job, the demo on the embedded default bus, on a fresh machine.
DEMO_COMMAND = "python3 -m venv .venv && .venv/bin/pip install -q -e . && .venv/bin/python -m controller demo"
#: The tests; .ci/run runs the same line, so change both together.
TEST_COMMAND = "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && .venv/bin/python -m pytest -q"


def test_readme_has_exactly_the_two_set_up_commands():
    assert _quick_start_commands() == [DEMO_COMMAND, TEST_COMMAND]


def test_ci_runs_the_readme_test_command():
    ci = (REPOSITORY / ".ci" / "run").read_text().splitlines()
    assert _quick_start_commands()[1] in ci

