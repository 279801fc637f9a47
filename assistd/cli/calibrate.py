"""``assistd calibrate``: the camera to the arm's base (handeye), the symbol reader to your
own blocks (symbols)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from assistd.cli.common import ConfigOption, _fail, _load, _setup_logging
from assistd.errors import AssistdError, ConfigError

calibrate_app = typer.Typer(
    help="Calibrate to this robot: handeye (the camera to the arm's base) or symbols (the "
    "symbol reader to your own blocks). Without a subcommand, the options below run the "
    "hand-eye calibration (as 'assistd calibrate handeye').",
    invoke_without_command=True,
    no_args_is_help=True,
    rich_markup_mode=None,
)

PosesOption = Annotated[
    int | None,
    typer.Option("--poses", help="Poses to generate (default: handeye.poses).", min=3),
]
HandEyeOutOption = Annotated[
    Path | None,
    typer.Option("--out", "-o", help="Where to write (default: the config's camera_to_base.json)."),
]
VerifyOption = Annotated[
    bool,
    typer.Option("--verify", help="Then hover over detected table objects; report mm."),
]


@calibrate_app.callback()
def _calibrate(
    ctx: typer.Context,
    config: Annotated[
        Path | None,
        typer.Option("--config", "-c", help="TOML config file (hand-eye, without a subcommand)."),
    ] = None,
    poses: PosesOption = None,
    out: HandEyeOutOption = None,
    verify: VerifyOption = False,
) -> None:
    if ctx.invoked_subcommand is not None:
        if config is not None or poses is not None or out is not None or verify:
            _fail(
                ConfigError(
                    f"options go after the subcommand: assistd calibrate "
                    f"{ctx.invoked_subcommand} --config FILE ..."
                )
            )
        return
    if config is None:
        _fail(ConfigError("assistd calibrate: --config FILE is required (see --help)"))
    _calibrate_handeye(config, poses, out, verify)


@calibrate_app.command("handeye")
def calibrate_handeye(
    config: ConfigOption,
    poses: PosesOption = None,
    out: HandEyeOutOption = None,
    verify: VerifyOption = False,
) -> None:
    """Hand-eye calibration (eye-to-hand) with the ArUco marker on the gripper ([handeye]).

    The arm visits poses spread in position and orientation; the camera finds the marker at
    each; OpenCV's solver estimates camera-to-base, written with its residuals and provenance.
    With arm.kind and camera.kind = "sim" it runs in the simulator."""
    _calibrate_handeye(config, poses, out, verify)


def _calibrate_handeye(config: Path, poses: int | None, out: Path | None, verify: bool) -> None:
    cfg = _load(config)
    _setup_logging(cfg)
    from assistd.calibrate.handeye.command import run_calibration

    try:
        import asyncio

        outcome = asyncio.run(run_calibration(cfg, poses=poses, out=out, verify_after=verify))
    except AssistdError as exc:
        _fail(exc)
    typer.echo(str(outcome))
    raise typer.Exit(0 if outcome.ok else 1)


@calibrate_app.command("symbols")
def calibrate_symbols(
    config: ConfigOption,
    labels: Annotated[
        str | None,
        typer.Option(
            "--labels",
            help='Label the blocks without asking, by table number: "1=5,2=+,3=." (. skips '
            "a block that is not a symbol block; blocks not named keep their reading, or are "
            "skipped when not read).",
        ),
    ] = None,
    yes: Annotated[
        bool,
        typer.Option(
            "--yes", "-y", help="Accept every reading without asking (unread blocks are skipped)."
        ),
    ] = False,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            "-o",
            help="Folder to store the faces in (default: symbols/ in calibration.dir, where "
            "the daemon finds them).",
        ),
    ] = None,
    image: Annotated[
        Path, typer.Option("--image", help="Where to write the marked image (PNG).")
    ] = Path("symbols-read.png"),
    warmup: Annotated[
        int, typer.Option("--warmup", help="Frames dropped before the one read.", min=0)
    ] = 10,
) -> None:
    """Teach the symbol reader your own blocks, in one step.

    Lay the blocks out on the table in view of the camera. One frame is read and parsed; the
    marked image (--image) and a numbered table show what the reader read. For each block:
    Enter accepts the reading, a symbol corrects it (0-9 + - * / =, or × ÷ −, plus minus
    times divide equals), "." skips it. Each labelled block's top face is stored as
    <folder>/<name>.png (faces of symbols not taught now are kept; of two blocks with the
    same label, the face with more contrast), then the frame is read again with them. Exit
    0 when every labelled block then reads as labelled, 1 when some do not, 2 on bad input."""

    cfg = _load(config)
    _setup_logging(cfg, level="warning")
    from assistd.calibrate import symbol_faces as teach
    from assistd.calibrate.symbol_labels import parse_labels

    try:
        parsed_labels = parse_labels(labels) if labels is not None else None
        ok = teach.teach_symbols(
            cfg,
            labels=parsed_labels,
            accept_all=yes,
            out=out,
            image=image,
            warmup=warmup,
            ask=lambda prompt: str(typer.prompt(prompt, default="", show_default=False)),
            say=typer.echo,
        )
    except typer.Abort:
        typer.echo("error: input ended before every block had its answer", err=True)
        raise typer.Exit(2) from None
    except AssistdError as exc:
        _fail(exc)
    raise typer.Exit(0 if ok else 1)
