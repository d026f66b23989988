"""MP4 files: frames encoded by ffmpeg in a background thread, renamed into place when whole."""

from __future__ import annotations

import math
import os
import queue
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np


def check_fps(fps: float | None) -> None:
    if fps is None:
        return
    if isinstance(fps, bool) or not isinstance(fps, int | float) or not math.isfinite(fps):
        raise ValueError(f"fps must be a finite number > 0, got {fps!r}")
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")


_END = object()
_FFMPEG_READY = False
_ENCODE_TIMEOUT = 600.0  # s for ffmpeg to finish a video once the last frame is queued


def _mediapy():
    global _FFMPEG_READY
    import mediapy

    if not _FFMPEG_READY:
        try:
            import imageio_ffmpeg

            mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe())
        except (ImportError, RuntimeError):  # no bundled binary: fall back to ffmpeg on PATH
            pass
        _FFMPEG_READY = True
    return mediapy


def read_video(path: str | os.PathLike) -> np.ndarray:
    """Decodes a video to a (frames, height, width, 3) uint8 array.

    `mediapy.read_video` first; when its ffmpeg command line does not suit the ffmpeg in use
    (mediapy 1.2.7 passes ``-vsync``, which the FFmpeg 9 bundled with imageio-ffmpeg 0.8
    refuses), imageio-ffmpeg's own reader.
    """
    mediapy = _mediapy()
    try:
        return np.asarray(mediapy.read_video(path))
    except RuntimeError as e:
        if "Unrecognized option" not in str(e) and "Option not found" not in str(e):
            raise
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    w, h = meta["size"]
    frames = [np.frombuffer(b, np.uint8).reshape(h, w, 3) for b in reader]
    return np.stack(frames) if frames else np.zeros((0, h, w, 3), np.uint8)


def _default_mode(path: Path) -> None:
    """Gives a file made by mkstemp (0600) the usual permissions of a new file."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(path, 0o666 & ~umask)


class _Aborted(Exception):
    pass


class VideoFile:
    """An MP4 written frame by frame in a background thread, renamed into place on `close()`.

    Until `close()` returns, the video exists only under a hidden ``.partial`` name next to
    `path`; `abort()` (or an error) removes it.
    """

    def __init__(self, path: str | os.PathLike, fps: float, queue_size: int = 8) -> None:
        check_fps(fps)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{self.path.name}.", suffix=".partial", dir=self.path.parent
        )
        os.close(fd)
        self._tmp = Path(tmp)
        self.fps = float(fps)
        self.frames = 0
        self._q: queue.Queue = queue.Queue(maxsize=queue_size)
        self._error: BaseException | None = None
        self._abort = threading.Event()
        self._mediapy = _mediapy()
        self._thread = threading.Thread(target=self._run, name="ssrl-video-writer", daemon=True)
        self._thread.start()

    def _frames(self) -> Iterator[np.ndarray]:
        while True:
            item = self._q.get()
            if item is _END:
                return
            if self._abort.is_set():
                raise _Aborted
            yield item

    def _run(self) -> None:
        try:
            self._mediapy.write_video(
                self._tmp,
                self._frames(),
                fps=self.fps,
                ffmpeg_args=["-preset", "veryfast", "-movflags", "+faststart", "-f", "mp4"],
            )
        except BaseException as e:  # handed to the caller's thread
            self._error = e

    def _put(self, item) -> None:
        while True:
            if self._error is not None or not self._thread.is_alive():
                self._raise()
            try:
                self._q.put(item, timeout=0.5)
                return
            except queue.Full:
                continue

    def _raise(self) -> None:
        self._thread.join(timeout=30)  # ffmpeg has exited before the file is removed
        err = self._error
        self._cleanup()
        if err is None:
            raise RuntimeError(f"{self.path}: the video writer stopped unexpectedly")
        raise RuntimeError(f"{self.path}: writing the video failed: {err}") from err

    def add(self, frame: np.ndarray) -> None:
        self._put(frame)
        self.frames += 1

    def close(self) -> Path:
        """Finishes encoding and renames the file into place; returns its path."""
        if self.frames == 0:
            self.abort()
            raise ValueError(f"{self.path}: no frames to write")
        self._put(_END)
        self._thread.join(timeout=_ENCODE_TIMEOUT)
        if self._thread.is_alive():
            self.abort()
            raise RuntimeError(f"{self.path}: ffmpeg did not finish within {_ENCODE_TIMEOUT} s")
        if self._error is not None:
            self._raise()
        os.replace(self._tmp, self.path)
        _default_mode(self.path)
        return self.path

    def abort(self) -> None:
        """Stops encoding and removes the partial file."""
        self._abort.set()
        while True:  # make room so the writer sees the end marker
            try:
                self._q.get_nowait()
            except queue.Empty:
                break
        try:
            self._q.put_nowait(_END)
        except queue.Full:
            pass
        self._thread.join(timeout=30)
        self._cleanup()

    def _cleanup(self) -> None:
        try:
            self._tmp.unlink()
        except FileNotFoundError:
            pass

    def __enter__(self) -> VideoFile:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()


def write_still(path: str | os.PathLike, frame: np.ndarray) -> Path:
    """Writes one frame as a PNG, atomically."""
    from PIL import Image

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".partial", dir=path.parent)
    os.close(fd)
    try:
        Image.fromarray(np.ascontiguousarray(frame)).save(tmp, format="PNG", optimize=True)
        os.replace(tmp, path)
        _default_mode(path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
