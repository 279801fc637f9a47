"""The on-disk format of a session directory, shared by the recorder and the reader.

::

    <session>/
      session.json       identity, command, start/end, final status and counters
      config.json        the effective config, secrets masked
      versions.json      Python, assistd and every library that touches the hardware or model
      calibration/       copies of the calibration files in force
      decisions.jsonl    one Decision per line, appended and fsynced as each is made
      events.jsonl       one event record per line (frames, times)
      memory.jsonl       the assist memory: decisions, undone and released assists, one
                         record per line, appended and fsynced (assistd.session.assist_memory)
      events/<event_id>/ per-event records:
        pre.png, post.png          I⁻ and I⁺ as captured (monitoring only, planner "none")
        event.json, pre.jpg, post_marked.jpg, post.jpg, post_depth.png, objects.json,
        masks.npz, request.json, response.json, plan.json
                                   the planner's view and records: see
                                   :mod:`assistd.session.event_dir`
        execution.json             the arm's steps and errors
        verify.png                 the observation verification looked at
        report.html                (written by ``assistd report`` at the session root)
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from assistd.errors import SessionError

SESSION_FILE = "session.json"
CONFIG_FILE = "config.json"
VERSIONS_FILE = "versions.json"
CALIBRATION_DIR = "calibration"
DECISIONS_FILE = "decisions.jsonl"
EVENTS_DIR = "events"
EVENTS_FILE = "events.jsonl"
MEMORY_FILE = "memory.jsonl"
PRE_IMAGE = "pre.png"
POST_IMAGE = "post.png"
PRE_IMAGES = ("pre.jpg", PRE_IMAGE)
POST_IMAGES = ("post.jpg", POST_IMAGE)
MARKED_IMAGE = "post_marked.jpg"
VERIFY_IMAGE = "verify.png"
OBJECTS_FILE = "objects.json"
REQUEST_FILE = "request.json"
RESPONSE_FILE = "response.json"
PLAN_FILE = "plan.json"
EXECUTION_FILE = "execution.json"
REPORT_FILE = "report.html"
FORMAT_VERSION = 1


def read_json_object(path: Path) -> dict[str, Any]:
    """The JSON object in ``path``, else a SessionError naming the file: missing, unreadable,
    nested too deeply, or not an object."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise SessionError(f"{path}: missing") from None
    except (OSError, ValueError) as exc:
        raise SessionError(f"{path}: unreadable: {exc}") from exc
    except RecursionError:
        raise SessionError(f"{path}: unreadable: nested too deeply") from None
    if not isinstance(data, dict):
        raise SessionError(f"{path}: expected a JSON object")
    return data
