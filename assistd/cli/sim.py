"""``assistd sim``: the simulated workspace's scenarios, pictures and recordings."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from assistd.cli.common import _fail
from assistd.errors import AssistdError, ConfigError

sim_app = typer.Typer(help="The simulated workspace: scenarios, pictures, recordings.")


@sim_app.command("list")
def sim_list(
    suite: Annotated[str, typer.Option(help="Suite: sim40, smoke or demo.")] = "sim40",
) -> None:
    """List a suite's scenarios: label, expression, and what makes the scene richer."""
    from assistd.sim.scenarios import suite as load_suite

    try:
        scenarios = load_suite(suite)
    except (AssistdError, KeyError, ValueError) as exc:
        _fail(ConfigError(f"--suite {suite}: {exc}"))
    for scenario in scenarios:
        line = f"{scenario.id:32s} {scenario.label:10s} {scenario.expression:10s}"
        typer.echo(f"{line} {', '.join(scenario.richer())}".rstrip())


@sim_app.command("export")
def sim_export(
    scenario: Annotated[str, typer.Option(help="Scenario id or suite name.")] = "demo",
    out: Annotated[Path, typer.Option("--out", "-o", help="Recording to write (.db3).")] = Path(
        "sim.db3"
    ),
    seconds: Annotated[
        float | None, typer.Option(help="Length; default: the whole scenario.", min=0.1)
    ] = None,
    fps: Annotated[int, typer.Option(min=1, max=90)] = 30,
    scale: Annotated[
        float,
        typer.Option(
            help="Frame scale: 0.5 gives 320x240 (a .db3 of 640x480 noisy "
            "frames costs ~0.7 MB a frame).",
            min=0.05,
            max=1.0,
        ),
    ] = 1.0,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Write a scenario as a RealSense recording, with its ground truth beside it (.truth.json)."""
    from assistd.sim.export import export_scenario

    try:
        truth = export_scenario(scenario, out, fps=fps, seconds=seconds, seed=seed, scale=scale)
    except (KeyError, ValueError) as exc:
        _fail(ConfigError(f"--scenario {scenario}: {exc}"))
    except AssistdError as exc:
        _fail(exc)
    changes = sum(1 for a in truth.actions if a.world_changed)
    typer.echo(
        f"wrote {out}: {len(truth.frames)} frames of {truth.width}x{truth.height} at {fps} FPS, "
        f"{changes} world-changing actions"
    )


@sim_app.command("snapshot")
def sim_snapshot(
    scenario: Annotated[str, typer.Option(help="Scenario id or suite name.")] = "demo",
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG to write.")] = Path("sim.png"),
    state: Annotated[
        str, typer.Option(help="initial or final (after the person acted).")
    ] = "final",
    seed: Annotated[int, typer.Option(help="Noise seed.")] = 0,
) -> None:
    """Render a scenario's colour and depth side by side to a PNG."""
    from assistd.sim.snapshot import write_snapshot

    if state not in ("initial", "final"):
        _fail(ConfigError(f"--state {state!r}: expected 'initial' or 'final'"))
    try:
        path = write_snapshot(
            scenario, out, state="final" if state == "final" else "initial", seed=seed
        )
    except (AssistdError, KeyError, ValueError) as exc:
        _fail(ConfigError(f"--scenario {scenario}: {exc}"))
    typer.echo(f"wrote {path}")
