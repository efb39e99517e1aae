"""The pipeline as a task graph, run serially, on local processes or on a Dask cluster.

The steps that need other recordings come first: every recording's ingest, the calibration
(the pivot's session), the compliance (its session and the tool), the label check (every
session) and, per milling recording, its classifiers' training (the other labelled
sessions). Then each milling recording's apply, fuse, build, score and evaluation is one
task, independent of the others, and so is its section of the report (its figures).
Tasks are picklable: a top-level function of frozen records (:class:`BatchSettings`,
:class:`Task`) and its inputs' results; they read and write by path, so a cluster's workers
need the input and output folders on a shared file system.

A failing task fails the tasks that need it (``needs``); tasks that only wait for it
(``after``: the training recordings' ingests) go on without it. Results are gathered in
graph order, whatever the order they finished in, so the outputs do not depend on ``jobs``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lmaps.errors import InputError, LmapsError
from lmaps.workflow._step import NO_REPORT
from lmaps.workflow.batch_cache import BatchRun, StepCache, TrainingDoneError, TrainingRun
from lmaps.workflow.manifest import Manifest
from lmaps.workflow.manifest_navigation import NavigationSpec

__all__ = ["BatchSettings", "Outcome", "Task", "execute", "graph", "run_task"]


@dataclass(frozen=True)
class BatchSettings:
    """What every task needs: the manifest, the output folder and the pipeline's settings."""

    manifest: Manifest
    out: Path
    blueprint: tuple[float, float, float] | None
    opt: str
    voxel: float
    force_model: Path | None
    audio_model: Path | None
    removal_law: Path | None
    cache: StepCache | None = None
    navigation: NavigationSpec | None = None
    smooth: str = "none"


@dataclass(frozen=True)
class Task:
    """One node: ``kind`` (ingest, calibrate, compliance, labels, train, milling, removal, report) on
    ``recording``; it runs once ``needs`` succeeded and ``after`` ended either way."""

    key: str
    kind: str
    recording: str | None = None
    needs: tuple[str, ...] = ()
    after: tuple[str, ...] = ()

    def describe(self) -> str:
        deps = ", ".join(self.needs) or "nothing"
        return f"{self.key} <- {deps}" + (f" (after {', '.join(self.after)})" if self.after else "")


@dataclass(frozen=True)
class Outcome:
    """What a task gave: its value, or the one-line error that failed it."""

    key: str
    value: Any = None
    error: str | None = None
    exception: BaseException | None = None
    lines: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    skipped: int = 0
    ran: int = 0
    seconds: float = 0.0
    fatal: bool = field(default=False)


def graph(manifest: Manifest) -> tuple[Task, ...]:
    """The pipeline's tasks in the order their results are gathered (dependencies first)."""
    ingests = tuple(f"ingest:{r.name}" for r in manifest.recordings)
    tasks = [Task(k, "ingest", r.name) for k, r in zip(ingests, manifest.recordings, strict=True)]
    global_needs: list[str] = ["labels"]
    pivot = next(iter(manifest.by_role("pivot")), None)
    if pivot is not None:
        tasks.append(Task("calibrate", "calibrate", pivot.name, needs=(f"ingest:{pivot.name}",)))
        global_needs.append("calibrate")
    comp = next(iter(manifest.by_role("compliance")), None)
    if comp is not None:
        needs = (f"ingest:{comp.name}", *(("calibrate",) if pivot is not None else ()))
        tasks.append(Task("compliance", "compliance", comp.name, needs=needs))
        global_needs.append("compliance")
    tasks.append(Task("labels", "labels", after=ingests))
    milling = manifest.by_role("milling")
    for m in milling:
        own = f"ingest:{m.name}"
        others = tuple(k for k in ingests if k != own)
        tasks.append(Task(f"train:{m.name}", "train", m.name, needs=(own, "labels"), after=others))
        needs = (own, f"train:{m.name}", *global_needs[1:])
        tasks.append(Task(f"milling:{m.name}", "milling", m.name, needs=needs, after=others))
    for m in milling:  # the removal law is fitted on the other milled recordings
        own = f"ingest:{m.name}"
        others = tuple(o.name for o in milling if o.name != m.name)
        tasks.append(Task(f"removal:{m.name}", "removal", m.name, needs=(own, f"milling:{m.name}"),
                          after=(*(f"ingest:{n}" for n in others), *(f"milling:{n}" for n in others))))
        tasks.append(Task(f"report:{m.name}", "report", m.name, needs=(own, f"milling:{m.name}"),
                          after=(f"removal:{m.name}",)))
    return tuple(tasks)


def run_task(settings: BatchSettings, task: Task, inputs: dict[str, Any]) -> Outcome:
    """Run one task (in this process or a worker); never raises: a failure is an Outcome."""
    from lmaps.workflow import pipeline as p
    from lmaps.workflow.pipeline_milling import Context, milling_run

    t0 = time.perf_counter()
    m, out = settings.manifest, settings.out
    run_cls = TrainingRun if task.kind == "train" else BatchRun
    run = run_cls(m, NO_REPORT, lambda n: None, settings.cache)
    spec = next((r for r in m.recordings if r.name == task.recording), None)
    value: Any = None
    try:
        recordings = tuple(v for k, v in inputs.items() if k.startswith("ingest:"))
        recordings = tuple(sorted(recordings, key=lambda r: [x.name for x in m.recordings].index(r.name)))
        by_name = {r.name: r for r in recordings}
        if task.kind == "ingest":
            assert spec is not None
            value = p._ingest(run, spec, out)
        elif task.kind == "calibrate":
            assert spec is not None
            value = p._calibrate(run, by_name[spec.name], spec, settings.blueprint, out)
        elif task.kind == "compliance":
            assert spec is not None
            tool = inputs["calibrate"][0] if "calibrate" in inputs else None
            value = p._compliance(run, by_name[spec.name], spec, tool, out)
        elif task.kind == "labels":
            p._check_class_map(m, recordings)
        elif task.kind == "report":
            from lmaps.workflow.report import milling_section

            assert spec is not None
            value = milling_section(out, by_name[spec.name].session, inputs[f"milling:{spec.name}"],
                                    inputs.get(f"removal:{spec.name}"))
        elif task.kind == "removal":
            from lmaps.workflow.pipeline_removal import removal_run

            assert spec is not None
            others = tuple((v, by_name[v.name]) for k, v in inputs.items()
                           if k.startswith("milling:") and v is not None and v.name in by_name)
            value = removal_run(run, out, inputs[f"milling:{spec.name}"], by_name[spec.name].session, others,
                                settings.removal_law)
        else:
            assert spec is not None
            tool = inputs["calibrate"][0] if "calibrate" in inputs else None
            comp = inputs["compliance"][0] if "compliance" in inputs else None
            ctx = Context(run, out, recordings, tool, comp, settings.blueprint, settings.opt, settings.voxel,
                          settings.force_model, settings.audio_model, settings.navigation, settings.smooth)
            try:
                value = milling_run(ctx, by_name[spec.name], spec)
            except TrainingDoneError:
                value = None
    except LmapsError as err:
        return _failed(task, str(err), err, run, t0)
    except Exception as err:  # a bug in one recording's task must not stop the batch either
        where = m.where(spec.key) if spec is not None else task.key
        return _failed(task, f"{where}: {type(err).__name__}: {err}", LmapsError(str(err)), run, t0)
    return Outcome(task.key, value, lines=tuple(run.lines), warnings=tuple(run.warnings), skipped=run.skipped,
                   ran=run.ran, seconds=time.perf_counter() - t0)


def _failed(task: Task, message: str, err: BaseException, run: BatchRun, t0: float) -> Outcome:
    line = " ".join(message.split())
    return Outcome(task.key, error=line, exception=err, lines=tuple(run.lines), warnings=tuple(run.warnings),
                   skipped=run.skipped, ran=run.ran, seconds=time.perf_counter() - t0, fatal=task.kind == "labels")


Submit = Callable[..., Any]  # submit(fn, *args) -> a future of fn(*args); fn top-level, args picklable
WaitAny = Callable[[Iterable[Any]], Iterable[Any]]  # futures done, at least one


def execute(
    tasks: tuple[Task, ...],
    settings: BatchSettings,
    submit: Submit,
    wait_any: WaitAny,
    fail_fast: bool = False,
    on_done: Callable[[Outcome], None] = lambda o: None,
) -> dict[str, Outcome]:
    """Run the graph: submit each task once its dependencies ended. A fatal failure (the
    label check) or, with ``fail_fast``, any failure raises its error after cancelling the rest."""
    pending = list(tasks)
    running: dict[Any, Task] = {}
    done: dict[str, Outcome] = {}

    def finish(o: Outcome) -> None:
        done[o.key] = o
        on_done(o)
        if o.error is not None and (fail_fast or o.fatal):
            for f in running:
                f.cancel()
            raise o.exception if isinstance(o.exception, LmapsError) else LmapsError(o.error)

    while pending or running:
        progressed = True
        while progressed:
            progressed = False
            for t in list(pending):
                if not all(d in done for d in (*t.needs, *t.after)):
                    continue
                pending.remove(t)
                progressed = True
                failed = next((done[d] for d in t.needs if done[d].error is not None), None)
                if failed is not None:
                    finish(Outcome(t.key, error=failed.error, exception=failed.exception))
                    continue
                inputs = {d: done[d].value for d in (*t.needs, *t.after) if done[d].error is None}
                running[submit(run_task, settings, t, inputs)] = t
        if not running:
            if pending:
                raise InputError(f"the task graph has a cycle at {pending[0].key}")
            break
        for f in wait_any(list(running)):
            t = running.pop(f)
            try:
                outcome = f.result()
            except Exception as err:  # the worker itself died (killed, out of memory)
                outcome = Outcome(t.key, error=f"{t.key}: the worker failed: {type(err).__name__}: {err}",
                                  exception=LmapsError(f"{t.key}: the worker failed: {err}"))
            finish(outcome)
    return done
