# The install hint of an optional extra: a wheel install is told the distribution's name, a source checkout `-e .`.
import json
import sys
from importlib.metadata import PathDistribution

import pytest

from hand_protocol import extras


def _distribution(folder, direct_url: dict | None) -> PathDistribution:
    """An installed distribution's .dist-info as pip writes it, with PEP 610's direct_url.json (None: absent)."""
    info = folder / "grasp_force_can-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: grasp-force-can\nVersion: 0.1.0\n")
    if direct_url is not None:
        (info / "direct_url.json").write_text(json.dumps(direct_url))
    return PathDistribution(info)


WHEEL = {"url": "file:///tmp/dist/grasp_force_can-0.1.0-py3-none-any.whl", "archive_info": {}}
EDITABLE = {"url": "file:///home/user/grasp-force-can", "dir_info": {"editable": True}}
LOCAL_FOLDER = {"url": "file:///home/user/grasp-force-can", "dir_info": {}}  # pip install . (not editable)


@pytest.mark.parametrize("direct_url,checkout", [(WHEEL, False), (None, False), (LOCAL_FOLDER, False),
                                                 (EDITABLE, True)])
def test_only_an_editable_install_counts_as_a_source_checkout(tmp_path, direct_url, checkout):
    site = tmp_path / "site-packages"
    assert extras.source_checkout(_distribution(site, direct_url), site) is checkout


def test_packages_beside_a_pyproject_are_a_checkout_installed_or_not(tmp_path):
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'grasp-force-can'\n")
    assert extras.source_checkout(None, tmp_path)
    assert extras.source_checkout(_distribution(tmp_path / "site", WHEEL), tmp_path)


def test_a_wheel_install_is_told_the_distribution_and_the_extra(tmp_path, monkeypatch):
    site = tmp_path / "site-packages"
    monkeypatch.setattr(extras, "installed_distribution", lambda: _distribution(site, WHEEL))
    monkeypatch.setattr(extras, "PACKAGES_FOLDER", site)
    assert extras.install_hint("report") == "pip install 'grasp-force-can[report]'"


def test_this_checkout_is_told_an_editable_install_of_itself(monkeypatch, tmp_path):
    monkeypatch.chdir(extras.PACKAGES_FOLDER)
    assert extras.install_hint("plots") == "pip install -e '.[plots]'"
    monkeypatch.chdir(tmp_path)  # elsewhere, the clone is named by its path
    assert extras.install_hint("serial") == f"pip install -e '{extras.PACKAGES_FOLDER}[serial]'"


def test_a_missing_module_of_an_extra_is_named_with_the_hint(monkeypatch):
    monkeypatch.setitem(sys.modules, "cvxpy", None)  # found by neither import nor find_spec
    assert extras.missing_extra("bench solver", "bench", ("cvxpy", "numpy")) == \
        "bench solver needs cvxpy (the [bench] extra): pip install -e '.[bench]'"
    assert extras.missing_extra("bench solver", "bench", ("numpy",)) is None
