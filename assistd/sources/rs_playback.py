"""A ``.bag``/``.db3`` recording opened for playback: the file checked, the SDK's playback set up
so that no frameset is dropped or lost at the start, and a failure explained (unreadable file,
or no colour + depth pair in it)."""

from __future__ import annotations

import contextlib
import sqlite3
import threading
from pathlib import Path
from typing import Any

from assistd.config import RecordingCamera
from assistd.errors import RecordingError
from assistd.logs import get_logger
from assistd.sources.rs_sdk import rs
from assistd.sources.rs_stream import StartedStream, describe

log = get_logger(__name__)

RECORDING_SUFFIXES = (".bag", ".db3")


def open_recording(config: RecordingCamera) -> StartedStream:
    path = config.path
    _check_recording_file(path)
    rs_config = rs.config()
    rs_config.enable_device_from_file(str(path), repeat_playback=False)
    rs_config.enable_stream(rs.stream.depth, -1, 0, 0, rs.format.z16, 0)
    # Any colour format: the RealSense Viewer records rgb8, and playback cannot convert.
    rs_config.enable_stream(rs.stream.color, -1, 0, 0, rs.format.any, 0)
    pipeline = rs.pipeline()
    try:
        # resolve() creates the very playback device start() will use, so it can be set up
        # before any frame is read.
        playback = rs_config.resolve(rs.pipeline_wrapper(pipeline)).get_device().as_playback()
        # Never the SDK's real-time mode: measured here, it drops framesets at random even
        # for a prompt reader. Non-real-time playback blocks instead of dropping, and the
        # source paces frames itself, by their timestamps, when the config asks for real time.
        playback.set_real_time(False)
        # Playback starts reading the file when the *first* sensor starts; frames of sensors
        # started after it are lost (measured: the first 1-3 framesets). Hold it paused until
        # start() has every sensor running.
        playback.pause()
        profile = pipeline.start(rs_config)
    except RuntimeError as exc:
        raise RecordingError(_unplayable(path, exc)) from exc
    try:
        _resume_in_background(playback, path)
        stream = describe(pipeline, profile, path.name, playback=playback)
        stream.recorded_frames = _recorded_frame_count(path)
        return stream
    except (RuntimeError, RecordingError) as exc:
        with contextlib.suppress(RuntimeError):
            pipeline.stop()
        if isinstance(exc, RecordingError):
            raise
        raise RecordingError(f"{path}: not a usable RealSense recording: {exc}") from exc


def _resume_in_background(playback: Any, path: Path) -> None:
    """``playback.resume()`` returns only once the reader has caught up, and without a reader
    taking frames that can be its 10 s flush timeout (measured: 1 start in ~20). Let it wait
    on its own thread while read() takes the frames."""

    def resume() -> None:
        try:
            playback.resume()
        except RuntimeError as exc:  # stop() got there first; nothing left to resume
            log.debug("recording.resume_failed", path=str(path), error=str(exc))

    threading.Thread(target=resume, name=f"resume {path.name}", daemon=True).start()


def _check_recording_file(path: Path) -> None:
    if not path.exists():
        raise RecordingError(f"{path}: recording not found")
    if not path.is_file():
        raise RecordingError(f"{path}: is not a file")
    if path.suffix.lower() not in RECORDING_SUFFIXES:
        raise RecordingError(
            f"{path}: not a RealSense recording (expected a .bag or .db3 file, got "
            f"'{path.suffix or 'no extension'}')"
        )
    if path.stat().st_size == 0:
        raise RecordingError(f"{path}: recording is empty (0 bytes)")


def _unplayable(path: Path, exc: RuntimeError) -> str:
    """Explain a failed ``pipeline.start`` on a file: unreadable, or missing a stream?"""
    try:
        streams = _recorded_streams(path)
    except RuntimeError:
        return (
            f"{path}: not a readable RealSense recording (truncated, damaged or another "
            f"format): {exc}"
        )
    return (
        f"{path}: recording has no colour + z16 depth pair to play (it holds: "
        f"{', '.join(streams) or 'no video streams'}): {exc}"
    )


def _recorded_frame_count(path: Path) -> int | None:
    """How many colour images a .db3 (rosbag2: SQLite) holds, from its message index; None
    for a .bag or a file SQLite cannot read (playback then reports what it can)."""
    if path.suffix.lower() != ".db3":
        return None
    query = (
        "SELECT COUNT(*) FROM messages JOIN topics ON messages.topic_id = topics.id "
        "WHERE topics.name LIKE '%/Color\\_%/image/data%' ESCAPE '\\'"
    )
    try:
        uri = path.resolve().as_uri() + "?mode=ro"
        with contextlib.closing(sqlite3.connect(uri, uri=True)) as db:
            (count,) = db.execute(query).fetchone()
    except sqlite3.Error:
        return None
    return int(count) or None


def _recorded_streams(path: Path) -> list[str]:
    """The streams a recording holds, e.g. ``['Color rgb8']`` (nothing is played)."""
    device = rs.context().load_device(str(path))
    return [
        f"{p.stream_name()} {p.format()}".replace("format.", "")
        for sensor in device.query_sensors()
        for p in sensor.get_stream_profiles()
    ]
