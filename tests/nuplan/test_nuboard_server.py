"""nuBoard's server listens on loopback by default and is exposed only when host and origins say so.

The test only connects to loopback: what the server bound (its listening sockets) shows that no other
address serves it, without sending traffic to any other address."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from tests.nuplan.conftest import DEVKIT_REASON

pytest.importorskip("nuplan", reason=DEVKIT_REASON)
psutil = pytest.importorskip("psutil", reason="psutil (a devkit requirement) lists the sockets this process listens on")

from bokeh.application import Application  # noqa: E402
from tornado.ioloop import IOLoop  # noqa: E402

from polaris_planner.nuplan.planning.nuboard.server import LOOPBACK, NuBoardServerSettings, build_server  # noqa: E402
from polaris_planner.nuplan.script.launcher import NUBOARD, build_overrides  # noqa: E402


def _free_loopback_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind((LOOPBACK, 0))
        return probe.getsockname()[1]


def _listening(port: int):
    return {
        connection.laddr.ip
        for connection in psutil.Process().net_connections(kind="inet")
        if connection.status == psutil.CONN_LISTEN and connection.laddr.port == port
    }


def test_the_default_server_listens_on_loopback_only():
    settings = NuBoardServerSettings(port=_free_loopback_port())
    io_loop = IOLoop()  # its own loop: nothing runs it, the sockets are bound when the server is built
    server = build_server(Application(), settings, io_loop)
    try:
        assert server.port == settings.port
        assert _listening(server.port) == {LOOPBACK}
        with socket.create_connection((LOOPBACK, server.port), timeout=2):
            pass  # the kernel accepts on loopback; the listening set above shows no other address is bound
    finally:
        server.stop()
        io_loop.close(all_fds=True)
    assert _listening(settings.port) == set()  # and it stopped


def test_websocket_origins_are_the_local_names_unless_given():
    assert NuBoardServerSettings(port=5010).websocket_origins() == ["localhost:5010", "127.0.0.1:5010"]
    exposed = NuBoardServerSettings(host="0.0.0.0", port=5010, allowed_websocket_origins=("box.example:5010",))
    assert exposed.websocket_origins() == ["box.example:5010"]


def _compose_nuboard(*overrides: str):
    """The devkit's default_nuboard with the overrides nuplan_run_nuboard passes."""
    import nuplan.planning.script as devkit_script
    from hydra import compose, initialize_config_dir

    config_dir = Path(devkit_script.__file__).parent / "config" / "nuboard"
    with initialize_config_dir(config_dir=str(config_dir), version_base=None):
        return compose(config_name="default_nuboard", overrides=build_overrides(list(overrides), NUBOARD, False))


def test_nuplan_run_nuboard_serves_on_loopback_unless_exposed_explicitly():
    default = NuBoardServerSettings.from_config(_compose_nuboard("port_number=5011"))
    assert (default.host, default.port, default.websocket_origins()) == (
        LOOPBACK, 5011, ["localhost:5011", "127.0.0.1:5011"],
    )
    exposed = NuBoardServerSettings.from_config(
        _compose_nuboard("host=0.0.0.0", "allowed_websocket_origins=[box.example:5006]")
    )
    assert (exposed.host, exposed.websocket_origins()) == ("0.0.0.0", ["box.example:5006"])
