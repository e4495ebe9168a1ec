# The pip command that adds one of grasp-force-can's extras, as this copy was installed.
"""``install_hint("serial")`` is ``pip install 'grasp-force-can[serial]'`` for
an install from a wheel, and ``pip install -e '.[serial]'`` in a source
checkout (an editable install, or the packages run from the clone)."""

from __future__ import annotations

import json
from importlib.metadata import PackageNotFoundError, distribution
from pathlib import Path

DISTRIBUTION = "grasp-force-can"
#: The folder that holds the packages: the clone's root in a source checkout, site-packages for a wheel.
PACKAGES_ROOT = Path(__file__).resolve().parent.parent


def _editable() -> bool:
    """True when pip recorded the install as editable (``direct_url.json``)."""
    try:
        text = distribution(DISTRIBUTION).read_text("direct_url.json")
    except PackageNotFoundError:
        return False
    try:
        return bool(text and json.loads(text).get("dir_info", {}).get("editable"))
    except ValueError:  # not JSON: pip did not write it
        return False


def source_checkout() -> Path | None:
    """The clone these packages run from (its pyproject.toml beside them), or None for a wheel install."""
    if (PACKAGES_ROOT / "pyproject.toml").is_file() or _editable():
        return PACKAGES_ROOT
    return None


def install_hint(extra: str) -> str:
    """The pip command that installs ``extra`` into this installation; in a
    source checkout the clone is named ``.`` when it is the current folder."""
    root = source_checkout()
    if root is None:
        return f"pip install '{DISTRIBUTION}[{extra}]'"
    where = "." if Path.cwd().resolve() == root else str(root)
    return f"pip install -e '{where}[{extra}]'"
