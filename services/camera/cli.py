"""Camera: the robot's RGB-D eyes (RealSense D4xx, any OpenCV source, or a folder of frames).

`ezreal run camera [--source realsense|opencv|folder] [--device DEV] [--folder DIR]` publishes
camera/rgb, camera/depth, camera/info and camera/rgb_jpeg as the simulator does (docs/camera.md).
"""

from __future__ import annotations

import argparse

from services.camera.config import SOURCES, CameraConfig, load_camera_config
from shared.config import ConfigError
from shared.runner import Node


def add_source_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """Options shared by the node and `ezreal camera check`; each overrides one config value."""
    parser.add_argument("--source", choices=SOURCES, default=None,
                        help="realsense, opencv or folder (default: camera.source)")
    parser.add_argument("--device", default=None, metavar="DEV",
                        help="realsense: the serial number; opencv: V4L2 index or path, URL, GStreamer pipeline "
                             "or video file (default: camera.realsense.serial / camera.opencv.device)")
    parser.add_argument("--folder", default=None, metavar="DIR",
                        help="folder source: the frames (implies --source folder; default: camera.folder.path)")
    parser.add_argument("--calibration", default=None, metavar="FILE",
                        help="opencv source: an OpenCV calibration YAML/JSON (default: camera.opencv.calibration)")


def resolve(args: argparse.Namespace, cfg: dict) -> tuple[CameraConfig, str | None]:
    """The camera config with the command-line choices applied, and the device override."""
    cc = load_camera_config(cfg)
    upd: dict = {}
    source = args.source or ("folder" if args.folder else None)
    if source:
        upd["source"] = source
    if args.folder:
        if source != "folder":
            raise ConfigError(f"--folder needs --source folder, not {source}")
        upd["folder"] = cc.folder.model_copy(update={"path": args.folder})
    if args.calibration:
        upd["opencv"] = cc.opencv.model_copy(update={"calibration": args.calibration})
    cc = cc.model_copy(update=upd)
    if args.device is not None and cc.source == "folder":
        raise ConfigError("--device does not apply to the folder source (use --folder)")
    if cc.source == "folder" and not cc.folder.path:
        raise ConfigError("the folder source needs a folder: --folder DIR or camera.folder.path")
    return cc, args.device


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)


def build_node(args: argparse.Namespace, cfg: dict) -> Node:
    from services.camera.node import CameraNode
    from services.camera.sources import source_factory

    cc, device = resolve(args, cfg)
    return CameraNode(cc, source_factory(cc, device=device))
