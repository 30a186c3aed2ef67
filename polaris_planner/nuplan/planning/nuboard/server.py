"""nuBoard's web server, listening on loopback unless told otherwise.

The devkit's `NuBoard.run` leaves bokeh's address unset (every interface, IPv4 and IPv6) and accepts
websocket connections from any origin (`*`), so anyone who reaches the port reads the simulation
results. Here the address and the allowed origins are settings, 127.0.0.1 and the local names by
default; exposing nuBoard takes both, named explicitly (`host=0.0.0.0
'allowed_websocket_origins=[myhost:5006]'` on `nuplan_run_nuboard`).
"""

from __future__ import annotations

import logging
import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Any, List, Optional, Sequence

import nuplan.planning.nuboard as devkit_nuboard
from bokeh.application import Application
from bokeh.application.handlers import FunctionHandler
from bokeh.server.server import Server
from nuplan.planning.nuboard.nuboard import NuBoard
from nuplan.planning.training.callbacks.profile_callback import ProfileCallback
from omegaconf import DictConfig
from tornado.ioloop import IOLoop
from tornado.web import StaticFileHandler

logger = logging.getLogger(__name__)

LOOPBACK = "127.0.0.1"
DEFAULT_PORT = 5006  # the devkit's port_number
RESOURCE_PATH = Path(devkit_nuboard.__file__).resolve().parent / "resource"  # nuBoard's static files
PROFILER_NAME = "nuboard"


@dataclass(frozen=True)
class NuBoardServerSettings:
    """Where nuBoard listens and which pages may open its websocket."""

    host: str = LOOPBACK  # address to bind: 0.0.0.0 (every IPv4 interface) or one interface's address exposes it
    port: int = DEFAULT_PORT
    allowed_websocket_origins: Optional[Sequence[str]] = None  # host[:port] entries; None: the local names

    def websocket_origins(self) -> List[str]:
        """The allowed origins: the given ones, else localhost and 127.0.0.1 on the port."""
        if self.allowed_websocket_origins:
            return [str(origin) for origin in self.allowed_websocket_origins]
        return [f"localhost:{self.port}", f"{LOOPBACK}:{self.port}"]

    @classmethod
    def from_config(cls, cfg: DictConfig) -> NuBoardServerSettings:
        """From a nuBoard config: `port_number`, and `host`, `allowed_websocket_origins` where set."""
        origins = cfg.get("allowed_websocket_origins")
        return cls(
            host=str(cfg.get("host") or LOOPBACK),
            port=int(cfg.port_number),
            allowed_websocket_origins=tuple(origins) if origins else None,
        )


def build_server(application: Application, settings: NuBoardServerSettings, io_loop: Optional[IOLoop] = None) -> Server:
    """A bokeh server for `application` (bound at once, started by the caller) with nuBoard's resources."""
    return Server(
        {"/": application},
        io_loop=io_loop,
        address=settings.host,
        port=settings.port,
        allow_websocket_origin=settings.websocket_origins(),
        extra_patterns=[(r"/resource/(.*)", StaticFileHandler, {"path": str(RESOURCE_PATH)})],
    )


def stop_on_signals(io_loop: IOLoop) -> None:
    """Stop `io_loop` on SIGINT and SIGTERM, so that what follows it (the profile) still runs."""

    def stop(_signal: int, _frame: Any) -> None:
        io_loop.add_callback_from_signal(io_loop.stop)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)


def serve(nuboard: NuBoard, settings: NuBoardServerSettings, profiler_path: Optional[Path] = None) -> None:
    """Serve `nuboard`'s pages until interrupted, profiling into `profiler_path` when given."""
    io_loop = IOLoop.current()
    server = build_server(Application(FunctionHandler(nuboard.main_page)), settings, io_loop)
    profiler = ProfileCallback(output_dir=profiler_path) if profiler_path is not None else None
    if profiler is not None:
        stop_on_signals(io_loop)
        profiler.start_profiler(PROFILER_NAME)
    server.start()
    logger.info("nuBoard on http://%s:%d/ (websocket origins %s)", settings.host, server.port, settings.websocket_origins())
    io_loop.add_callback(server.show, "/")
    try:
        io_loop.start()
    except RuntimeError as error:  # an already running loop, e.g. in a notebook
        logger.warning("%s", error)
    finally:
        if profiler is not None:
            profiler.save_profiler(PROFILER_NAME)
