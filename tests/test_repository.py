# The repository's promises: README's two commands, and .ci/run running the README's test command.
import re

from tests.conftest import REPOSITORY


def _quick_start_commands():
    readme = (REPOSITORY / "README.md").read_text()
    section = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(?:sh|bash)?\n(.*?)\n```", section, flags=re.S)


def test_readme_has_exactly_two_set_up_commands():
    commands = _quick_start_commands()
    assert len(commands) == 2, commands
    assert all("\n" not in command for command in commands)
    assert "python -m controller" in commands[0]
    assert "pytest" in commands[1]


def test_ci_runs_the_readme_test_command():
    ci = (REPOSITORY / ".ci" / "run").read_text().splitlines()
    assert _quick_start_commands()[1] in ci


def test_readme_shows_the_reports_table_and_plots():
    readme = (REPOSITORY / "README.md").read_text()
    summary = (REPOSITORY / "docs" / "results" / "summary.md").read_text()
    table = summary.split("## Results table", 1)[1].split("\n## ", 1)[0].strip()
    assert table in readme, "README's results table differs from docs/results/summary.md"
    images = re.findall(r"!\[[^\]]*\]\((docs/results/[^)]+\.png)\)", readme)
    assert len(images) >= 6
    for image in images:
        assert (REPOSITORY / image).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", image
