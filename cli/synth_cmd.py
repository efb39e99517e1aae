"""``lmaps synth milling|pivot|compliance``: synthetic recordings with known truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from lmaps.cli._common import emit_json, sub_app

app = sub_app("Synthetic recordings (MCAP + audio + truth.h5) from the simulation.")

Out = Annotated[Path, typer.Option("-o", "--output", help="Output folder (created).")]
Seed = Annotated[int, typer.Option("--seed", min=0, help="Random seed; same seed, same files.")]
Config = Annotated[Path | None, typer.Option("--config", exists=True, dir_okay=False,
                                             help="TOML file of parameters (sections as in "
                                                  "docs/synthetic-data.md).")]
Set = Annotated[list[str] | None, typer.Option("--set", help="Override one parameter: "
                                               "SECTION.KEY=VALUE (TOML value), repeatable.")]
Json = Annotated[bool, typer.Option("--json", help="Print the files written as JSON.")]


def _load(kind: str, config: Path | None, sets: list[str] | None,
          extra: dict[str, Any]) -> tuple[Any, dict[str, Any], str]:
    import tomllib

    from lmaps.errors import InputError
    from lmaps.synthesis.config import CONFIGS, dotted_to_nested, with_overrides

    cfg = CONFIGS[kind]()
    config_hash = ""
    if config is not None:
        import hashlib

        raw = config.read_bytes()
        config_hash = hashlib.sha256(raw).hexdigest()
        try:
            doc = tomllib.loads(raw.decode())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
            raise InputError(f"{config}: not a valid TOML file ({err})") from err
        cfg = with_overrides(cfg, doc)
    pairs: dict[str, Any] = {}
    for item in sets or []:
        key, sep, text = item.partition("=")
        if not sep or not key.strip():
            raise InputError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        try:
            value = tomllib.loads(f"v = {text}")["v"]
        except tomllib.TOMLDecodeError:
            value = text
        pairs[key.strip()] = value
    pairs.update(extra)
    cfg = with_overrides(cfg, dotted_to_nested(pairs))
    return cfg, pairs, config_hash


def _run(kind: str, output: Path, seed: int, config: Path | None, sets: list[str] | None,
         as_json: bool, extra: dict[str, Any]) -> None:
    from lmaps.formats.provenance import Provenance
    from lmaps.formats.synth_writer import write_session
    from lmaps.synthesis import calibration_sessions, milling
    from lmaps.synthesis.config import to_dict

    cfg, pairs, config_hash = _load(kind, config, sets, extra)
    if kind == "milling":
        session = milling.milling_session(cfg, seed)
    elif kind == "pivot":
        session = calibration_sessions.pivot_session(cfg, seed)
    else:
        session = calibration_sessions.compliance_session(cfg, seed)
    # No absolute paths or clock times: the same seed and parameters give the same bytes.
    cmd = f"lmaps synth {kind} --seed {seed}" + (f" --config {config.name}" if config else "")
    cmd += "".join(f" --set {k}={v}" for k, v in sorted(pairs.items()))
    inputs = ((config.name, config_hash),) if config is not None else ()
    prov = Provenance(command_line=cmd, parameters={"kind": kind, "seed": seed, **to_dict(cfg)},
                      inputs=inputs)
    audio = getattr(cfg, "audio", None)
    files = write_session(
        output, session, prov, cfg.topics,
        audio_format=audio.file_format if audio else "flac",
        audio_in_mcap=audio.in_mcap if audio else True,
        audio_block=audio.block if audio else 1024, tf=cfg.robot.tf)
    if as_json:
        emit_json({"kind": kind, "seed": seed, "output": str(output),
                   "files": [str(f) for f in files],
                   "topics": {"pose": cfg.topics.pose, "force": cfg.topics.force,
                              "audio": cfg.topics.audio if audio else None,
                              "labels": cfg.topics.labels, "tf": "/tf" if cfg.robot.tf else None}})
    else:
        for f in files:
            typer.echo(str(f))


@app.command("milling")
def milling_cmd(
    output: Out,
    path: Annotated[str | None, typer.Option("--path", help="raster or brownian "
                                             "(default: the config's, raster).")] = None,
    seed: Seed = 0,
    config: Config = None,
    sets: Set = None,
    as_json: Json = False,
) -> None:
    """A milling session: flange poses, F/T, audio, contact-state labels, truth.h5."""
    extra: dict[str, Any] = {}
    if path is not None:
        if path not in ("raster", "brownian"):
            raise typer.BadParameter(f"expected raster or brownian, got {path!r}",
                                     param_hint="--path")
        extra["path.kind"] = path
    _run("milling", output, seed, config, sets, as_json, extra)


@app.command("pivot")
def pivot_cmd(output: Out, seed: Seed = 0, config: Config = None, sets: Set = None,
              as_json: Json = False) -> None:
    """A pivot-calibration session: the tip in a divot, the tool tilted through a cone."""
    _run("pivot", output, seed, config, sets, as_json, {})


@app.command("compliance")
def compliance_cmd(output: Out, seed: Seed = 0, config: Config = None, sets: Set = None,
                   as_json: Json = False) -> None:
    """A compliance session: approaches to a rigid obstacle until |F| exceeds 30 N."""
    _run("compliance", output, seed, config, sets, as_json, {})
