"""Builds the planner a config names (``planner.kind``)."""

from __future__ import annotations

from assistd.config import Config, resolve_api_key
from assistd.errors import ConfigError
from assistd.geometry.calibration import Calibration
from assistd.logs import register_secret
from assistd.planning.base import Planner
from assistd.planning.prompts import PromptSet
from assistd.planning.validate import GroundCheck


def open_planner(
    config: Config,
    *,
    ground_check: GroundCheck | None = None,
    calibration: Calibration | None = None,
) -> Planner | None:
    """The configured planner, or None for ``kind = "none"`` (detect events only).

    ConfigError when what the planner needs is missing: the calibration (rules), the recorded
    session (replay), the prompt files (openai). The API key is registered with the log
    redaction before any request is made.
    """
    planner = config.planner
    if planner.kind == "none":
        return None
    if planner.kind == "rules":
        from assistd.geometry.calibration import load_from_config
        from assistd.planning.rules import RulesPlanner

        return RulesPlanner(
            calibration or load_from_config(config.calibration),
            min_symbol_confidence=planner.min_symbol_confidence,
            ground_check=ground_check,
        )
    if planner.kind == "replay":
        from assistd.planning.replay import ReplayPlanner

        if planner.replay_session is None:
            raise ConfigError("planner.kind = 'replay' needs planner.replay_session")
        return ReplayPlanner.from_session(
            planner.replay_session,
            prompts=PromptSet.load(planner.prompts_dir),
            ground_check=ground_check,
        )
    from assistd.planning.vlm_planner import VlmPlanner

    key = resolve_api_key(planner)
    if key is not None:
        register_secret(key.get_secret_value())
    return VlmPlanner(planner, key, ground_check=ground_check)
