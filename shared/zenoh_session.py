"""The one place that builds a Zenoh config from a file, the environment and flags.

Precedence, lowest to highest: Zenoh defaults, the JSON5 file (``--zenoh`` or
``UWBCARTO_ZENOH_CONFIG``), then explicit overrides (mode, endpoints,
scouting). Tests and the loopback demo pass explicit endpoints and turn
scouting off so nothing leaves the machine.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, Literal

import msgspec

from shared.errors import ConfigError

if TYPE_CHECKING:  # zenoh is an optional (edge/companion) dependency
    import zenoh

ENV_CONFIG = "UWBCARTO_ZENOH_CONFIG"
"""Environment variable naming a Zenoh JSON5 config file."""


class ZenohOptions(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """How to open a Zenoh session.

    Attributes:
        config_file: JSON5 Zenoh config file, or None.
        mode: ``peer``, ``client`` or ``router``; None keeps the file's (or default) mode.
        connect: Endpoints to connect to (e.g. ``tcp/127.0.0.1:7447``).
        listen: Endpoints to listen on.
        scouting: Enable multicast scouting; None keeps the file's setting.
    """

    config_file: str | None = None
    mode: Literal["peer", "client", "router"] | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    scouting: bool | None = None


def options_from_env(
    config_file: str | None = None,
    connect: tuple[str, ...] = (),
    listen: tuple[str, ...] = (),
    mode: Literal["peer", "client", "router"] | None = None,
    scouting: bool | None = None,
) -> ZenohOptions:
    """Merge CLI values with the environment (``UWBCARTO_ZENOH_CONFIG``)."""
    return ZenohOptions(
        config_file=config_file or os.environ.get(ENV_CONFIG) or None,
        mode=mode,
        connect=connect,
        listen=listen,
        scouting=scouting,
    )


def build_config(opts: ZenohOptions) -> zenoh.Config:
    """Build a ``zenoh.Config`` from the options.

    Raises:
        ConfigError: the file is missing or Zenoh rejects a value.
    """
    import zenoh

    try:
        if opts.config_file:
            path = Path(opts.config_file)
            if not path.is_file():
                raise ConfigError(f"{path}: Zenoh config file not found")
            conf = zenoh.Config.from_file(str(path))
        else:
            conf = zenoh.Config()
        if opts.mode is not None:
            conf.insert_json5("mode", json.dumps(opts.mode))
        if opts.connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(opts.connect)))
        if opts.listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(opts.listen)))
        if opts.scouting is not None:
            conf.insert_json5("scouting/multicast/enabled", json.dumps(opts.scouting))
            conf.insert_json5("scouting/gossip/enabled", json.dumps(opts.scouting))
    except ConfigError:
        raise
    except Exception as err:  # zenoh raises ZError for bad values
        raise ConfigError(f"invalid Zenoh configuration: {err}") from err
    return conf


def open_session(opts: ZenohOptions) -> zenoh.Session:
    """Open a Zenoh session with these options.

    Raises:
        ConfigError: the config is invalid or the session cannot be opened.
    """
    import zenoh

    conf = build_config(opts)
    try:
        return zenoh.open(conf)
    except Exception as err:
        raise ConfigError(f"cannot open Zenoh session: {err}") from err
