"""The `folder` source: recorded frames (or simulator renderings) played at a rate, no hardware.

Two layouts (docs/camera.md "Folder format"):

- a recording: `camera.json` ({"width", "height", "K": 3x3 or 9 values}) and frames `<name>.png` or
  `<name>.jpg`, each optionally with `<name>.depth.npy` (float32 m, inf = no return) or
  `<name>.depth.png` (uint16 mm, 0 = no return), played in name order;
- simulator snapshots, as `ezreal sim snapshot` / `ezreal sim replay` write them: a folder that is
  one snapshot (rgb.png, depth.npy, truth.json with camera.K), or holds snapshot folders (played in
  name order). So the camera service fed the simulator's own renderings publishes what the
  simulator published (rgb bit for bit: PNG is lossless; depth.npy exactly).

Frames are read from disk when due, one at a time: a folder renamed or deleted while playing shows
at the next frame as a SourceError (the service's unplugged-camera path), and comes back when the
folder does, at the frame that was due. A frame file that is there but cannot be read (a corrupt
PNG, a cut depth file) is skipped, not retried: the capture re-opens the source after any error,
and a `FolderBookmark` shared by the re-opened sources resumes the same folder after the bad frame
(found in review: each re-open started again at frame 0, so one corrupt frame k played frames
0..k-1 for ever and a `loop: false` recording never ended). A folder whose frame files changed
while it was away is a new recording: it starts at its first frame.

Stamps are the host time a frame is handed out, except in lockstep (folder.lockstep):
there a recording's frame may carry `<name>.json` ({"stamp": s}), the stamp it was recorded with,
so a recorded episode's frames keep the time base of its recorded odometry and clock.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from services.camera.config import FolderSettings
from services.camera.frames import CameraModel, Frame, Source, SourceError

_IMAGE_EXT = (".png", ".jpg", ".jpeg")


def _model_from(data: dict, where: Path) -> CameraModel:
    try:
        K = np.asarray(data["K"], np.float64).reshape(3, 3)
        return CameraModel(int(data["width"]), int(data["height"]), K)
    except KeyError as exc:
        raise SourceError(f"{where}: no {exc.args[0]!r} (needs width, height, K)", "bad_config") from None
    except (TypeError, ValueError) as exc:
        raise SourceError(f"{where}: bad camera model: {exc}", "bad_config") from None


def _read_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise SourceError(f"cannot read {path}: {exc.strerror or exc}", "io") from None
    except ValueError as exc:
        raise SourceError(f"{path} is not JSON: {exc}", "bad_config") from None
    if not isinstance(data, dict):
        raise SourceError(f"{path} must hold an object", "bad_config")
    return data


def scan(folder: Path) -> list[tuple[Path, Path | None, CameraModel]]:
    """(rgb file, depth file or None, model) for every frame of the folder, in play order."""
    if not folder.is_dir():
        raise SourceError(f"folder {folder} does not exist", "no_device")
    if (folder / "rgb.png").is_file() and (folder / "truth.json").is_file():
        snapshots = [folder]
    else:
        snapshots = sorted(p for p in folder.iterdir() if (p / "rgb.png").is_file() and (p / "truth.json").is_file())
    if snapshots:
        out = []
        for snap in snapshots:
            cam = _read_json(snap / "truth.json").get("camera")
            if not isinstance(cam, dict):
                raise SourceError(f"{snap / 'truth.json'}: no camera model", "bad_config")
            depth = snap / "depth.npy"
            out.append((snap / "rgb.png", depth if depth.is_file() else None, _model_from(cam, snap / "truth.json")))
        return out
    info = folder / "camera.json"
    if not info.is_file():
        raise SourceError(f"folder {folder}: neither simulator snapshots nor a camera.json (docs/camera.md)",
                          "bad_config")
    model = _model_from(_read_json(info), info)
    frames = []
    for p in sorted(folder.iterdir()):
        if p.suffix.lower() not in _IMAGE_EXT or ".depth" in p.name:
            continue
        stem = p.name[: -len(p.suffix)]
        depth = next((d for d in (folder / f"{stem}.depth.npy", folder / f"{stem}.depth.png") if d.is_file()), None)
        frames.append((p, depth, model))
    if not frames:
        raise SourceError(f"folder {folder}: no frames (<name>.png or .jpg)", "bad_config")
    return frames


def read_depth(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """A depth file as float32 metres, inf = no return (npy: as stored; png: uint16 mm)."""
    try:
        if path.suffix == ".npy":
            d = np.load(path, allow_pickle=False)
            if d.dtype != np.float32:
                raise SourceError(f"{path}: depth must be float32 metres, got {d.dtype}", "bad_config")
        else:
            raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if raw is None or raw.dtype != np.uint16 or raw.ndim != 2:
                raise SourceError(f"{path}: depth PNG must be one 16-bit channel (mm)", "bad_config")
            d = raw.astype(np.float32) * np.float32(0.001)
            d[raw == 0] = np.inf
    except SourceError:
        raise
    except OSError as exc:
        raise SourceError(f"cannot read {path}: {exc.strerror or exc}", "io") from None
    except Exception as exc:  # np.load of a cut file: EOFError; of a cut header: tokenize.TokenError
        raise SourceError(f"{path}: {type(exc).__name__}: {exc}", "bad_config") from None
    if d.shape != shape:
        raise SourceError(f"{path}: depth is {d.shape}, the frame is {shape}", "bad_config")
    return d


@dataclass
class FolderBookmark:
    """Where a folder's playback stands, kept across the sources the capture re-opens: the frame
    files it played (so a changed folder starts again at 0) and the next frame's position."""

    files: tuple[str, ...] = ()
    next_index: int = 0


class FolderSource(Source):
    name = "folder"

    def __init__(self, settings: FolderSettings, path: str | Path | None = None,
                 now=time.time, sleep=time.sleep, bookmark: FolderBookmark | None = None) -> None:
        self.folder = Path(path if path is not None else settings.path)
        if not str(self.folder) or str(self.folder) == ".":
            raise SourceError("camera.folder.path is empty: pass --folder DIR", "bad_config")
        self.settings = settings
        self._now, self._sleep = now, sleep
        self._frames: list[tuple[Path, Path | None, CameraModel]] = []
        self._i = 0
        self._next = 0.0
        self.bookmark = bookmark if bookmark is not None else FolderBookmark()

    def open(self) -> None:
        self._frames = scan(self.folder)
        files = tuple(str(rgb) for rgb, _, _ in self._frames)
        self._i = self.bookmark.next_index if files == self.bookmark.files else 0
        self.bookmark.files, self.bookmark.next_index = files, self._i
        self._next = self._now()

    def read(self, timeout_s: float) -> Frame | None:
        if not self._frames:
            raise SourceError("folder source is not open", "io")
        if self._i >= len(self._frames):
            if not self.settings.loop:
                return None  # ended(): Capture stops reading
            self._i = 0
        wait = self._next - self._now()
        if wait > timeout_s:
            self._sleep(timeout_s)
            return None
        if wait > 0:
            self._sleep(wait)
        rgb_path, depth_path, model = self._frames[self._i]
        if not rgb_path.is_file():  # the folder is away: this frame is played when it is back
            raise SourceError(f"cannot read frame {rgb_path}: gone", "io")
        index = self._i
        # Past this frame before reading it: a frame that is there but unreadable is skipped.
        self._i += 1
        self.bookmark.next_index = self._i
        self._next = max(self._next + 1.0 / self.settings.rate_hz, self._now() - 1.0 / self.settings.rate_hz)
        bgr = cv2.imread(str(rgb_path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise SourceError(f"cannot read frame {rgb_path}", "io")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        if rgb.shape[:2] != (model.height, model.width):
            raise SourceError(f"{rgb_path} is {rgb.shape[1]}x{rgb.shape[0]}, its camera model says "
                              f"{model.width}x{model.height}", "bad_config")
        depth = read_depth(depth_path, rgb.shape[:2]) if depth_path is not None else None
        stamp = self._recorded_stamp(rgb_path) if self.settings.lockstep else None
        return Frame(rgb=rgb, depth=depth, model=model, stamp=self._now() if stamp is None else stamp, index=index,
                     extra={"file": rgb_path.name})

    @staticmethod
    def _recorded_stamp(rgb_path: Path) -> float | None:
        """The frame's `<name>.json` stamp, or None when it has none (then: the host time)."""
        side = rgb_path.with_name(rgb_path.name[: -len(rgb_path.suffix)] + ".json")
        if not side.is_file():
            return None
        stamp = _read_json(side).get("stamp")
        if isinstance(stamp, bool) or not isinstance(stamp, (int, float)) or not np.isfinite(stamp):
            raise SourceError(f"{side}: 'stamp' must be a finite number of seconds", "bad_config")
        return float(stamp)

    def close(self) -> None:
        self._frames = []

    def frame_gap_s(self) -> float:
        return 1.0 / self.settings.rate_hz

    def ended(self) -> bool:
        return bool(self._frames) and not self.settings.loop and self._i >= len(self._frames)

    def describe(self) -> dict:
        return {"source": self.name, "folder": str(self.folder), "frames": len(self._frames),
                "rate_hz": self.settings.rate_hz, "lockstep": self.settings.lockstep}


def write_model(folder: Path, model: CameraModel) -> None:
    """camera.json of the recording layout: what `scan` reads back as the folder's camera model."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "camera.json").write_text(json.dumps(
        {"width": model.width, "height": model.height, "K": [float(x) for x in model.K.ravel()]}))


def write_frame(folder: Path, name: str, rgb: np.ndarray, depth: np.ndarray | None = None,
                stamp: float | None = None) -> None:
    """One frame of the recording layout, lossless: `<name>.png` (RGB), `<name>.depth.npy` (float32
    m) and, with a stamp, `<name>.json` (read in lockstep), so recorded frames play back bit for bit."""
    if name == "camera" or "." in name:
        raise ValueError(f"frame name {name!r}: no dots, not 'camera' (camera.json is the model)")
    if not cv2.imwrite(str(folder / f"{name}.png"), cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)):
        raise OSError(f"cannot write {folder / name}.png")
    if depth is not None:
        np.save(folder / f"{name}.depth.npy", np.asarray(depth, np.float32), allow_pickle=False)
    if stamp is not None:
        (folder / f"{name}.json").write_text(json.dumps({"stamp": float(stamp)}))
