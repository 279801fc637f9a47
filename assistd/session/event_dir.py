"""An event directory: one event's payload, object map and planner records on disk.

It is the layout of ``<session>/events/<event_id>/`` and what ``assistd plan EVENT_DIR``
re-plans::

    event.json        format, event_id, trigger, frame numbers and times, depth scale,
                      intrinsics, the payload's image labels and its ID list
    pre.jpg           I⁻ as sent (payload label ``pre``; absent when the mode has none)
    post_marked.jpg   I⁺ with the ID marks, as sent (label ``post_marked``)
    clip_NN.jpg       always-on sampled frames, as sent (labels ``clip_NN``)
    post.jpg          I⁺ without marks (from the snapshot's colour frame)
    post_depth.png    I⁺ depth, 16-bit PNG in device units (optional)
    objects.json      T⁺: per object id, anchor, box, score, centroid_cam, size_m, grasp,
                      symbol, symbol_confidence, symbol_could_be (unread: what it may be;
                      null or absent: anything)
    masks.npz         the instance masks, ``id_<n>`` → bool H×W (optional)
                      (and ``assist_history``: what the assist memory told the planner,
                      absent in folders written before it or with ``memory.enabled`` off)
    request.json      the planner's request(s), images elided to size and digest
    response.json     the planner's raw record (what the replay planner plays back)
    plan.json         the validated plan or the rejection, with the call totals

Payload images are written byte for byte (the JPEGs the model saw). Reading rebuilds the
:class:`~assistd.types.Event`: frames are decoded from the JPEGs (I⁺ from ``post.jpg``, else
``post_marked.jpg``), depth from ``post_depth.png`` or zeros when it was not stored, masks
from ``masks.npz`` or empty (0×0) when they were not; planners need none of these, only the
IDs, anchors, symbols and centroids. A damaged file — torn JSON, a JPEG without its end, a
``masks.npz`` cut short by a crash — is a :class:`~assistd.errors.SessionError` naming it,
so that a reader of a whole session reports that event and goes on with the others.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from assistd.errors import SessionError
from assistd.planning.base import (
    CLIP_PREFIX,
    POST_MARKED,
    PRE,
    FailedAttempt,
    PayloadObject,
    PlannerPayload,
    PlanResult,
)
from assistd.planning.history import AssistHistory
from assistd.session.layout import read_json_object
from assistd.storage import write_image, write_json
from assistd.types import (
    Event,
    EventSnapshot,
    Frame,
    Grasp,
    Intrinsics,
    ObjectInstance,
    ObjectMap,
    Outcome,
    Plan,
    Trigger,
    implied_model,
)

FORMAT = 1
EVENT_FILE = "event.json"
OBJECTS_FILE = "objects.json"
MASKS_FILE = "masks.npz"
POST_FILE = "post.jpg"
DEPTH_FILE = "post_depth.png"
REQUEST_FILE = "request.json"
RESPONSE_FILE = "response.json"
PLAN_FILE = "plan.json"
JPEG_QUALITY = 90


@dataclass(frozen=True)
class EventDir:
    """A read event directory."""

    path: Path
    event: Event
    payload: PlannerPayload
    meta: dict[str, Any]

    def response_record(self) -> dict[str, Any] | None:
        path = self.path / RESPONSE_FILE
        return read_json_object(path) if path.is_file() else None


def _image_file(label: str) -> str:
    if not label.replace("_", "").isalnum():
        raise ValueError(f"image label {label!r} is not a plain name")
    return f"{label}.jpg"


def _intrinsics_json(k: Intrinsics) -> dict[str, Any]:
    return {
        "width": k.width,
        "height": k.height,
        "fx": k.fx,
        "fy": k.fy,
        "ppx": k.ppx,
        "ppy": k.ppy,
        "coeffs": list(k.coeffs),
        "model": k.model,
    }


def _object_json(obj: ObjectInstance) -> dict[str, Any]:
    return {
        "id": obj.id,
        "anchor": [float(v) for v in obj.anchor],
        "box": [int(v) for v in obj.box],
        "score": float(obj.score),
        "centroid_cam": [float(v) for v in obj.centroid_cam],
        "size_m": [float(v) for v in obj.size_m],
        "grasp": {
            "point_cam": [float(v) for v in obj.grasp.point_cam],
            "yaw": float(obj.grasp.yaw),
            "opening_m": float(obj.grasp.opening_m),
        },
        "symbol": obj.symbol,
        "symbol_confidence": float(obj.symbol_confidence),
        "symbol_could_be": None if obj.symbol_could_be is None else list(obj.symbol_could_be),
    }


def _could_be(value: object, where: str) -> tuple[str, ...] | None:
    if value is None:
        return None  # written before readers said what an unread block may be: anything
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise SessionError(f"{where}: expected a list of symbols or null")
    return tuple(value)


def write_event_dir(
    path: Path,
    event: Event,
    payload: PlannerPayload,
    *,
    save_depth: bool = True,
    save_masks: bool = True,
) -> Path:
    """Write an event's payload and object map (planner records come later, with
    :func:`write_plan_records`). Blocking: call it from a worker thread in the daemon."""
    path.mkdir(parents=True, exist_ok=True)
    snap = event.snapshot
    for label, data in payload.images:
        (path / _image_file(label)).write_bytes(data)
    ok, jpeg = cv2.imencode(".jpg", snap.post.color, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if ok:
        (path / POST_FILE).write_bytes(jpeg.tobytes())
    if save_depth:
        write_image(path / DEPTH_FILE, snap.post.depth)
    objects = [_object_json(event.object_map[i]) for i in event.object_map.ids()]
    write_json(path / OBJECTS_FILE, {"format": FORMAT, "objects": objects}, ensure_ascii=False)
    if save_masks and len(event.object_map):
        masks = {
            f"id_{i}": np.asarray(event.object_map[i].mask, bool) for i in event.object_map.ids()
        }
        # numpy's stub types **kwds as its allow_pickle flag; the arrays are what it saves.
        np.savez_compressed(path / MASKS_FILE, **masks)  # type: ignore[arg-type]
    meta = {
        "format": FORMAT,
        "event_id": snap.event_id,
        "trigger": snap.trigger.value,
        "onset_frame": snap.onset_frame,
        "offset_frame": snap.offset_frame,
        "onset_t": snap.onset_t,
        "offset_t": snap.offset_t,
        "pre_frame": snap.pre.frame_number if snap.pre is not None else None,
        "pre_t": snap.pre.timestamp if snap.pre is not None else None,
        "post_frame": snap.post.frame_number,
        "post_t": snap.post.timestamp,
        "clip_frames": [f.frame_number for f in snap.clip],
        "depth_scale": snap.post.depth_scale,
        "intrinsics": _intrinsics_json(snap.post.intrinsics),
        "images": payload.labels(),
        "payload_objects": [
            {"id": o.id, "anchor": [float(o.anchor[0]), float(o.anchor[1])]}
            for o in payload.objects
        ],
    }
    if payload.failed is not None:
        meta["failed_attempt"] = {
            "event_id": payload.failed.event_id,
            "plan": payload.failed.plan.model_dump(mode="json"),
            "outcome": payload.failed.outcome.model_dump(mode="json"),
        }
    if payload.history is not None:
        meta["assist_history"] = payload.history.as_json()
    write_json(path / EVENT_FILE, meta, ensure_ascii=False)
    return path


def write_plan_records(path: Path, result: PlanResult) -> None:
    """``request.json``, ``response.json`` and ``plan.json`` of one decision."""
    path.mkdir(parents=True, exist_ok=True)
    write_json(path / REQUEST_FILE, result.request_record, ensure_ascii=False)
    write_json(path / RESPONSE_FILE, result.response_record, ensure_ascii=False)
    write_json(path / PLAN_FILE, result.plan_record(), ensure_ascii=False)


# --- reading ------------------------------------------------------------------------------


def jpeg_problem(data: bytes) -> str | None:
    """Why ``data`` is not a whole JPEG (None when it is): it must start with the
    start-of-image marker and end with the end-of-image one. OpenCV decodes a truncated JPEG
    without an error (the missing rows grey), so a torn file is caught here instead."""
    if not data.startswith(b"\xff\xd8"):
        return "not a JPEG image"
    if not data.rstrip(b"\x00").endswith(b"\xff\xd9"):
        return f"truncated JPEG ({len(data)} bytes, no end-of-image marker)"
    return None


def _read_bytes(path: Path) -> bytes:
    """A file's bytes; a ``.jpg`` must be a whole JPEG (SessionError naming it otherwise)."""
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise SessionError(f"{path}: unreadable: {exc}") from exc
    problem = jpeg_problem(data) if path.suffix.lower() == ".jpg" else None
    if problem is not None:
        raise SessionError(f"{path}: {problem}")
    return data


def _read_masks(file: Path) -> dict[int, np.ndarray[Any, Any]]:
    """``masks.npz`` by object ID; a torn or foreign archive is a SessionError naming it
    (a crash mid-write leaves a zip without its directory: BadZipFile)."""
    try:
        # Opened here, not by numpy: np.load leaks its own handle when the zip is bad.
        with file.open("rb") as fh, np.load(fh, allow_pickle=False) as npz:
            return {int(k.removeprefix("id_")): npz[k].astype(bool) for k in npz.files}
    except Exception as exc:  # BadZipFile, zlib.error, EOFError, OSError, ValueError…
        raise SessionError(f"{file}: unreadable: {type(exc).__name__}: {exc}") from exc


def _decode(path: Path, flags: int = cv2.IMREAD_COLOR) -> np.ndarray[Any, Any]:
    data = np.frombuffer(_read_bytes(path), np.uint8)
    image = cv2.imdecode(data, flags)
    if image is None:
        raise SessionError(f"{path}: not a readable image")
    return image


def _pair(value: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n:
        raise SessionError(f"{where}: expected {n} numbers, got {value!r}")
    try:
        return tuple(float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise SessionError(f"{where}: expected numbers, got {value!r}") from exc


def _read_objects(path: Path, masks: dict[int, np.ndarray[Any, Any]]) -> ObjectMap:
    data = read_json_object(path / OBJECTS_FILE)
    if data.get("format") != FORMAT:
        raise SessionError(f"{path / OBJECTS_FILE}: unsupported format {data.get('format')!r}")
    objects: dict[int, ObjectInstance] = {}
    for n, item in enumerate(data.get("objects", [])):
        where = f"{path / OBJECTS_FILE}: objects[{n}]"
        try:
            object_id = item["id"]
            if not isinstance(object_id, int) or isinstance(object_id, bool) or object_id < 0:
                raise SessionError(f"{where}.id: expected a non-negative integer")
            if object_id in objects:
                raise SessionError(f"{where}.id: {object_id} appears twice")
            grasp = item["grasp"]
            symbol = item.get("symbol")
            u, v = _pair(item["anchor"], 2, f"{where}.anchor")
            x0, y0, x1, y1 = (int(c) for c in _pair(item["box"], 4, f"{where}.box"))
            cx, cy, cz = _pair(item["centroid_cam"], 3, f"{where}.centroid_cam")
            sx, sy, sz = _pair(item["size_m"], 3, f"{where}.size_m")
            gx, gy, gz = _pair(grasp["point_cam"], 3, f"{where}.grasp.point_cam")
            objects[object_id] = ObjectInstance(
                id=object_id,
                box=(x0, y0, x1, y1),
                mask=masks.get(object_id, np.zeros((0, 0), bool)),
                score=float(item["score"]),
                anchor=(u, v),
                centroid_cam=(cx, cy, cz),
                size_m=(sx, sy, sz),
                grasp=Grasp((gx, gy, gz), float(grasp["yaw"]), float(grasp["opening_m"])),
                symbol=symbol if isinstance(symbol, str) else None,
                symbol_confidence=float(item.get("symbol_confidence", 0.0)),
                symbol_could_be=_could_be(item.get("symbol_could_be"), f"{where}.symbol_could_be"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise SessionError(f"{where}: {type(exc).__name__}: {exc}") from exc
    return ObjectMap(objects)


def read_event_dir(path: Path) -> EventDir:
    """Read an event directory back; SessionError names the file that is wrong."""
    if not path.is_dir():
        raise SessionError(f"{path}: not an event directory")
    meta = read_json_object(path / EVENT_FILE)
    if meta.get("format") != FORMAT:
        raise SessionError(f"{path / EVENT_FILE}: unsupported format {meta.get('format')!r}")
    images: list[tuple[str, bytes]] = []
    labels = meta.get("images", [])
    if not isinstance(labels, list):
        raise SessionError(f"{path / EVENT_FILE}: images: expected a list of labels")
    for label in labels:
        try:
            file = path / _image_file(str(label))
        except ValueError as exc:
            raise SessionError(f"{path / EVENT_FILE}: images: {exc}") from exc
        if not file.is_file():
            raise SessionError(f"{file}: listed in {EVENT_FILE} but missing")
        images.append((str(label), _read_bytes(file)))
    masks: dict[int, np.ndarray[Any, Any]] = {}
    if (path / MASKS_FILE).is_file():
        masks = _read_masks(path / MASKS_FILE)
    object_map = _read_objects(path, masks)
    try:
        payload_objects = tuple(
            PayloadObject(int(o["id"]), (float(o["anchor"][0]), float(o["anchor"][1])))
            for o in meta.get("payload_objects", [])
        )
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        raise SessionError(
            f"{path / EVENT_FILE}: payload_objects: {type(exc).__name__}: {exc}"
        ) from exc
    try:
        coeffs = tuple(meta["intrinsics"]["coeffs"])
        # Written before the model was recorded: the coefficients were Brown-Conrady ones.
        model = meta["intrinsics"].get("model", implied_model(coeffs))
        k = Intrinsics(**{**meta["intrinsics"], "coeffs": coeffs, "model": model})
    except (KeyError, TypeError, ValueError) as exc:
        raise SessionError(f"{path / EVENT_FILE}: intrinsics: {exc}") from exc
    try:
        depth_scale = float(meta.get("depth_scale", 0.001))
    except (TypeError, ValueError) as exc:
        raise SessionError(f"{path / EVENT_FILE}: depth_scale: {exc}") from exc

    def frame(image_path: Path, number: Any, t: Any, depth: Path | None = None) -> Frame:
        try:
            timestamp, frame_number = float(t or 0.0), int(number or 0)
        except (TypeError, ValueError) as exc:
            raise SessionError(f"{path / EVENT_FILE}: frame of {image_path.name}: {exc}") from exc
        color = _decode(image_path)
        if depth is not None and depth.is_file():
            depth_image = _decode(depth, cv2.IMREAD_UNCHANGED).astype(np.uint16)
        else:
            depth_image = np.zeros(color.shape[:2], np.uint16)
        return Frame(color, depth_image, depth_scale, k, timestamp, frame_number)

    post_image = path / POST_FILE if (path / POST_FILE).is_file() else path / f"{POST_MARKED}.jpg"
    if not post_image.is_file():
        raise SessionError(f"{path}: neither {POST_FILE} nor {POST_MARKED}.jpg")
    post = frame(post_image, meta.get("post_frame"), meta.get("post_t"), path / DEPTH_FILE)
    pre = None
    if (path / f"{PRE}.jpg").is_file():
        pre = frame(path / f"{PRE}.jpg", meta.get("pre_frame"), meta.get("pre_t"))
    clip_labels = sorted(label for label, _ in images if label.startswith(CLIP_PREFIX))
    clip = tuple(frame(path / _image_file(label), 0, 0.0) for label in clip_labels)
    try:
        snapshot = EventSnapshot(
            event_id=str(meta["event_id"]),
            trigger=Trigger(meta.get("trigger", "event")),
            pre=pre,
            post=post,
            onset_frame=int(meta.get("onset_frame", 0)),
            offset_frame=int(meta.get("offset_frame", 0)),
            onset_t=float(meta.get("onset_t", 0.0)),
            offset_t=float(meta.get("offset_t", 0.0)),
            clip=clip,
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise SessionError(f"{path / EVENT_FILE}: {type(exc).__name__}: {exc}") from exc
    payload = PlannerPayload(
        tuple(images), payload_objects, _failed_attempt(path, meta), _assist_history(path, meta)
    )
    return EventDir(path, Event(snapshot, object_map), payload, meta)


def _failed_attempt(path: Path, meta: dict[str, Any]) -> FailedAttempt | None:
    """A re-plan's record of the plan that failed (``event.json``'s ``failed_attempt``)."""
    data = meta.get("failed_attempt")
    if data is None:
        return None
    try:
        return FailedAttempt(
            str(data["event_id"]),
            Plan.model_validate(data["plan"]),
            Outcome.model_validate(data["outcome"]),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise SessionError(f"{path / EVENT_FILE}: failed_attempt: {exc}") from exc


def _assist_history(path: Path, meta: dict[str, Any]) -> AssistHistory | None:
    """What the assist memory told the planner (``event.json``'s ``assist_history``); None
    for a folder written before the memory, or with it off."""
    data = meta.get("assist_history")
    if data is None:
        return None
    try:
        return AssistHistory.from_json(data)
    except ValueError as exc:
        raise SessionError(f"{path / EVENT_FILE}: assist_history: {exc}") from exc
