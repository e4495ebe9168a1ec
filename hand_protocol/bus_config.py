# The CAN bus a command line opens: python-can's options, environment and config files, resolved once.
"""For ``python -m controller run|bench loop`` and ``python -m firmware_sim run|attack``.

The bus comes from, first to last: the command line (``-i/-c/-b``, ``--fd``,
``--data-bitrate``, ``--timing``, ``--bus-kwargs``), ``can.rc``, the
environment (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, JSON in
``CAN_CONFIG``), then python-can's config files (``[default]`` of
``~/can.conf``, ``/etc/can.conf``, ``~/.can``, ``~/.canrc`` on Linux), all
merged by python-can's own ``can.util.load_config``, key by key. When none
names an interface, the command's default applies: SocketCAN ``vcan0`` (on
the channel named, if one is). ``udp_multicast`` is refused whatever names
it: its frames leave this machine.
"""

from __future__ import annotations

import argparse
import configparser
import contextlib
import ctypes.util
import errno
import json
import logging
import logging.handlers
import os
import socket
from dataclasses import dataclass
from datetime import datetime, timezone
from importlib.metadata import PackageNotFoundError, version
from typing import Iterator

import can
import can.util

from .extras import DISTRIBUTION, install_hint

#: The bus of a command line that names none.
DEFAULT_BUS = {"interface": "socketcan", "channel": "vcan0"}
#: The namespace keys python-can's ``add_bus_arguments`` fills (``bus_kwargs`` is merged in last).
OPTION_KEYS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "timing")
#: Interfaces never opened, and why.
REFUSED_INTERFACES = {"udp_multicast": "its frames travel as UDP multicast datagrams on the network, so they leave "
                                       "this machine; use socketcan (vcan0) or virtual (in one process)"}
#: python-can interfaces whose backend needs a package, and grasp-force-can's extra that installs it.
INTERFACE_EXTRAS = {"slcan": "serial", "serial": "serial", "seeedstudio": "serial", "robotell": "serial",
                    "gs_usb": "gs-usb"}
#: Interfaces that need a vendor's driver library, not a pip package: the library's name, where it comes from.
VENDOR_LIBRARIES = {"pcan": ("pcanbasic", "PEAK-System's PCAN-Basic library (libpcanbasic), from PEAK's driver "
                                          "package for this system; pip cannot install it"),
                    "kvaser": ("canlib", "Kvaser's CANlib (libcanlib), from Kvaser's linuxcan driver package; pip "
                                         "cannot install it")}
VCAN_HELP = ("SocketCAN vcan0 does not exist. Create it with\n"
             "    sudo modprobe vcan && sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0\n"
             "or name a bus (-i/-c, e.g. -i pcan -c PCAN_USBBUS1, or python-can's ~/.canrc, CAN_INTERFACE). "
             "`python -m controller demo` needs no CAN at all.")
NO_SOCKETCAN_HINT = ("this kernel has no SocketCAN (CONFIG_CAN); use scripts/vcan-vm, another interface, "
                     "or `python -m controller demo`")


class BusConfigError(ValueError):
    """The bus options or python-can's configuration cannot give a bus (one line)."""


class BusOpenError(Exception):
    """The bus would not open (one line: interface, channel, reason, what to do)."""


def _config_files() -> str:
    """The python-can config files that exist here, or the list it reads."""
    present = [path for path in can.util.CONFIG_FILES if os.path.isfile(os.path.expanduser(path))]
    return f"config file {', '.join(present or can.util.CONFIG_FILES)}"


@dataclass(frozen=True)
class BusChoice:
    """The resolved bus: ``config`` is ``can.Bus``'s keyword arguments
    (interface, channel, bitrate in bit/s, ...); ``source`` says where the
    interface came from (``command line``, ``environment``, ``config file
    ~/.canrc``, ``default``)."""

    config: dict
    source: str

    @property
    def interface(self) -> str:
        return self.config["interface"]

    @property
    def channel(self):
        """The channel named (None: the interface's own default)."""
        return self.config.get("channel")

    @property
    def fd(self) -> bool:
        return bool(self.config.get("fd", False))

    def describe(self) -> str:
        """``virtual channel 'grasp' (from the command line)``, ``socketcan channel 'vcan0' (the default)``."""
        channel = "(its default channel)" if self.channel is None else f"channel {self.channel!r}"
        source = "the default" if self.source == "default" else f"from the {self.source}"
        return f"{self.interface} {channel} ({source})"

    def summary(self) -> dict:
        """The bus of a run's report: interface, channel, bitrate and
        data_bitrate in bit/s (None: not set by this run, the adapter's own),
        fd."""
        fd = {"data_bitrate": self.config.get("data_bitrate")} if self.fd else {}
        return {"interface": self.interface, "channel": self.channel, "bitrate": self.config.get("bitrate"),
                "fd": self.fd, **fd}

    def open(self) -> can.BusABC:
        """The bus, as python-can's ``create_bus_from_namespace`` opens it
        (``single_handle``); BusOpenError with one line if it will not open."""
        with _held_can_logs() as held:
            try:
                bus = can.Bus(**{"single_handle": True, **self.config})
            except Exception as error:  # python-can's backends raise anything: OSError, NameError, ...
                raise BusOpenError(_open_failure(self, error)) from error
        for record in held:  # opened: its warnings (a missing optional module) stand
            logging.getLogger(record.name).handle(record)
        return bus


def given_options(namespace: argparse.Namespace) -> dict:
    """The bus options on the command line (python-can leaves those not given
    out of the namespace), ``--bus-kwargs`` merged in last as python-can does."""
    given = {key: getattr(namespace, key) for key in OPTION_KEYS if getattr(namespace, key, None) is not None}
    return given | (getattr(namespace, "bus_kwargs", None) or {})


#: The environment variable of a key (python-can's ``load_environment_config``); any other key: JSON in CAN_CONFIG.
ENVIRONMENT_VARIABLES = {"interface": "CAN_INTERFACE", "channel": "CAN_CHANNEL", "bitrate": "CAN_BITRATE"}


def _sources(given: dict) -> list[tuple[str, dict]]:
    """python-can's configuration sources in ``load_config``'s order, named;
    BusConfigError for CAN_CONFIG that is not a JSON object, or a config
    file that is not an INI file."""
    try:
        environment = can.util.load_environment_config()
    except json.JSONDecodeError as error:
        raise BusConfigError(f"environment CAN_CONFIG: not JSON ({error})") from None
    if not isinstance(environment, dict):
        raise BusConfigError(f"environment CAN_CONFIG: must be a JSON object, got {os.environ['CAN_CONFIG']!r}")
    try:
        files = can.util.load_file_config()
    except configparser.Error as error:
        raise BusConfigError(f"{_config_files()}: {'; '.join(str(error).splitlines())}") from None
    return [("command line", given), ("can.rc", can.rc), ("environment", environment), (_config_files(), files)]


def _origin(sources: list[tuple[str, dict]], key: str) -> str | None:
    """The first source that sets ``key`` (``bustype`` is python-can's old
    name of ``interface``), an environment variable by its name."""
    names = (key, "bustype") if key == "interface" else (key,)
    label = next((label for label, source in sources if any(source.get(name) not in (None, "") for name in names)),
                 None)
    if label == "environment":
        variable = ENVIRONMENT_VARIABLES.get(key)
        return f"environment {variable if variable and os.environ.get(variable) else 'CAN_CONFIG'}"
    return label


def resolve_bus(namespace: argparse.Namespace, default: dict | None = DEFAULT_BUS) -> BusChoice | None:
    """The bus a command line names, merged with python-can's configuration;
    when no source names an interface, ``default``'s (with its channel unless
    one is named), or None when ``default`` is None. BusConfigError for a bad
    value, an unknown or refused interface."""
    given = given_options(namespace)
    sources = _sources(given)
    origin = _origin(sources, "interface")
    if origin is None:
        if default is None:
            return None
        given = {"interface": default["interface"], **given}
    try:
        config = can.util.load_config(config=given)
    except can.CanInterfaceNotImplementedError as error:  # an interface python-can does not know
        raise BusConfigError(f"{origin}: {error}; python-can knows "
                             f"{', '.join(sorted(can.VALID_INTERFACES - REFUSED_INTERFACES.keys()))}") from None
    except (ValueError, TypeError) as error:  # python-can's checks: a bad port or state
        raise BusConfigError(f"python-can configuration: {error}") from None
    if origin is None and config.get("channel") is None:
        config["channel"] = default["channel"]
    for key in ("bitrate", "data_bitrate"):
        value = config.get(key)
        if value is not None and (not isinstance(value, int) or isinstance(value, bool) or value <= 0):
            raise BusConfigError(f"{key} {value!r} from the {_origin(sources, key)}: must be a whole number > 0, "
                                 "bit/s")
    if config["interface"] in REFUSED_INTERFACES:
        raise BusConfigError(f"interface {config['interface']} (from the {origin}) refused: "
                             f"{REFUSED_INTERFACES[config['interface']]}")
    return BusChoice(config, origin or "default")


def vcan_missing(choice: BusChoice) -> bool:
    """True when the default SocketCAN vcan0 is the bus and this kernel has none."""
    return (choice.source == "default" and all(choice.config.get(key) == value for key, value in DEFAULT_BUS.items())
            and not os.path.exists("/sys/class/net/vcan0"))


@contextlib.contextmanager
def _held_can_logs() -> Iterator[list[logging.LogRecord]]:
    """python-can's log records while a bus opens, held back: a backend
    that cannot load logs a warning before it raises, and the failure's one
    line says it all."""
    logger, handler = logging.getLogger("can"), logging.handlers.BufferingHandler(capacity=1 << 20)
    propagate, logger.propagate = logger.propagate, False
    logger.addHandler(handler)
    try:
        yield handler.buffer
    finally:
        logger.removeHandler(handler)
        logger.propagate = propagate


def _causes(error: BaseException) -> list[BaseException]:
    """``error`` and the errors it came from."""
    chain = [error]
    while len(chain) < 8 and (cause := chain[-1].__cause__ or chain[-1].__context__) is not None:
        chain.append(cause)
    return chain


def _missing_software(choice: BusChoice, causes: list[BaseException]) -> str | None:
    """What to install when the backend lacks a module or library, else None."""
    extra = INTERFACE_EXTRAS.get(choice.interface)
    if extra and any(isinstance(cause, (ImportError, can.CanInterfaceNotImplementedError)) for cause in causes):
        return f"the {choice.interface} interface needs the [{extra}] extra: {install_hint(extra)}"
    library = VENDOR_LIBRARIES.get(choice.interface)
    if library and ctypes.util.find_library(library[0]) is None:
        return f"the {choice.interface} interface needs {library[1]}"
    return None


def _open_failure(choice: BusChoice, error: BaseException) -> str:
    """One line for a bus that would not open: interface, channel, reason, what to do."""
    causes = _causes(error)
    reason = str(error).rstrip(".") or type(error).__name__
    line = f"cannot open CAN interface {choice.describe()}: {reason}"
    if (missing := _missing_software(choice, causes)) is not None:
        return f"{line}; {missing}"
    if any(isinstance(cause, OSError) and cause.errno == errno.EAFNOSUPPORT for cause in causes):
        return f"{line}; {NO_SOCKETCAN_HINT}"
    return line


def package_version() -> str | None:
    """grasp-force-can's installed version (None when run from a clone never installed)."""
    try:
        return version(DISTRIBUTION)
    except PackageNotFoundError:
        return None


def run_identity(bus: dict) -> dict:
    """The fields that tell two runs apart: the bus (:meth:`BusChoice.summary`),
    the start time (ISO 8601, UTC), the host name and grasp-force-can's version."""
    return {"bus": bus, "started_utc": datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
            "host": socket.gethostname(), "version": package_version()}
