# SPDX-License-Identifier: GPL-3.0-or-later
"""Stretch Transfer from the command line: shape keys and animation, no window needed.

    blender --background scene.blend --python <extension>/batch.py -- \\
        --source Base --target Hero --all-keys --output out.blend
    python <extension>/batch.py scene.blend \\
        --source Base --target Hero --all-keys --output out.blend     # the bpy module

Both forms run the same code: under Blender the arguments after ``--`` are read, under the bpy
module all of them (the .blend file first). Everything goes through the extension's ``api``
module, the code path of the panel's buttons. Every solve is done before anything is written:
the output .blend (and any point cache) appears only when everything asked for succeeded,
each file written to a hidden temporary name and all renamed into place together. The input
file is changed only when ``--output`` names it, and then it is kept as FILE.blend1, as Blender
keeps a file it saves over. See docs/batch.md for the report's fields and examples.

A job file lists many such runs (``job_files.py`` beside this script reads it)::

    python <extension>/batch.py --job job.json --task hero     # one task, by name or index
    python <extension>/batch.py --job job.json --task all      # every task, on every core
    python <extension>/batch.py --job job.json --summary       # the tasks' reports merged

docs/farm.md describes job files and the render farm (Flamenco) that runs their tasks.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
TEMPORARY_REPO_MODULE = "stretch_transfer_batch"
# Folders this run made (the temporary extension repository), removed before it exits: a
# technical director runs thousands of these.
_temporary_folders: list[Path] = []
PROGRAM = "stretch-transfer batch"

EXIT_OK = 0
EXIT_INTERNAL = 1
EXIT_USAGE = 2
EXIT_MISSING = 3
EXIT_MISMATCH = 4
EXIT_SOLVE = 5
EXIT_WRITE = 6
EXIT_INTERRUPTED = 128  # plus the signal's number, as shells report a process a signal stopped
EXIT_CODES = {
    EXIT_OK: "everything asked for was written",
    EXIT_INTERNAL: "an unexpected error (a bug: the traceback is printed)",
    EXIT_USAGE: "bad arguments or values (unknown option, a value out of range, values the "
    "solver refuses, nothing to do)",
    EXIT_MISSING: "something named is missing: the .blend file cannot be read, or an object, "
    "shape key or vertex group is not in it",
    EXIT_MISMATCH: "objects that cannot be paired: not a mesh, no faces, other vertex counts (at "
    "any frame) or connectivity than the source, or a target that must not be written",
    EXIT_SOLVE: "a solve did not converge or failed (see --accept-unconverged)",
    EXIT_WRITE: "an output file (.blend, .pc2, report) cannot be written",
    EXIT_INTERRUPTED + signal.SIGINT: "interrupted by SIGINT (Ctrl+C), and 143 by SIGTERM: "
    "every output is as it was before the run (or, for a signal after the last file, as written)",
}


class BatchError(Exception):
    """A reason to stop with ``code``; the message is the one line printed."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code


# -- arguments ---------------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        raise BatchError(EXIT_USAGE, f"{message} (see --help)")


def _frame_range(text: str) -> tuple[int, int]:
    try:
        return job_files().frame_range(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _worker_count(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 1, got {value}")
    return value


def build_parser(api) -> argparse.ArgumentParser:
    """The command line; the options' choices and defaults are the API's own."""
    defaults = api.DEFAULT_OPTIONS
    qualities = ", ".join(
        f"{name} (tolerance {preset.tolerance_text}, at most {preset.max_iterations} iterations)"
        for name, preset in api.QUALITY_PRESETS.items()
    )
    codes = "\n".join(f"  {code}  {meaning}" for code, meaning in EXIT_CODES.items())
    parser = _Parser(
        prog="batch.py",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Transfer shape keys, poses and animation from a source mesh onto targets with the "
            "same topology,\nheadless. Under Blender: blender --background scene.blend --python "
            "batch.py -- OPTIONS.\nUnder the bpy module: python batch.py scene.blend OPTIONS."
        ),
        epilog=(
            "Nothing is written unless everything asked for succeeded. The input .blend is changed "
            "only when\n--output names it, and then its original is kept as FILE.blend1.\nExit "
            "codes:\n" + codes
        ),
    )
    parser.add_argument(
        "scene",
        nargs="?",
        type=Path,
        help="the .blend file to read (required under the bpy module; under Blender, the file "
        "Blender opened is used when it is left out)",
    )
    what = parser.add_argument_group("objects")
    what.add_argument("--source", metavar="NAME", help="the source reference mesh (object name)")
    what.add_argument(
        "--target",
        action="extend",
        nargs="+",
        metavar="NAME",
        help="one or more target meshes: --target A B, or --target A --target B",
    )
    keys = parser.add_argument_group("what to transfer (one of these, and/or --frames)")
    choice = keys.add_mutually_exclusive_group()
    choice.add_argument(
        "--key",
        action="append",
        metavar="NAME",
        help="one of the source's shape keys (repeat for more); written with value 1",
    )
    choice.add_argument(
        "--all-keys",
        action="store_true",
        help="every shape key of the source, with its value, range, vertex group and drivers",
    )
    choice.add_argument(
        "--keys",
        metavar="PATTERN",
        help="the source's keys whose names match PATTERN, like 'mouth*' (case-insensitive)",
    )
    choice.add_argument(
        "--deformed",
        metavar="OBJECT",
        help="another mesh object with the source's topology, as it is shown (a sculpted copy)",
    )
    keys.add_argument(
        "--name",
        metavar="NAME",
        help="name of the key made by --deformed or a single --key (default: its own)",
    )
    animation = parser.add_argument_group("animation")
    animation.add_argument(
        "--frames",
        type=_frame_range,
        metavar="FIRST-LAST",
        help="transfer the source as evaluated (armature, modifiers, shape-key animation) at "
        "each frame, like 1-48, each frame warm-started from the previous; written as a .pc2 "
        "point cache played by a Mesh Cache modifier on the target",
    )
    animation.add_argument(
        "--as-shape-keys",
        action="store_true",
        help="with --frames: one shape key per frame, keyed on at its frame, instead of a cache",
    )
    animation.add_argument(
        "--cache-dir",
        type=Path,
        metavar="DIR",
        help="where the caches go, as OUTPUT-STEM.TARGET.pc2 (default: beside --output)",
    )
    how = parser.add_argument_group("options (as in the panel)")
    how.add_argument(
        "--ratio",
        type=float,
        metavar="R",
        default=defaults.ratio,
        help="0 keeps the target, 1 transfers fully, above 1 exaggerates; in "
        f"[-{api.RATIO_LIMIT:g}, {api.RATIO_LIMIT:g}] (default {defaults.ratio:g})",
    )
    how.add_argument(
        "--method",
        default=defaults.method,
        choices=api.TRANSFER_METHODS,
        help="stretch ratios, deformation gradients (world axes), the plain offset copy, or "
        f"deformation gradients in the target's own frames (default {defaults.method})",
    )
    how.add_argument(
        "--quality",
        default=defaults.quality,
        choices=api.QUALITIES,
        help=f"the solver's tolerance and iteration cap: {qualities} (default {defaults.quality})",
    )
    how.add_argument(
        "--pin-group",
        metavar="GROUP",
        help=(
            "a vertex group of each target held at its rest shape (a weight w keeps that share "
            "of the vertex where the target has it)"
        ),
    )
    how.add_argument(
        "--mask-group",
        metavar="GROUP",
        help="a vertex group of each target the keys (or the cache) are limited to",
    )
    how.add_argument(
        "--keep-static",
        action=argparse.BooleanOptionalAction,
        default=defaults.keep_static,
        help="vertices the source does not move keep their target positions exactly (default on)",
    )
    how.add_argument(
        "--bending",
        action=argparse.BooleanOptionalAction,
        default=defaults.bending,
        help="bending springs across interior edges (default on)",
    )
    how.add_argument(
        "--internal",
        action=argparse.BooleanOptionalAction,
        default=defaults.internal,
        help="internal springs through closed volumes (default on)",
    )
    how.add_argument(
        "--accept-unconverged",
        action="store_true",
        help="write results the solver stopped on before its tolerance (an error otherwise)",
    )
    how.add_argument(
        "--replace",
        action="store_true",
        help="overwrite the target's keys of the same names (otherwise new ones get .001)",
    )
    how.add_argument(
        "--workers",
        type=_worker_count,
        metavar="K",
        help="solves at once: the keys of every target on K threads; with --job --task all, up "
        "to K tasks at once, each in a process of its own (default: every core; never more than "
        "the cores, nor than the memory holds)",
    )
    out = parser.add_argument_group("output")
    out.add_argument(
        "--output",
        type=Path,
        metavar="FILE.blend",
        help="the .blend file to write, replaced if it exists; when it is the input file, the "
        "original is kept as FILE.blend1",
    )
    out.add_argument(
        "--report",
        type=Path,
        metavar="FILE.json",
        help="a JSON report: per key and per frame iterations, residual, seconds, inverted "
        "triangles; written on failure too, with the error",
    )
    out.add_argument("--quiet", action="store_true", help="print errors only")
    jobs = parser.add_argument_group("job files (many runs in one JSON file; docs/farm.md)")
    jobs.add_argument(
        "--job",
        type=Path,
        metavar="FILE.json",
        help="a job file: its tasks say what to transfer, so the options above are not given",
    )
    jobs.add_argument(
        "--task",
        metavar="N",
        help="with --job: the task to run, by name or 0-based index, or 'all' (in the order "
        "their 'after' lists allow)",
    )
    jobs.add_argument(
        "--skip-done",
        action="store_true",
        help="with --task: skip a task whose report says it finished with the same settings, "
        "from inputs unchanged since, its output still there",
    )
    jobs.add_argument(
        "--summary",
        action="store_true",
        help="with --job: merge the tasks' reports into one (printed; written to --report)",
    )
    return parser


def script_arguments(argv: list[str], inside_blender: bool) -> list[str]:
    """This script's own arguments: after ``--`` under Blender, all of them under the module."""
    if inside_blender:
        return argv[argv.index("--") + 1 :] if "--" in argv else []
    return argv[1:]


JOB_OPTIONS = ("job", "task", "skip_done", "summary", "quiet", "report", "workers")


def parse_arguments(api, arguments: list[str]) -> argparse.Namespace:
    parser = build_parser(api)
    args = parser.parse_args(arguments)
    if args.job is not None:
        given = [
            f"--{name.replace('_', '-')}"
            for name, value in vars(args).items()
            if name not in JOB_OPTIONS and value not in (None, False, parser.get_default(name))
        ]
        if given:
            raise BatchError(
                EXIT_USAGE,
                f"--job takes its tasks' options from the job file, not {', '.join(given)}",
            )
        if (args.task is None) == (not args.summary):
            raise BatchError(EXIT_USAGE, "--job needs --task N (or --task all) or --summary")
        if args.summary and args.task is not None:
            raise BatchError(EXIT_USAGE, "--summary goes without --task")
        if args.report is not None and not args.summary:
            raise BatchError(
                EXIT_USAGE,
                "--report goes with --summary: a task's report is named in the job file",
            )
        return args
    for name in ("task", "skip_done", "summary"):
        if getattr(args, name):
            raise BatchError(EXIT_USAGE, f"--{name.replace('_', '-')} goes with --job")
    missing = [f"--{name}" for name in ("source", "target", "output") if not getattr(args, name)]
    if missing:
        raise BatchError(
            EXIT_USAGE, f"the following arguments are required: {', '.join(missing)} (see --help)"
        )
    if args.key:
        args.key = list(dict.fromkeys(args.key))  # a key named twice is one key
    if not (args.key or args.all_keys or args.keys or args.deformed or args.frames):
        raise BatchError(
            EXIT_USAGE,
            "nothing to transfer: give --key, --all-keys, --keys, --deformed or --frames",
        )
    if args.name is not None and not (args.deformed or (args.key and len(args.key) == 1)):
        raise BatchError(EXIT_USAGE, "--name goes with --deformed or a single --key")
    if args.as_shape_keys and not args.frames:
        raise BatchError(EXIT_USAGE, "--as-shape-keys goes with --frames")
    if args.cache_dir is not None and (not args.frames or args.as_shape_keys):
        raise BatchError(EXIT_USAGE, "--cache-dir goes with --frames (a point cache)")
    if args.output.suffix.lower() != ".blend":
        raise BatchError(EXIT_USAGE, f"--output must be a .blend file, got '{args.output}'")
    if len(set(args.target)) != len(args.target):
        raise BatchError(EXIT_USAGE, "a target is named twice")
    if args.source in args.target:
        raise BatchError(EXIT_USAGE, f"'{args.source}' is both the source and a target")
    return args


# -- the extension -----------------------------------------------------------------------------


def load_api(bpy) -> Any:
    """The ``api`` module of the Stretch Transfer this script belongs to, enabled.

    In order: the copy already enabled from this folder (an installed extension under
    Blender); any enabled Stretch Transfer (two copies cannot be registered at once); this
    folder enabled from the extensions repository it sits in; or this folder enabled through a
    temporary repository that links to it (a source checkout, or the bpy module in a fresh
    process, where nothing is enabled yet). ``extension_loader.py`` beside this script does it.
    """
    spec = importlib.util.spec_from_file_location(
        "stretch_transfer_extension_loader", HERE / "extension_loader.py"
    )
    loader = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(loader)

    def temporary_repository() -> Path:
        with signals_blocked():  # made and remembered for removal: both or neither
            _temporary_folders.append(Path(tempfile.mkdtemp(prefix="stretch-transfer-batch-")))
        return _temporary_folders[-1]

    try:
        extension = loader.enable(
            bpy,
            HERE,
            repo_module=TEMPORARY_REPO_MODULE,
            make_folder=temporary_repository,
            reuse="any",
        )
    except RuntimeError as error:
        raise BatchError(EXIT_INTERNAL, str(error)) from None
    return loader.api_module(extension)


# -- the run -----------------------------------------------------------------------------------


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
        """Every key of every target solved at once (on ``--workers`` threads), then each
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
        self.lap("read and set up")
        pending = everything.solve(workers=args.workers)
        self.lap("solve keys")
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
    }


def adapter(api, name: str):
    """One of the extension's adapter modules (``blender_data/<name>.py``) beside ``api``."""
    return importlib.import_module(f"{api.__name__.rsplit('.', 1)[0]}.blender_data.{name}")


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


# -- entry point -------------------------------------------------------------------------------


# Signals that arrived inside a signals_blocked() block, or None outside one.
_held_signals: list[int] | None = None


@contextmanager
def signals_blocked() -> Iterator[None]:
    """SIGINT and SIGTERM wait until the block is done, then stop the run as they would have.

    The mask holds them back from this thread; a signal sent to the whole process can still
    reach another thread (Blender's own), and Python then runs its handler here at once, so
    the handler also only notes it while a block lasts (Windows has no masks: the note
    alone holds them).
    """
    global _held_signals
    outer = _held_signals
    if outer is None:
        _held_signals = []
    mask = None
    if hasattr(signal, "pthread_sigmask"):
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
    try:
        yield
    finally:
        if mask is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # a held one is handled here
        caught, _held_signals = _held_signals, outer
        if outer is None and caught:
            raise Interrupted(caught[0])


class Interrupted(BaseException):
    """SIGINT or SIGTERM arrived: stop, leaving every output as it was (or as written)."""

    def __init__(self, number: int) -> None:
        super().__init__(signal.Signals(number).name)
        self.number = number


def _interrupt(number: int, _frame) -> None:
    if _held_signals is not None:  # inside signals_blocked(): when the block is done
        _held_signals.append(number)
        return
    raise Interrupted(number)


def run(arguments: list[str], inside_blender: bool) -> int:
    """Do the whole batch job for this script's ``arguments``; returns the exit code (messages
    already printed)."""
    api = None
    try:
        try:
            import bpy
        except ImportError:
            raise BatchError(
                EXIT_USAGE, "no bpy module: run this under Blender, or install the bpy module"
            ) from None
        api = load_api(bpy)
        try:
            args = parse_arguments(api, arguments)
        except SystemExit as leave:  # --help
            return int(leave.code or 0)
    except BatchError as error:
        print(f"{PROGRAM}: error: {error}", file=sys.stderr, flush=True)
        return error.code
    except Interrupted as stop:
        print(f"{PROGRAM}: error: interrupted by {stop}: nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED + stop.number
    if args.job is not None:
        return run_job(bpy, api, args)
    return run_once(bpy, api, args, inside_blender)


def run_once(bpy, api, args: argparse.Namespace, inside_blender: bool, task=None) -> int:
    """One run (a command line's, or a job task's): open, check, solve, write, report."""
    run_state = BatchRun(bpy, api, args, inside_blender)
    scene = None
    status = "failed"
    report_checked = False
    made = []
    try:
        wanted = {"output": args.output.resolve()}
        if args.report is not None:
            wanted["report"] = args.report.resolve()
        made = api.make_output_folders(wanted)
        for folder in made:
            run_state.say(f"Made the folder '{folder}'")
        if args.report is not None:  # a report that cannot be written is not written
            scene_path = args.scene or (bpy.data.filepath if inside_blender else None)
            reads = {"input .blend file": Path(scene_path)} if scene_path else {}
            problem = job_files().report_problem(args.report.resolve(), reads)
            if problem is not None:
                raise BatchError(EXIT_USAGE, problem)
            try:
                with signals_blocked():
                    paths = {"output": args.output.resolve(), "report": args.report.resolve()}
                    api.check_output_paths(paths)
                    run_state.claim(paths)
                    report_checked = True
            except api.CannotWriteError as error:
                raise BatchError(EXIT_WRITE, str(error)) from None
        try:
            run_state.transfer_options = run_state.options()
            if task is not None:  # what --skip-done compares: the scene as read, not as left
                run_state.read_digest = job_files().file_digest(task.scene)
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
            report["task"] = job_files().task_record(task, run_state.read_digest, written)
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


# -- job files ---------------------------------------------------------------------------------


def job_files():
    """``job_files.py`` beside this script (loaded by path: this script is no package)."""
    module = sys.modules.get("stretch_transfer_job_files")
    if module is None:
        spec = importlib.util.spec_from_file_location(
            "stretch_transfer_job_files", HERE / "job_files.py"
        )
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up by name
        spec.loader.exec_module(module)
    return module


def run_job(bpy, api, args: argparse.Namespace) -> int:
    """``--job FILE --task N|all`` or ``--summary``."""
    jobs = job_files()
    try:
        job = jobs.load_job(args.job)
        if args.summary:
            return job_summary(api, job, args)
        tasks = job.in_order() if args.task == "all" else [job.task(args.task)]
    except jobs.JobError as error:
        print(f"{PROGRAM}: error: {error}", file=sys.stderr, flush=True)
        return EXIT_MISSING if error.missing else EXIT_USAGE
    processes = task_processes(api, args.workers, len(tasks)) if args.task == "all" else 1
    if processes > 1:
        threads = max(1, min(args.workers or os.cpu_count() or 1, os.cpu_count() or 1) // processes)
        return run_tasks_in_processes(bpy, job, tasks, args, processes, threads)
    codes: dict[str, int] = {}
    for task in tasks:
        reason = why_not_run(task, codes, args.skip_done, jobs)
        if reason is not None:
            codes[task.name] = reason
            continue
        if not args.quiet:
            print(f"Task '{task.name}'", flush=True)
        try:
            task_args = parse_arguments(api, task_arguments(task, args, args.workers))
        except BatchError as error:
            print(f"{PROGRAM}: error: task '{task.name}': {error}", file=sys.stderr, flush=True)
            codes[task.name] = error.code
            continue
        codes[task.name] = run_once(bpy, api, task_args, inside_blender=False, task=task)
        if codes[task.name] >= EXIT_INTERRUPTED:
            return codes[task.name]  # a signal stops the whole job, not just this task
    return next((code for code in codes.values() if code != EXIT_OK), EXIT_OK)


def task_arguments(task, args: argparse.Namespace, workers: int | None) -> list[str]:
    """A job task's batch.py arguments, with this run's --quiet and --workers."""
    extra = (["--quiet"] if args.quiet else []) + ([f"--workers={workers}"] if workers else [])
    return task.arguments() + extra


def why_not_run(task, codes: dict[str, int], skip_done: bool, jobs) -> int | None:
    """The exit code that stands for ``task`` without running it (a task it comes after
    failed; or it is done and up to date, with ``--skip-done``), else None: run it."""
    failed = [name for name in task.after if codes.get(name, EXIT_OK) != EXIT_OK]
    if failed:
        print(
            f"{PROGRAM}: error: task '{task.name}' not run: it comes after '{failed[0]}', "
            "which failed",
            file=sys.stderr,
            flush=True,
        )
        return codes[failed[0]]
    if skip_done and jobs.is_done(task):
        print(f"Task '{task.name}' is done and up to date: skipped", flush=True)
        return EXIT_OK
    return None


# A Blender process, the bpy module and a pair's setup take about this much memory before any
# solve; a worker process is started only where the memory available holds it.
PROCESS_BYTES = 2_000_000_000


def task_processes(api, workers: int | None, tasks: int) -> int:
    """How many tasks run at once, each in its own process: ``workers`` or every core, never
    more than the cores, as far as the memory holds a process each (a process runs one .blend
    at a time)."""
    if tasks < 2 or workers == 1:
        return 1
    cores = min(workers or os.cpu_count() or 1, os.cpu_count() or 1)
    available = adapter(api, "parallel_solves").available_memory()
    if available is not None:
        cores = min(cores, max(1, available // PROCESS_BYTES))
    return max(1, min(cores, tasks))


def run_tasks_in_processes(bpy, job, tasks, args: argparse.Namespace, processes, threads) -> int:
    """``--task all`` on ``processes`` processes: a task starts once every task it comes after
    has finished well, each in a Blender (or bpy module) process of its own with ``threads``
    solve threads. A signal stops them all: each leaves its outputs as it found them."""
    jobs = job_files()
    codes: dict[str, int] = {}
    waiting = list(tasks)  # in an order their "after" lists allow
    running: dict[str, subprocess.Popen] = {}
    try:
        while waiting or running:
            for task in list(waiting):
                if len(running) >= processes:
                    break
                if any(name in running or name in (t.name for t in waiting) for name in task.after):
                    continue  # what it needs is not finished yet
                waiting.remove(task)
                reason = why_not_run(task, codes, args.skip_done, jobs)
                if reason is not None:
                    codes[task.name] = reason
                    continue
                if not args.quiet:
                    print(f"Task '{task.name}' (in a process of its own)", flush=True)
                running[task.name] = subprocess.Popen(task_command(bpy, job, task, args, threads))
            time.sleep(0.05)
            for name, process in list(running.items()):
                if process.poll() is not None:
                    codes[name] = process_exit_code(name, process.returncode)
                    del running[name]
    except Interrupted:
        for process in running.values():
            process.send_signal(signal.SIGTERM)
        for name, process in running.items():
            codes[name] = process.wait()
        raise
    return next((codes[t.name] for t in tasks if codes.get(t.name, EXIT_OK) != EXIT_OK), EXIT_OK)


def process_exit_code(name: str, returncode: int) -> int:
    """A task process's exit code as this run's: a process a signal ended (a crash, or a
    SIGKILL) has no report and printed nothing, so say so, and count it as shells do."""
    if returncode >= 0:
        return returncode
    number = -returncode
    try:
        what = signal.Signals(number).name
    except ValueError:
        what = f"signal {number}"
    print(
        f"{PROGRAM}: error: task '{name}': its process was ended by {what} (exit "
        f"{EXIT_INTERRUPTED + number}); its outputs are as they were before it",
        file=sys.stderr,
        flush=True,
    )
    return EXIT_INTERRUPTED + number


def task_command(bpy, job, task, args: argparse.Namespace, threads: int) -> list[str]:
    """The command line that runs one task of ``job`` in a new process, as this one runs."""
    own = ["--job", str(job.path), f"--task={task.name}", f"--workers={threads}"]
    own += ["--quiet"] if args.quiet else []
    blender = getattr(bpy.app, "binary_path", "")
    if blender:  # Blender itself: a background Blender with this script
        return [blender, "--background", "--python", str(Path(__file__).resolve()), "--", *own]
    return [sys.executable, str(Path(__file__).resolve()), *own]


def job_summary(api, job, args: argparse.Namespace) -> int:
    """Every task's report merged: printed, and written to ``--report`` when given."""
    jobs = job_files()
    merged = jobs.summary(job)
    if args.report is not None:
        reads = {"job file": job.path}
        for task in job.tasks:
            reads[f"scene of task '{task.name}'"] = task.scene
            reads[f"output of task '{task.name}'"] = task.output
            reads[f"report of task '{task.name}'"] = task.report
        problem = jobs.report_problem(args.report.resolve(), reads)
        if problem is not None:
            print(f"{PROGRAM}: error: {problem}", file=sys.stderr, flush=True)
            return EXIT_USAGE
        try:
            api.check_output_paths({"report": args.report.resolve()})
            api.write_report(args.report.resolve(), merged)
        except (api.CannotWriteError, OSError) as error:
            print(f"{PROGRAM}: error: cannot write the summary: {error}", file=sys.stderr)
            return EXIT_WRITE
    if not args.quiet:
        for entry in merged["tasks"]:
            error = f": {entry['error']}" if entry.get("error") else ""
            print(f"{entry['name']}: {entry['status']}{error}", flush=True)
        print(f"{merged['ok']} ok, {merged['failed']} failed", flush=True)
    codes = [t["exit_code"] for t in merged["tasks"] if t["status"] != "ok"]
    if not codes:
        return EXIT_OK
    return next((code for code in codes if code), EXIT_MISSING)


def run_guarded(arguments: list[str], inside_blender: bool) -> int:
    """:func:`run`, with SIGINT and SIGTERM stopping it cleanly; the exit code."""
    # SIGTERM (what a render farm sends) stops the run as SIGINT does: by an exception, so that
    # every temporary file and folder is removed on the way out.
    previous = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    for number in previous:
        signal.signal(number, _interrupt)
    try:
        code = run(arguments, inside_blender)
    except Interrupted as stop:  # a second signal, before run() could answer
        code = EXIT_INTERRUPTED + stop.number
    finally:
        for number in previous:  # nothing stops the clean-up
            signal.signal(number, signal.SIG_IGN)
    sys.stdout.flush()
    sys.stderr.flush()
    while _temporary_folders:  # the extension stays loaded; only its link is removed
        shutil.rmtree(_temporary_folders.pop(), ignore_errors=True)
    for number, handler in previous.items():
        signal.signal(number, handler)
    return code


def command(arguments: list[str]) -> int:
    """Blender's ``blender --command stretch_transfer ARGUMENTS`` (the extension registers it):
    this script's run in the Blender it is installed in, wherever that is; the exit code."""
    return run_guarded(list(arguments), inside_blender=True)


def main() -> None:
    inside_blender = "bpy" in sys.modules  # Blender imports it before running --python
    code = run_guarded(script_arguments(sys.argv, inside_blender), inside_blender)
    if not inside_blender:  # Blender's shutdown, skipped below, would remove its session folder
        session = Path(sys.modules["bpy"].app.tempdir) if "bpy" in sys.modules else None
        if session is not None and session.name.startswith("blender_"):
            shutil.rmtree(session, ignore_errors=True)
    if inside_blender:
        sys.exit(code)
    # The bpy module (4.2) can crash in Python's shutdown once add-on properties with Python
    # callbacks were registered; the work is done and flushed, so leave without it.
    os._exit(code)


if __name__ == "__main__":
    main()
