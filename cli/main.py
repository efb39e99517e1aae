"""The ``lmaps`` command. Sub-command modules import only typer at module level, so that
``lmaps --help`` stays fast; numpy, h5py, scipy and friends load inside the commands."""

from __future__ import annotations

from typing import Annotated

import typer

from lmaps import __version__
from lmaps.cli import build_cmd, calibrate_cmd, compliance_cmd, map_cmd, pipeline_cmd, simulate_cmd
from lmaps.cli._common import LmapsGroup

app = typer.Typer(
    cls=LmapsGroup,
    help="Maps from tool-based local sensors: ingest logs, classify, calibrate, build and "
    "score voxel maps with label histories.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"lmaps {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: Annotated[
        bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version.")
    ] = False,
) -> None:
    """lmaps: maps from local sensors."""


app.add_typer(map_cmd.app, name="map")
__import__("lmaps.cli.plot_cmd", fromlist=["register"]).register(app, map_cmd.app)  # map plot, session plot
# Further command groups register here, one line each.
app.add_typer(__import__("lmaps.cli.classify_cmd", fromlist=["app"]).app, name="classify")
app.add_typer(__import__("lmaps.cli.synth_cmd", fromlist=["app"]).app, name="synth")
__import__("lmaps.cli.ingest_cmd", fromlist=["register"]).register(app)  # inspect, ingest
app.add_typer(calibrate_cmd.app, name="calibrate")
app.add_typer(compliance_cmd.app, name="compliance")
app.command("simulate")(simulate_cmd.simulate)
app.command("score")(simulate_cmd.score_cmd)
app.add_typer(simulate_cmd.experiment_app, name="experiment")
app.command("build")(build_cmd.build)
app.command("pipeline")(pipeline_cmd.pipeline)
app.add_typer(__import__("lmaps.cli.navigate_cmd", fromlist=["app"]).app, name="navigate")
__import__("lmaps.cli.register_cmd", fromlist=["register"]).register(app)
app.add_typer(__import__("lmaps.cli.removal_cmd", fromlist=["app"]).app, name="removal")


def run() -> None:
    """The console entry point: usage errors, interrupts and termination as one line each."""
    import signal
    import sys

    from typer._click.exceptions import ClickException, NoArgsIsHelpError
    from typer.exceptions import Abort

    # SIGTERM (timeouts, service managers) unwinds like an error, so no temp file is left.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    try:
        code = app(standalone_mode=False)
    except NoArgsIsHelpError as err:
        typer.echo(err.ctx.get_help() if err.ctx else "lmaps --help")
        sys.exit(0)
    except ClickException as err:
        where = f"{err.ctx.command_path}: " if getattr(err, "ctx", None) else ""  # type: ignore[attr-defined]
        message = " ".join(err.format_message().split())
        typer.echo(f"error: {where}{message}", err=True)
        sys.exit(3 if "does not exist" in message else 2)
    except (KeyboardInterrupt, Abort):
        typer.echo("error: interrupted", err=True)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)
