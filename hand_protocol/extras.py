# The pip command that installs an optional extra the way this project was installed.
"""For every command line's "needs X" line: a wheel install is told
``pip install 'grasp-force-can[report]'``, a source checkout (an editable
install, or the packages run from the repository) ``pip install -e '.[report]'``."""

from __future__ import annotations

import json
from importlib.metadata import Distribution, PackageNotFoundError, distribution
from importlib.util import find_spec
from pathlib import Path
from typing import Sequence

DISTRIBUTION = "grasp-force-can"
#: The folder that holds controller/, hand_protocol/ and firmware_sim/ (site-packages, or a checkout).
PACKAGES_FOLDER = Path(__file__).resolve().parent.parent


def installed_distribution() -> Distribution | None:
    """This project's installed distribution (None: run from a checkout never installed)."""
    try:
        return distribution(DISTRIBUTION)
    except PackageNotFoundError:  # run from a checkout that was never installed
        return None


def source_checkout(installed: Distribution | None, packages_folder: Path) -> bool:
    """True when ``installed`` is an editable install (its ``direct_url.json``
    says ``"dir_info": {"editable": true}``, PEP 610) or ``packages_folder``
    holds the project's pyproject.toml."""
    if (packages_folder / "pyproject.toml").is_file():
        return True
    text = installed.read_text("direct_url.json") if installed is not None else None
    try:
        direct_url = json.loads(text or "{}")
    except json.JSONDecodeError:
        return False
    dir_info = direct_url.get("dir_info") if isinstance(direct_url, dict) else None
    return isinstance(dir_info, dict) and dir_info.get("editable") is True


def install_hint(extra: str) -> str:
    """The pip command that installs the optional dependencies ``extra``
    (a name of pyproject.toml's [project.optional-dependencies]); a source
    checkout is named ``.`` from its own folder, else by its path."""
    if not source_checkout(installed_distribution(), PACKAGES_FOLDER):
        return f"pip install '{DISTRIBUTION}[{extra}]'"
    where = "." if Path.cwd().resolve() == PACKAGES_FOLDER else str(PACKAGES_FOLDER)
    return f"pip install -e '{where}[{extra}]'"


def missing_extra(purpose: str, extra: str, modules: Sequence[str]) -> str | None:
    """The one line for ``purpose`` (e.g. "demo --plots") when any of the
    top-level ``modules`` of ``extra`` is not installed, found without
    importing them; None when all are there."""
    missing = [name for name in modules if find_spec(name) is None]
    if not missing:
        return None
    return f"{purpose} needs {', '.join(missing)} (the [{extra}] extra): {install_hint(extra)}"
