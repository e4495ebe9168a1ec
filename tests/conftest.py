# Fixtures of the whole suite: the paper's example and the grasp files in the repository, seeded random generators.
"""Test fixtures for the whole suite."""

from __future__ import annotations

import json
import os
import random
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

# CI (which sets CI=true) draws the same examples on every run, so it cannot fail
# by chance; local runs keep the default profile and draw new examples each time.
# A test's own @settings(...) still wins for the options it names.
settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True, database=None)
if "CI" in os.environ:
    settings.load_profile("ci")

REPOSITORY = Path(__file__).resolve().parent.parent
PACKAGED_PAPER_EXAMPLE = REPOSITORY / "controller" / "grasps" / "paper_example.json"
#: The test-only grasp files: stress/ holds the failures issue 20 reported (copied from the team's shared/grasps).
TEST_GRASPS = REPOSITORY / "tests" / "data" / "grasps"
#: The team's shared/ beside the clone, if there (GRASP_SHARED_DIR names another): it may add grasp files, no test needs it.
SHARED_GRASPS = Path(os.environ.get("GRASP_SHARED_DIR", REPOSITORY.parent / "shared")) / "grasps"


def own_copy(shared_file: Path) -> Path | None:
    """The repository's copy of a file of shared/grasps (the package's or the tests'), or None."""
    relative = shared_file.relative_to(SHARED_GRASPS)
    return next((root / relative for root in (PACKAGED_PAPER_EXAMPLE.parent, TEST_GRASPS) if (root / relative).exists()),
                None)


#: The files of shared/grasps the repository has no copy of: extra cases, none if shared/ is not there.
SHARED_ONLY = [path for path in sorted(SHARED_GRASPS.rglob("*.json")) if own_copy(path) is None]
#: The stress grasps: the repository's and any shared/ adds.
STRESS_FILES = sorted([*(TEST_GRASPS / "stress").glob("*.json"), *(p for p in SHARED_ONLY if p.parent.name == "stress")])
#: Every grasp file of the repository (its stress cases too) and any shared/ adds, as parameters.
GRASP_FILES = [pytest.param(path, id="/".join(path.parts[-3:])) for path in sorted(
    [*PACKAGED_PAPER_EXAMPLE.parent.glob("*.json"), REPOSITORY / "firmware_sim" / "scenarios" / "paper_example.json",
     *TEST_GRASPS.rglob("*.json"), *SHARED_ONLY])]


#: The longest test, first: under ``pytest -n 2 --dist worksteal`` (the README's command) it runs on one worker
#: from the start while the other worker, and then both, take the rest.
LONGEST_FIRST = "tests/test_vcan_vm.py"


def pytest_collection_modifyitems(config, items):
    """The VM's system tests (minutes) move to the front of the run."""
    items.sort(key=lambda item: not item.nodeid.startswith(LONGEST_FIRST))


@pytest.fixture(autouse=True)
def _seed_generators():
    """Every test starts from the same global random state."""
    random.seed(1234)
    np.random.seed(1234)


@pytest.fixture(scope="session")
def paper_path() -> Path:
    """The paper's example as the package ships it."""
    return PACKAGED_PAPER_EXAMPLE


@pytest.fixture(scope="session")
def paper_data(paper_path) -> dict:
    return json.loads(paper_path.read_text())


@pytest.fixture(scope="session")
def paper(paper_path):
    from controller.optim import load_grasp

    return load_grasp(paper_path)


@pytest.fixture(scope="session")
def paper_geometries(paper) -> dict:
    """The paper's contacts as the CONTACT_GEOMETRY messages of nodes 1..4."""
    from hand_protocol import ContactGeometry

    return {index + 1: ContactGeometry(index + 1, 0, tuple(c.position), tuple(c.normal), tuple(c.tangent1), c.mu,
                                       bool(c.normal @ np.cross(c.tangent1, c.tangent2) < 0))
            for index, c in enumerate(paper.contacts)}
