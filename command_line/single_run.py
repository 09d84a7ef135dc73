# SPDX-License-Identifier: GPL-3.0-or-later
"""One run (a command line's, or a job task's): open, check, solve, write, report."""

from __future__ import annotations

import argparse
import os
import sys
import time
import traceback
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import job_files
from .exit_codes import (
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_MISMATCH,
    EXIT_MISSING,
    EXIT_OK,
    EXIT_SOLVE,
    EXIT_USAGE,
    EXIT_WRITE,
    PROGRAM,
    BatchError,
)
from .interruptions import Interrupted

if TYPE_CHECKING:  # the program hands the extension's api down (see __init__)
    from .. import api  # noqa: F401


@dataclass
class TargetWork:
    """What is solved for one target, and its figures for the report."""

    target: Any
    keys: list = field(default_factory=list)  # api.PendingShapeKey
    animation: Any = None  # api.PendingAnimation
    outcomes: list = field(default_factory=list)  # api.TransferOutcome of each key, once written
    frame_keys: list[str] = field(default_factory=list)  # the animation's keys, once written


class BatchRun:
    """One run: open, check, solve everything, then write everything."""

    def __init__(self, bpy, api, args: argparse.Namespace, inside_blender: bool) -> None:
        self.bpy, self.api, self.args = bpy, api, args
        self.inside_blender = inside_blender
        self.work: list[TargetWork] = []
        self.t_start = time.perf_counter()
        # Where the time went, for a technical director sizing a farm (docs/scale-out.md): the
        # serial parts (opening and checking, reading and setting up, writing) and the solves,
        # which run on the workers.
        self.phases: dict[str, float] = {}
        self.output = args.output.resolve()
        self.output_is_input = False
        self.written = False
        self.transfer_options = None  # api.TransferOptions, made from the arguments
        self.claims = ExitStack()  # the files held while this run writes them
        self.claimed: set[Path] = set()
        self.read_digest: str | None = None  # of a job task's scene, taken before reading it

    def say(self, line: str) -> None:
        if not self.args.quiet:
            print(line, flush=True)

    # reading and checking

    def open_scene(self) -> str:
        scene, bpy = self.args.scene, self.bpy
        if scene is None:
            if not self.inside_blender:
                raise BatchError(EXIT_USAGE, "give the .blend file to read first (see --help)")
            if not bpy.data.filepath:
                raise BatchError(
                    EXIT_USAGE, "Blender has no .blend file open: give one (see --help)"
                )
            return bpy.data.filepath
        path = scene.resolve()
        if not path.is_file():
            raise BatchError(EXIT_MISSING, f"no .blend file '{scene}'")
        try:
            bpy.ops.wm.open_mainfile(filepath=str(path), load_ui=False, use_scripts=False)
        except RuntimeError as error:
            raise BatchError(EXIT_MISSING, f"cannot read '{scene}': {_first_line(error)}") from None
        return str(path)

    def find_object(self, name: str, role: str):
        ob = self.bpy.data.objects.get(name)
        if ob is None:
            raise BatchError(EXIT_MISSING, f"no object '{name}' (the {role}) in the .blend file")
        return ob

    def check_inputs(self) -> None:
        """Every name and every pairing, before any solve (failing fast costs nothing)."""
        args, api = self.args, self.api
        self.source = self.find_object(args.source, "source")
        self.targets = [self.find_object(name, "target") for name in args.target]
        self.deformed = (
            self.find_object(args.deformed, "deformed source") if args.deformed else None
        )
        api.check_targets(self.source, self.targets, self.deformed, options=self.transfer_options)
        # Landmarks become the vertex groups a transfer reads (and the output keeps); nothing
        # is saved unless the whole run succeeds.
        for target in self.targets:
            marks = (args.landmarks or {}).get(target.name)
            if marks:
                pairs = {name: (m["source"], m["target"]) for name, m in marks.items()}
                api.set_landmarks(self.source, target, pairs)
        if args.key or args.keys or args.all_keys:
            api.matching_shape_keys(self.source, args.key or args.keys)
        if args.frames:
            api.check_frames(args.frames)
        self.check_writable()

    def check_writable(self) -> None:
        """Every file this run would write can be written (before any solve)."""
        paths = {"output": self.output}
        if self.args.report is not None:
            paths["report"] = self.args.report.resolve()
        if self.args.frames and not self.args.as_shape_keys:
            if not self.cache_folder().is_dir():
                raise BatchError(EXIT_WRITE, f"no folder '{self.cache_folder()}' for the caches")
            for target in self.targets:
                paths[f"point cache of '{target.name}'"] = self.cache_path(target)
        self.api.check_output_paths(paths)
        self.claim({what: path for what, path in paths.items() if what != "report"})

    def claim(self, paths: dict[str, Path]) -> None:
        """Hold ``paths`` until the run and its report are done (api.claim_outputs)."""
        new = {what: path for what, path in paths.items() if path not in self.claimed}
        self.claims.enter_context(self.api.claim_outputs(new))
        self.claimed.update(new.values())

    def cache_folder(self) -> Path:
        return (self.args.cache_dir or self.output.parent).resolve()

    def cache_path(self, target) -> Path:
        return self.api.target_cache_path(self.cache_folder() / f"{self.output.stem}.pc2", target)

    # solving

    def options(self):
        """The arguments' transfer options (the command line bears the options' names)."""
        names = self.api.TransferOptions.names()
        values = {name: getattr(self.args, name) for name in names}
        return self.api.TransferOptions.from_dict(values)

    def solve(self) -> None:
        """Every key of every target solved at once (on ``--workers`` processes), then each
        target's animation, frame after frame."""
        args, api, options = self.args, self.api, self.transfer_options
        plans = []
        for target in self.targets:
            self.work.append(TargetWork(target))
            if args.key:
                plans += [
                    api.plan_shape_key(self.source, key, target, name=args.name, options=options)
                    for key in args.key
                ]
            elif args.deformed:
                plans.append(
                    api.plan_shape_key(
                        self.source, self.deformed, target, name=args.name, options=options
                    )
                )
            elif args.all_keys or args.keys:
                plans.append(
                    api.plan_all_shape_keys(
                        self.source, target, key_filter=args.keys, options=options
                    )
                )
        everything = api.TransferPlan([key for plan in plans for key in plan.keys])
        self.lap("read")
        # Worker processes: threads share the interpreter and gain far less from a second core.
        pending = everything.solve(workers=args.workers, processes=True)
        self.lap("set up and solve keys")
        for item in pending:  # in the order planned: target after target
            work = next(w for w in self.work if w.target == item.target)
            work.keys.append(item)
            self.say_key(item.target, item)
        for work in self.work:
            target = work.target
            if args.frames:
                work.animation = api.compute_animation(
                    self.source,
                    target,
                    args.frames,
                    cache_path=None if args.as_shape_keys else str(self.cache_path(target)),
                    as_shape_keys=args.as_shape_keys,
                    progress=self.frame_progress,
                    options=options,
                )
                animation = work.animation
                worst = max(r.relative_residual for r in animation.reports)
                self.say(
                    f"'{target.name}': {len(animation.frames)} frames in "
                    f"{animation.seconds:.1f} s ({animation.frames_per_second:.2f} frames/s), "
                    f"largest relative residual {worst:.1e}"
                )

    def lap(self, phase: str) -> None:
        """The time since the last phase ended is ``phase``'s."""
        now = time.perf_counter()
        self.phases[phase] = now - self.t_start - sum(self.phases.values())

    def say_key(self, target, pending) -> None:
        info = pending.info
        self.say(
            f"'{target.name}': key '{pending.name}' {info.iterations} iterations, still moving "
            f"{info.remaining_move:.0e} of the size, {info.seconds.get('total', 0.0):.2f} s"
        )

    def frame_progress(self, done: int, total: int, what: str) -> None:
        if done < total:
            self.say(f"  {what} ({done + 1}/{total})")

    # writing

    def write(self) -> None:
        """Write keys and modifiers into Blender, then the files: the output .blend and the
        point caches it plays, renamed into place all together (``api.save_with_caches``)."""
        api = self.api
        outcomes = iter(api.write_shape_keys([p for work in self.work for p in work.keys]))
        animations = []
        for work in self.work:
            work.outcomes = [next(outcomes) for _ in work.keys]
            for warning in dict.fromkeys(w for o in work.outcomes for w in o.warnings):
                self.say(f"'{work.target.name}': warning: {warning}")
            if work.animation is not None:
                outcome = api.write_animation(work.animation, move_cache=False)
                work.frame_keys = [key.name for key in outcome.keys]
                animations.append(work.animation)
        api.save_with_caches(self.output, animations, keep_backup=self.output_is_input)
        self.written = True
        backup = (
            f", the file it replaced kept as '{self.output.name}1'" if self.output_is_input else ""
        )
        self.say(f"Wrote '{self.output}'{backup}")

    def written_files(self) -> list[Path]:
        """The files this run wrote: the output and the point caches it plays."""
        if not self.written:
            return []
        caches = [w.animation.cache for w in self.work if w.animation is not None]
        return [self.output, *(Path(c.path) for c in caches if c is not None)]

    def discard(self) -> None:
        for work in self.work:
            if work.animation is not None:
                work.animation.discard()

    # the report

    def report(self, status: str, code: int, error: str | None, scene: str | None) -> dict:
        targets = []
        n_keys, key_seconds = 0, 0.0
        for work in self.work:
            keys = []
            for index, pending in enumerate(work.keys):
                # A key's name and warnings once written (a taken name gets .001), else solved.
                done = work.outcomes[index] if work.outcomes else None
                name, warnings = (
                    (done.key.name, done.warnings) if done else (pending.name, pending.warnings)
                )
                keys.append({"name": name, **_figures(pending.info), "warnings": warnings})
                n_keys += 1
                key_seconds += pending.info.seconds.get("total", 0.0)
            entry: dict[str, Any] = {"target": work.target.name, "keys": keys}
            animation = work.animation
            if animation is not None:
                entry["animation"] = {
                    "frames": [animation.frames.start, animation.frames.stop - 1],
                    "cache": None if animation.cache is None else str(animation.cache.path),
                    "shape_keys": work.frame_keys,
                    "seconds": animation.seconds,
                    "frames_per_second": animation.frames_per_second,
                    "per_frame": [r.as_dict() for r in animation.reports],
                    "warnings": animation.warnings,
                }
            targets.append(entry)
        return {
            "status": status,
            "exit_code": code,
            "error": error,
            "scene": scene,
            "output": str(self.output) if self.written else None,
            "blender": self.bpy.app.version_string,
            "seconds": time.perf_counter() - self.t_start,
            "phase_seconds": self.phases,
            "keys": n_keys,
            "keys_per_second": n_keys / key_seconds if key_seconds > 0 else None,
            "targets": targets,
        }


def _figures(info) -> dict:
    return {
        "iterations": info.iterations,
        "relative_residual": info.relative_residual,
        "remaining_move": info.remaining_move,
        "seconds": info.seconds.get("total", 0.0),
        "inverted_triangles": info.inverted_triangles,
        "converged": info.converged,
        "warm_started": info.warm_started,
        "mirrored": info.mirrored,
        **({"correspondence": info.correspondence} if info.correspondence else {}),
    }


def exit_code_for(api, error: Exception) -> int:
    """The exit code of one of the API's error categories (a solve failure for any other)."""
    categories = (
        (api.BadOptionError, EXIT_USAGE),
        (api.MissingInputError, EXIT_MISSING),
        (api.MismatchError, EXIT_MISMATCH),
        (api.UnsafeTargetError, EXIT_MISMATCH),
        (api.NotConvergedError, EXIT_SOLVE),
        (api.CannotWriteError, EXIT_WRITE),
    )
    return next((code for category, code in categories if isinstance(error, category)), EXIT_SOLVE)


def _first_line(error: BaseException) -> str:
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
    return lines[0] if lines else type(error).__name__


def run_once(bpy, api, args: argparse.Namespace, inside_blender: bool, task=None) -> int:
    """One run (a command line's, or a job task's): open, check, solve, write, report."""
    run_state = BatchRun(bpy, api, args, inside_blender)
    scene = None
    status = "failed"
    report_checked = False
    made = []
    try:
        wanted = {"output": run_state.output}
        if args.report is not None:
            wanted["report"] = args.report.resolve()
        made = api.make_output_folders(wanted)
        for folder in made:
            run_state.say(f"Made the folder '{folder}'")
        if args.report is not None:  # a report that cannot be written is not written
            scene_path = args.scene or (bpy.data.filepath if inside_blender else None)
            reads = {"input .blend file": Path(scene_path)} if scene_path else {}
            problem = job_files.report_problem(wanted["report"], reads)
            if problem is not None:
                raise BatchError(EXIT_USAGE, problem)
            try:
                with api.signals_held():
                    api.check_output_paths(wanted)
                    run_state.claim(wanted)
                    report_checked = True
            except api.CannotWriteError as error:
                raise BatchError(EXIT_WRITE, str(error)) from None
        try:
            run_state.transfer_options = run_state.options()
            if task is not None:  # what --skip-done compares: the scene as read, not as left
                run_state.read_digest = job_files.file_digest(task.scene)
            if args.workers != 1:  # they start while the scene is read
                api.start_solve_processes(args.workers)
            scene = run_state.open_scene()
            output = run_state.output
            run_state.output_is_input = output.exists() and os.path.samefile(output, scene)
            run_state.check_inputs()
            run_state.lap("open and check")
            run_state.solve()
            run_state.lap("animation")
            run_state.write()
            run_state.lap("write")
        except api.StretchTransferError as error:
            raise BatchError(exit_code_for(api, error), str(error)) from None
        finally:
            api.stop_solve_processes()
            run_state.discard()
        code, message, status = EXIT_OK, None, "ok"
    except BatchError as error:
        code, message = error.code, str(error)
    except Interrupted as stop:
        done = run_state.written
        code, status = EXIT_INTERRUPTED + stop.number, "interrupted"
        message = f"interrupted by {stop}: " + (
            "it came after every file was written" if done else "nothing was written"
        )
    except Exception:  # a bug: Blender would print it and still exit 0
        traceback.print_exc()
        code, message = EXIT_INTERNAL, "unexpected error (traceback above)"
    api.remove_temporary_files()  # whatever was stopped part way, no hidden file is left
    if message is not None:
        where = "" if task is None else f"task '{task.name}': "
        print(f"{PROGRAM}: error: {where}{message}", file=sys.stderr, flush=True)
    if report_checked:
        report = run_state.report(status, code, message, scene)
        if task is not None:
            written = run_state.written_files()
            report["task"] = job_files.task_record(task, run_state.read_digest, written)
        try:
            api.write_report(args.report.resolve(), report)
        except OSError as error:
            print(f"{PROGRAM}: error: cannot write the report: {error}", file=sys.stderr)
            code = code or EXIT_WRITE
        except Interrupted:  # it came while the report was written: too late to stop anything
            pass
    run_state.claims.close()
    if code != EXIT_OK:
        api.remove_empty_folders(made)
    return code
