"""``assistd report SESSION_DIR``: one static HTML page per session, for looking, not reading.

The page (by default at the session root) refers to the images in ``events/<id>/`` by paths
relative to the folder it is written into, so it opens straight from disk (``file://``)
wherever ``--out`` puts it, and a page in the session travels with the directory. Everything
that came from outside — above all the model's reasoning, which a hostile answer controls — is
HTML-escaped; the page runs no script.

A damaged session is still shown: a torn last line of ``decisions.jsonl`` or ``events.jsonl``
is skipped, and so is each damaged file of an event directory (torn JSON, a JPEG without its
end, a ``masks.npz`` cut short); each is named on one line at the top of the page, at its
event, and in a warning in the log.
"""

from __future__ import annotations

import datetime as dt
import html
import json
import os
import urllib.parse
import zipfile
from collections import Counter
from collections.abc import Collection
from pathlib import Path
from typing import Any

from assistd.errors import SessionError
from assistd.session import layout
from assistd.session.event_dir import jpeg_problem
from assistd.session.reader import SessionReader
from assistd.types import Decision

_CSS = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 24px; color: #1d232a; background: #f6f7f9; }
h1 { font-size: 22px; margin: 0 0 4px; } h2 { font-size: 17px; margin: 0 0 8px; }
.meta { color: #5b6570; margin-bottom: 16px; }
table.summary { border-collapse: collapse; margin-bottom: 20px; background: #fff; }
table.summary td, table.summary th { border: 1px solid #d5d9de; padding: 4px 10px;
  text-align: left; }
.event { background: #fff; border: 1px solid #d5d9de; border-radius: 8px; padding: 14px 16px;
         margin-bottom: 18px; }
.images { display: flex; gap: 10px; flex-wrap: wrap; margin: 8px 0; }
figure { margin: 0; } figure img { width: 320px; border: 1px solid #ccd; border-radius: 4px; }
figcaption { font-size: 12px; color: #5b6570; }
.status { display: inline-block; padding: 1px 8px; border-radius: 10px; color: #fff;
          font-weight: 600; font-size: 12px; }
.executed { background: #2e8b57; } .waited { background: #4f6d8f; }
.rejected { background: #b8860b; }
.failed { background: #b22222; } .stale { background: #777; } .none { background: #999; }
pre { background: #f1f3f5; padding: 8px; border-radius: 4px; white-space: pre-wrap;
      max-height: 220px; overflow: auto; }
.verified { color: #2e8b57; font-weight: 600; } .unverified { color: #b22222; font-weight: 600; }
.damaged { color: #b22222; }
"""


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _load(path: Path) -> dict[str, Any] | None:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def _events(root: Path, reader: SessionReader) -> list[dict[str, Any]]:
    """``events.jsonl``'s records; a torn last line is skipped with a warning, a bad line
    before it is a SessionError naming the line."""
    path = root / layout.EVENTS_FILE
    records: list[dict[str, Any]] = []
    for number, line, last in reader.jsonl_lines(path):
        try:
            record = json.loads(line)
        except (ValueError, RecursionError) as exc:
            if last:
                reader.warn(f"{path}:{number}: skipped a torn last line ({len(line)} bytes)")
                continue
            raise SessionError(f"{path}:{number}: not JSON: {exc}") from exc
        if not isinstance(record, dict):
            raise SessionError(f"{path}:{number}: not an event record (a JSON object)")
        records.append(record)
    return records


_MAX_RECORD_BYTES = 16_000_000
"""Larger per-event JSON files are not opened by the report (they are reported instead)."""


def _file_problem(path: Path) -> str | None:
    """Why one file of an event directory is damaged (None when it looks whole): JSON that
    does not parse, a JPEG without its end, a ``masks.npz`` whose zip directory is gone."""
    try:
        if path.suffix == ".json":
            if path.stat().st_size > _MAX_RECORD_BYTES:
                return f"larger than {_MAX_RECORD_BYTES} bytes, not read"
            data = json.loads(path.read_bytes())
            return None if isinstance(data, dict) else "not a JSON object"
        if path.suffix == ".jpg":
            return jpeg_problem(path.read_bytes())
        if path.suffix == ".npz":
            with zipfile.ZipFile(path):
                return None
    except RecursionError:
        return "unreadable: nested too deeply"
    except (OSError, ValueError, zipfile.BadZipFile) as exc:
        return f"unreadable: {type(exc).__name__}: {exc}"
    return None


_CHECKED = (
    "event.json",
    layout.OBJECTS_FILE,
    layout.PLAN_FILE,
    "masks.npz",
    *layout.PRE_IMAGES[:1],
    layout.MARKED_IMAGE,
    *layout.POST_IMAGES[:1],
)
"""What the report checks of each event directory: the records ``assistd plan`` and the page
read, and the JPEGs the page shows (``response.json`` may be large and is left alone)."""


def _event_problems(event_dir: Path) -> dict[str, str]:
    """The damaged files of one event directory, by name, with why."""
    problems: dict[str, str] = {}
    for name in _CHECKED:
        path = event_dir / name
        if path.is_file():
            problem = _file_problem(path)
            if problem is not None:
                problems[name] = problem
    return problems


def _when(value: object) -> str:
    if isinstance(value, int | float):
        return dt.datetime.fromtimestamp(value, dt.timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")
    return str(value) if value else "–"


def _href(path: Path, page_dir: Path) -> str:
    """``path`` as a URL relative to the page's folder: forward slashes, percent-escaped."""
    rel = os.path.relpath(os.path.abspath(path), os.path.abspath(page_dir))
    return urllib.parse.quote(Path(rel).as_posix())


def _figure(
    page_dir: Path,
    event_dir: Path,
    names: tuple[str, ...],
    caption: str,
    damaged: Collection[str] = (),
) -> str:
    """The first of ``names`` that exists and is not ``damaged`` (JPEG as the planner saw
    it, else the PNG)."""
    path = next(
        (event_dir / n for n in names if n not in damaged and (event_dir / n).is_file()), None
    )
    if path is None:
        return ""
    return (
        f'<figure><img src="{_e(_href(path, page_dir))}" alt="{_e(caption)}" loading="lazy">'
        f"<figcaption>{_e(caption)}</figcaption></figure>"
    )


def _actions(decision: Decision) -> str:
    if not decision.actions:
        return "–"
    parts = []
    for action in decision.actions:
        fields = action.model_dump()
        kind = fields.pop("type")
        parts.append(f"{kind}(" + ", ".join(f"{k}={v}" for k, v in fields.items()) + ")")
    return "; ".join(parts)


def _decision_html(decision: Decision | None, plan: dict[str, Any] | None) -> str:
    if decision is None:
        return '<p><span class="status none">no decision</span> (monitoring only)</p>'
    rows = [
        ("planner", f"{decision.planner} ({decision.mode}), {decision.planner_calls} call(s)"),
        ("latency", f"{decision.latency_s:.3f} s" if decision.latency_s is not None else "–"),
        ("goal", decision.goal or "–"),
        ("actions", _actions(decision)),
    ]
    if decision.rejection_reason:
        rows.append(("rejected because", decision.rejection_reason))
    out = [
        f'<p><span class="status {_e(decision.status.value)}">{_e(decision.status.value)}</span>'
    ]
    if decision.verification is not None:
        v = decision.verification
        mark = "verified" if v.verified else "unverified"
        text = "verified" if v.verified else f"not verified: {v.failure or '?'}"
        out.append(
            f' <span class="{mark}">{_e(text)}</span> after {v.attempts} attempt(s)'
            + (f" — {_e(v.detail)}" if v.detail else "")
        )
    out.append("</p><table class='summary'>")
    out += [f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows]
    out.append("</table>")
    reasoning = (plan or {}).get("reasoning") or ((plan or {}).get("plan") or {}).get("reasoning")
    if reasoning:
        out.append(f"<details open><summary>model reasoning</summary><pre>{_e(reasoning)}</pre>")
        out.append("</details>")
    raw = (plan or {}).get("raw_answer")
    if raw and decision.rejection_reason:
        out.append(f"<details><summary>raw answer</summary><pre>{_e(raw)}</pre></details>")
    return "".join(out)


def render_report(root: Path, page_dir: Path | None = None) -> str:
    """The session's page, its image links relative to ``page_dir`` (default: the session)."""
    page_dir = root if page_dir is None else page_dir
    reader = SessionReader(root)
    manifest = reader.manifest
    decisions = {d.event_id: d for d in reader.decisions()}
    records = {r.get("event_id"): r for r in _events(root, reader)}
    event_ids = list(dict.fromkeys([*records, *reader.event_ids(), *decisions]))
    statuses = Counter(d.status.value for d in decisions.values())
    verified = sum(1 for d in decisions.values() if d.verification and d.verification.verified)

    body = [
        f"<h1>assistd session {_e(manifest.get('id', root.name))}</h1>",
        f"<div class='meta'>{_e(manifest.get('command', '?'))} · started "
        f"{_e(_when(manifest.get('started_at')))} · ended {_e(_when(manifest.get('ended_at')))}"
        f" · status {_e(manifest.get('status', '?'))}</div>",
        *(
            [f"<p class='failure'>the run failed: {_e(manifest['failure'])}</p>"]
            if manifest.get("failure")
            else []
        ),
        "<table class='summary'><tr><th>events</th><th>decisions</th>"
        + "".join(f"<th>{_e(s)}</th>" for s in sorted(statuses))
        + "<th>verified</th></tr>",
        f"<tr><td>{len(event_ids)}</td><td>{len(decisions)}</td>"
        + "".join(f"<td>{statuses[s]}</td>" for s in sorted(statuses))
        + f"<td>{verified}</td></tr></table>",
    ]
    summary_end = len(body)
    for event_id in event_ids:
        event_dir = root / layout.EVENTS_DIR / str(event_id)
        record = records.get(event_id, {})
        timing = ""
        if record:
            timing = (
                f"{record.get('trigger', 'event')} · onset {record.get('onset_t', 0):.2f} s "
                f"(frame {record.get('onset_frame')}) · offset {record.get('offset_t', 0):.2f} s "
                f"(frame {record.get('offset_frame')})"
            )
        damaged = _event_problems(event_dir)
        for name, problem in damaged.items():
            reader.warn(f"{event_dir / name}: {problem}")
        figures = [
            _figure(page_dir, event_dir, layout.PRE_IMAGES, "I⁻ before the interaction", damaged),
            _figure(
                page_dir,
                event_dir,
                (layout.MARKED_IMAGE,),
                "I⁺ with the planner's ID marks",
                damaged,
            )
            or _figure(
                page_dir, event_dir, layout.POST_IMAGES, "I⁺ after the interaction", damaged
            ),
            _figure(page_dir, event_dir, (layout.VERIFY_IMAGE,), "after the robot (verification)"),
        ]
        plan = None if layout.PLAN_FILE in damaged else _load(event_dir / layout.PLAN_FILE)
        body += [
            f"<section class='event' id='{_e(event_id)}'><h2>{_e(event_id)}</h2>",
            f"<div class='meta'>{_e(timing)}</div>",
            *(
                f"<p class='damaged'>damaged, skipped: {_e(name)}: {_e(problem)}</p>"
                for name, problem in damaged.items()
            ),
            "<div class='images'>" + "".join(figures) + "</div>",
            _decision_html(decisions.get(str(event_id)), plan),
            "</section>",
        ]
    if not event_ids:
        body.append("<p>No events were detected in this session.</p>")
    if reader.warnings:
        # Right under the summary: what was skipped, one line per file or line.
        items = "".join(f"<li>{_e(w)}</li>" for w in reader.warnings)
        body.insert(
            summary_end,
            f"<div class='damaged'>{len(reader.warnings)} problem(s) reading the session; "
            f"the rest is shown:<ul>{items}</ul></div>",
        )
    return (
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>"
        "<meta http-equiv='Content-Security-Policy' content=\"default-src 'none'; "
        "img-src 'self' file: data:; style-src 'unsafe-inline'\">"
        f"<title>assistd session {_e(root.name)}</title><style>{_CSS}</style></head><body>"
        + "\n".join(body)
        + "</body></html>\n"
    )


def write_report(root: Path, out: Path | None = None) -> Path:
    """Render the session's page to ``out`` (default ``SESSION_DIR/report.html``; an existing
    folder gets a ``report.html``); its images are linked relative to where it is written."""
    target = out or root / layout.REPORT_FILE
    if target.is_dir():
        target = target / layout.REPORT_FILE
    text = render_report(root, target.parent)  # refuses a folder that is not a session
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(target.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, target)
    return target
