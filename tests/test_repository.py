# The repository's promises: README's two set-up commands, .ci/run running the README's test command, tests that need nothing beside the clone.
import os
import re
import shutil
import subprocess
import sys

import pytest

from tests.conftest import REPOSITORY, STRESS_FILES


def _quick_start_commands():
    readme = (REPOSITORY / "README.md").read_text()
    section = readme.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```(?:sh|bash)?\n(.*?)\n```", section, flags=re.S)


#: The main job, the demo on the embedded default bus, on a fresh machine.
DEMO_COMMAND = "python3 -m venv .venv && .venv/bin/pip install -q -e . && .venv/bin/python -m controller demo"
#: The tests; .ci/run runs the same line, so change both together.
TEST_COMMAND = "python3 -m venv .venv && .venv/bin/pip install -q -e '.[test]' && .venv/bin/python -m pytest -q -n 2 --dist worksteal"


def test_readme_has_exactly_the_two_set_up_commands():
    assert _quick_start_commands() == [DEMO_COMMAND, TEST_COMMAND]


def test_ci_runs_the_readme_test_command():
    ci = (REPOSITORY / ".ci" / "run").read_text().splitlines()
    assert _quick_start_commands()[1] in ci


#: Tests that read the paper example (hand_protocol's geometry pages, the grasp loader) and every stress grasp file.
STANDALONE_SUBSET = ["tests/hand_protocol/test_codec.py", "tests/controller/test_grasp.py",
                     "tests/firmware_sim/test_scenario_keys.py"]


def _tracked_files() -> list[str]:
    """The files a fresh clone has (git's index), or a skip outside a git checkout (an unpacked sdist)."""
    try:
        top = subprocess.run(["git", "-C", str(REPOSITORY), "rev-parse", "--show-toplevel"],
                             capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip(f"{REPOSITORY} is not a git checkout")
    if os.path.realpath(top) != os.path.realpath(REPOSITORY):
        pytest.skip(f"{REPOSITORY} is a copy inside another checkout ({top})")
    listing = subprocess.run(["git", "-C", str(REPOSITORY), "ls-files", "-z"], capture_output=True, check=True).stdout
    return [name for name in listing.decode().split("\0") if name and (REPOSITORY / name).is_file()]


def test_the_tests_need_nothing_beside_the_clone(tmp_path):
    """A copy of the tracked files with no shared/ beside it runs the tests that use
    the paper example and the stress grasps, and they pass (none skipped but the
    comparison with shared/, which is not there)."""
    copy = tmp_path / "repo"
    for name in _tracked_files():
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPOSITORY / name, copy / name)
    environment = {key: value for key, value in os.environ.items() if key != "GRASP_SHARED_DIR"}
    environment["PYTHONPATH"] = str(copy)
    run = subprocess.run([sys.executable, "-m", "pytest", "-v", "-p", "no:cacheprovider", *STANDALONE_SUBSET],
                         cwd=copy, env=environment, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert f"rootdir: {copy}" in run.stdout
    assert "test_geometry_travels_in_four_pages_and_reassembles PASSED" in run.stdout
    for path in STRESS_FILES:
        if path.is_relative_to(REPOSITORY):
            assert f"test_every_grasp_file_has_only_known_keys[grasps/stress/{path.name}] PASSED" in run.stdout
    skipped = re.findall(r"^SKIPPED \[1\] tests/controller/test_grasp.py:\d+: (.*)$", run.stdout, flags=re.M)
    assert skipped == [f"no {tmp_path / 'shared' / 'grasps'}: nothing to agree with"]
    assert re.search(r"^=+ \d+ passed, 1 skipped in ", run.stdout, flags=re.M), run.stdout[-500:]
