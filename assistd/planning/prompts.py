"""The prompts in ``prompts/``: loading, building chat messages, and the prompt version.

Files (all UTF-8 text):

``system.md``                      the contract and the primitives; ``{observation_block}`` is
                                   replaced by the mode's block, ``{schema}`` by the JSON Schema
``mode_<mode>.md``                 one block per mode (proposed, post_only, always_on,
                                   request_driven): the observation format and paradigm
``request_driven_instruction.txt`` the one-sentence user instruction of request_driven
``reask.md``                       the follow-up after an unusable answer (``{reason}``)
``replan.md``                      the note of a re-plan after a failed execution (``{plan}``:
                                   the actions executed, ``{outcome}``: what verification saw)
``history.md``                     the note carrying the robot's recent assists and what the
                                   person undid (``{history}``, :mod:`assistd.planning.history`);
                                   a folder without one uses the shipped note
``user.toml``                      captions and framing of the user message

The user message interleaves captions and images (base64 JPEG data URLs), then lists every
object ID with its anchor as JSON, then (request_driven) the instruction, then the notes of a
re-plan and of the assist history when there are any.

The prompt version of a mode is a hash of everything the model is told that is not the event
itself: the rendered system prompt (schema included), the user-message framing, the
instruction and the re-ask. It is recorded with every decision, so a change to any prompt file
shows up as a new version in the sessions that used it.
"""

from __future__ import annotations

import base64
import hashlib
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from assistd.errors import ConfigError
from assistd.package_data import PROMPTS_DIR
from assistd.planning.base import CLIP_PREFIX, MODES, PRE, Mode, PayloadObject
from assistd.planning.contract import schema_text

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on JetPack 6's Python 3.10
    import tomli as tomllib

DEFAULT_DIR = PROMPTS_DIR
"""The shipped ``prompts/`` folder (inside the installed package)."""

_USER_KEYS = (
    "pre_caption",
    "post_caption_pair",
    "post_caption_single",
    "clip_caption",
    "clip_post_caption",
    "objects_intro",
    "instruction_intro",
    "closing",
)
_REASK_ANSWER_CHARS = 2000
"""How much of an unusable answer is quoted back in a re-ask (bounded: it costs tokens)."""

Message = dict[str, Any]


def _read(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        raise ConfigError(f"{path}: prompt file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read prompt file: {exc}") from exc


def data_url(jpeg: bytes) -> str:
    return "data:image/jpeg;base64," + base64.b64encode(jpeg).decode("ascii")


def elide_images(value: Any) -> Any:
    """A copy of a request body with every data URL replaced by its size and digest, for the
    session records (the images themselves are saved as files beside them)."""
    if isinstance(value, dict):
        return {k: elide_images(v) for k, v in value.items()}
    if isinstance(value, list):
        return [elide_images(v) for v in value]
    if isinstance(value, str) and value.startswith("data:image/"):
        head, _, b64 = value.partition(",")
        raw = base64.b64decode(b64)
        return f"{head},<{len(raw)} bytes sha256:{hashlib.sha256(raw).hexdigest()[:16]}>"
    return value


@dataclass(frozen=True)
class PromptSet:
    """The loaded prompt files."""

    system: str
    blocks: dict[Mode, str]
    instruction: str
    reask_template: str
    replan_template: str
    user: dict[str, str]
    directory: Path
    history_template: str = "{history}"

    @classmethod
    def load(cls, directory: Path | None = None) -> PromptSet:
        root = directory or DEFAULT_DIR
        system = _read(root / "system.md")
        for marker in ("{observation_block}", "{schema}"):
            if marker not in system:
                raise ConfigError(f"{root / 'system.md'}: the placeholder {marker} is missing")
        blocks = {mode: _read(root / f"mode_{mode}.md") for mode in MODES}
        reask = _read(root / "reask.md")
        if "{reason}" not in reask:
            raise ConfigError(f"{root / 'reask.md'}: the placeholder {{reason}} is missing")
        replan = _read(root / "replan.md")
        for marker in ("{plan}", "{outcome}"):
            if marker not in replan:
                raise ConfigError(f"{root / 'replan.md'}: the placeholder {marker} is missing")
        user_path = root / "user.toml"
        try:
            user_data = tomllib.loads(_read(user_path))
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"{user_path}: not valid TOML: {exc}") from exc
        missing = [k for k in _USER_KEYS if not isinstance(user_data.get(k), str)]
        if missing:
            raise ConfigError(f"{user_path}: missing text for {', '.join(missing)}")
        user = {k: str(user_data[k]) for k in _USER_KEYS}
        instruction = _read(root / "request_driven_instruction.txt")
        # Optional, so that a prompt folder written before the assist memory still loads.
        history_path = root / "history.md"
        if not history_path.is_file():
            history_path = DEFAULT_DIR / "history.md"
        history = _read(history_path)
        if "{history}" not in history:
            raise ConfigError(f"{history_path}: the placeholder {{history}} is missing")
        return cls(system, blocks, instruction, reask, replan, user, root, history)

    # --- text ---------------------------------------------------------------------------

    def system_prompt(self, mode: Mode) -> str:
        return self.system.replace("{observation_block}", self.blocks[mode]).replace(
            "{schema}", schema_text()
        )

    def version(self, mode: Mode) -> str:
        """16 hex digits of SHA-256 over everything but the event (see the module docs)."""
        material = {
            "mode": mode,
            "system": self.system_prompt(mode),
            "user": self.user,
            "instruction": self.instruction if mode == "request_driven" else "",
            "reask": self.reask_template,
            "replan": self.replan_template,
            "history": self.history_template,
        }
        canonical = json.dumps(material, sort_keys=True, ensure_ascii=False)
        return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:16]

    def _caption(self, mode: Mode, label: str, index: int, count: int) -> str:
        if label == PRE:
            return self.user["pre_caption"]
        if label.startswith(CLIP_PREFIX):
            return self.user["clip_caption"].format(index=index + 1, count=count)
        if mode == "proposed":
            return self.user["post_caption_pair"]
        if mode == "always_on":
            return self.user["clip_post_caption"].format(count=count)
        return self.user["post_caption_single"]

    # --- messages -----------------------------------------------------------------------

    def messages(
        self,
        mode: Mode,
        images: Sequence[tuple[str, bytes]],
        objects: Sequence[PayloadObject],
        *,
        image_detail: str | None = None,
        failed: tuple[str, str] | None = None,
        history: str = "",
    ) -> list[Message]:
        """The chat messages of the first question for one event; ``failed`` (the executed
        actions, what verification saw) makes it a re-plan; ``history`` (the text of an
        :class:`~assistd.planning.history.AssistHistory`) is told in its note."""
        parts: list[dict[str, Any]] = []
        for index, (label, jpeg) in enumerate(images):
            parts.append({"type": "text", "text": self._caption(mode, label, index, len(images))})
            image: dict[str, Any] = {"url": data_url(jpeg)}
            if image_detail is not None:
                image["detail"] = image_detail
            parts.append({"type": "image_url", "image_url": image})
        id_list = json.dumps([o.as_json() for o in objects])
        parts.append({"type": "text", "text": f"{self.user['objects_intro']}\n{id_list}"})
        if mode == "request_driven":
            parts.append(
                {"type": "text", "text": f"{self.user['instruction_intro']} {self.instruction}"}
            )
        if failed is not None:
            plan, outcome = failed
            note = self.replan_template.replace("{plan}", plan).replace("{outcome}", outcome)
            parts.append({"type": "text", "text": note})
        if history:
            parts.append(
                {"type": "text", "text": self.history_template.replace("{history}", history)}
            )
        parts.append({"type": "text", "text": self.user["closing"]})
        return [
            {"role": "system", "content": self.system_prompt(mode)},
            {"role": "user", "content": parts},
        ]

    def reask(self, messages: list[Message], answer: str | None, reason: str) -> list[Message]:
        """The conversation extended by the unusable answer (quoted, bounded) and a re-ask."""
        extended = list(messages)
        if answer and answer.strip():
            extended.append({"role": "assistant", "content": answer[:_REASK_ANSWER_CHARS]})
        extended.append(
            {"role": "user", "content": self.reask_template.replace("{reason}", reason)}
        )
        return extended
