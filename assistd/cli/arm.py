"""``assistd arm``: bring-up with the controller's own code (:mod:`assistd.arm_command`)."""

from __future__ import annotations

import enum
from collections.abc import Callable, Coroutine
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import typer

from assistd.cli.common import _fail, _load_or_default, _setup_logging
from assistd.errors import AssistdError

if TYPE_CHECKING:
    from assistd.arms.base import Arm
    from assistd.config import Config

arm_app = typer.Typer(
    help="Arm bring-up with the controller's own code: status, home, gripper, pick-place. "
    "Which arm: --sim the firmware emulator, --port P the myCobot on P, else the config's "
    "arm.kind; kind none is a dry run that says DRY RUN and moves nothing.",
    no_args_is_help=True,
)


@dataclass(frozen=True)
class _ArmOptions:
    config: Config
    port: str | None
    baud: int | None

    @property
    def dry_run(self) -> bool:
        return self.config.arm.kind == "none"


@arm_app.callback()
def _arm_options(
    ctx: typer.Context,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", "-c", help="Arm, calibration and safety settings (default: built-in)."
        ),
    ] = None,
    port: Annotated[
        str | None,
        typer.Option(help="Serial port of the myCobot to drive (default: arm.port of --config)."),
    ] = None,
    baud: Annotated[
        int | None, typer.Option(help="Baud rate (default: arm.baud; JetCobot 1000000).", min=1)
    ] = None,
    sim: Annotated[
        bool, typer.Option("--sim", help="Use the firmware emulator (arm.kind = sim).")
    ] = False,
) -> None:
    cfg = _load_or_default(config)
    kind = "sim" if sim else "mycobot" if port is not None else cfg.arm.kind
    cfg = cfg.model_copy(update={"arm": cfg.arm.model_copy(update={"kind": kind})})
    _setup_logging(cfg)
    ctx.obj = _ArmOptions(cfg, port, baud)


def _arm_run(
    ctx: typer.Context, command: Callable[[_ArmOptions, Arm | None], Coroutine[Any, Any, object]]
) -> None:
    """Run one bring-up command: exit 0 with its report, 1 when the arm failed, 2 on bad input
    (config, calibration, a target the safety limits refuse). A dry run (arm.kind "none")
    says DRY RUN before and after, and prints the commands it would have sent, not a report
    of motion that never happened."""
    from assistd.arms.dry_run import DryRunArm
    from assistd.errors import ArmError
    from assistd.execution.safety_limits import SafetyViolation

    options: _ArmOptions = ctx.obj
    dry = DryRunArm() if options.dry_run else None
    if dry is not None:
        typer.echo(
            "DRY RUN: arm.kind is none, so nothing is sent to any arm "
            "(--port P drives the myCobot on P, --sim the emulator)"
        )

    async def go() -> object:
        if dry is not None:
            await dry.connect()
        return await command(options, dry)

    try:
        import asyncio

        result = asyncio.run(go())
    except SafetyViolation as exc:
        typer.echo(f"error: refused before moving: {exc}", err=True)
        raise typer.Exit(2) from None
    except ArmError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(1) from None
    except AssistdError as exc:
        _fail(exc)
    except KeyboardInterrupt:
        typer.echo("interrupted: the arm was told to stop", err=True)
        raise typer.Exit(130) from None
    if dry is None:
        typer.echo(str(result))
        return
    sent = "\n".join(f"  {line}" for line in dry.described) or "  (none)"
    typer.echo(
        f"DRY RUN: nothing moved and nothing was measured; would have sent "
        f"{len(dry.commands)} command(s):\n{sent}"
    )


@arm_app.command("status")
def arm_status_cmd(ctx: typer.Context) -> None:
    """Connect and print angles, tool pose, gripper and power."""
    from assistd.arm_command import arm_status

    _arm_run(ctx, lambda o, arm: arm_status(o.config, arm, port=o.port, baud=o.baud))


@arm_app.command("home")
def arm_home_cmd(ctx: typer.Context) -> None:
    """Go to the observation pose (out of the camera's view of the work area)."""
    from assistd.arm_command import arm_home

    _arm_run(ctx, lambda o, arm: arm_home(o.config, arm, port=o.port, baud=o.baud))


class GripperAction(str, enum.Enum):
    open = "open"
    close = "close"


@arm_app.command("gripper")
def arm_gripper_cmd(
    ctx: typer.Context,
    action: Annotated[GripperAction, typer.Argument(help="open or close")],
) -> None:
    """Open or close the gripper."""
    from assistd.arm_command import arm_gripper

    which: Literal["open", "close"] = "open" if action is GripperAction.open else "close"
    _arm_run(ctx, lambda o, arm: arm_gripper(o.config, which, arm, port=o.port, baud=o.baud))


@arm_app.command("pick-place")
def arm_pick_place_cmd(
    ctx: typer.Context,
    source: Annotated[
        str, typer.Option("--from", help="Pick at X,Y: base-frame millimetres on the table.")
    ],
    target: Annotated[str, typer.Option("--to", help="Place at X,Y (base-frame mm).")],
) -> None:
    """Pick at --from and place at --to with the controller's primitives (checked first)."""
    from assistd.arm_command import arm_pick_place, parse_xy

    try:
        source_mm, target_mm = parse_xy(source), parse_xy(target)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    _arm_run(
        ctx,
        lambda o, arm: arm_pick_place(
            o.config, source_mm, target_mm, arm, port=o.port, baud=o.baud
        ),
    )
