# SPDX-License-Identifier: GPL-3.0-or-later
"""The command line's grammar: every option, its checks, and the arguments of a job task."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from . import job_files
from .exit_codes import EXIT_CODES, EXIT_USAGE, BatchError
from .job_files import TRANSFER_OPTIONS, frame_range, tolerance_text

if TYPE_CHECKING:  # the program hands the extension's api down (see __init__)
    from .. import api  # noqa: F401


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, not argparse's usage block
        raise BatchError(EXIT_USAGE, f"{message} (see --help)")


def _frame_range(text: str) -> tuple[int, int]:
    try:
        return frame_range(text)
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


def _landmark_file(text: str) -> dict:
    path = Path(text)
    try:
        content = path.read_text(encoding="utf-8")
        return json.loads(content, object_pairs_hook=job_files.fields_once(path))
    except (OSError, UnicodeDecodeError) as error:
        raise argparse.ArgumentTypeError(f"cannot read '{text}': {error}") from None
    except job_files.JobError as error:  # a field given twice
        raise argparse.ArgumentTypeError(str(error)) from None
    except ValueError as error:
        raise argparse.ArgumentTypeError(f"'{text}' is not JSON: {error}") from None


def add_option(group, option) -> None:
    """One row of the option table (transfer_option_table.py) as a command-line option."""
    default, help_text = option.default, option.help
    if option.limit is not None:
        help_text += f"; in [-{option.limit:g}, {option.limit:g}]"
    presets = [c for c in option.choices if c.tolerance is not None]
    if presets:
        help_text += ": " + ", ".join(
            f"{c.name} (tolerance {tolerance_text(c.tolerance)}, at most {c.max_iterations} "
            "iterations)"
            for c in presets
        )
    how = {
        "flag": {"action": "store_true"},
        "switch": {"action": argparse.BooleanOptionalAction, "default": default},
        "number": {"type": float, "metavar": option.metavar, "default": default},
        "choice": {"choices": option.choice_names, "default": default},
        "vertex group": {"metavar": option.metavar},
    }[option.kind]
    if option.kind == "switch":  # a flag's default is off, a vertex group's none
        help_text += f" (default {'on' if default else 'off'})"
    elif option.kind == "number":
        help_text += f" (default {default:g})"
    elif option.kind == "choice":
        help_text += f" (default {default})"
    group.add_argument(option.option, help=help_text, **how)


def build_parser() -> argparse.ArgumentParser:
    """The command line, its transfer options made from the option table (so that ``--help``
    needs neither Blender nor the extension)."""
    codes = "\n".join(f"  {code}  {meaning}" for code, meaning in EXIT_CODES.items())
    parser = _Parser(
        prog="batch.py",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Transfer shape keys, poses and animation from a source mesh onto targets of its "
            "topology\n(or of their own, with --other-topology), headless. Under Blender:\n"
            "blender --background scene.blend --python batch.py -- OPTIONS.\n"
            "Under the bpy module: python batch.py scene.blend OPTIONS."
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
    what.add_argument(
        "--landmarks",
        type=_landmark_file,
        metavar="FILE.json",
        help="landmarks for targets of their own topology, as vertex indices: "
        f"{job_files.LANDMARKS_HELP}; written as Landmark vertex groups on both meshes",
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
    for option in TRANSFER_OPTIONS:
        add_option(how, option)
    how.add_argument(
        "--workers",
        type=_worker_count,
        metavar="K",
        help="solves at once: the keys of every target by K workers (this process and K - 1 "
        "solve processes); with --job --task all, up to K tasks at once, in K task processes "
        "(default: every core; never more than the cores, nor than the memory holds)",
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
    # How a job's --task all runs its tasks in task processes: each reads task names on its
    # standard input and runs them one after another (not for people: no help).
    jobs.add_argument("--task-server", action="store_true", help=argparse.SUPPRESS)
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


JOB_OPTIONS = ("job", "task", "task_server", "skip_done", "summary", "quiet", "report", "workers")


def parse_arguments(arguments: list[str]) -> argparse.Namespace:
    parser = build_parser()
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
        if args.task_server:
            return args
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
    for name in ("task", "task_server", "skip_done", "summary"):
        if getattr(args, name):
            raise BatchError(EXIT_USAGE, f"--{name.replace('_', '-')} goes with --job")
    return check_run_request(args)


def task_request(task, quiet: bool, workers: int | None) -> argparse.Namespace:
    """A job task as the run request its command line would be, made from its fields (no
    argv is written and read back: a name starting with "-" stays a name), checked as a
    command line is."""
    args = build_parser().parse_args([])  # every option's default
    args.scene = task.scene
    for name, kind in job_files.TASK_FIELDS.items():
        value = task.fields.get(name)
        if value is None or name in ("scene", "report"):
            continue
        if kind == "path":
            value = task.path(name)
        elif kind == "names":
            value = [value] if isinstance(value, str) else list(value)
        elif kind == "frames":
            value = job_files.frame_range(value)
        elif kind == "number":
            value = float(value)
        setattr(args, job_files.OPTION_OF_FIELD.get(name, name), value)
    # Keys of the same names are replaced: a task run again writes the same file.
    args.replace, args.report, args.quiet, args.workers = True, task.report, quiet, workers
    return check_run_request(args)


def check_run_request(args: argparse.Namespace) -> argparse.Namespace:
    """The checks of a run's arguments that argparse does not make (a command line's or a
    job task's); returns them, tidied."""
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
    if args.landmarks is not None:
        problem = job_files.landmark_problem(args.landmarks, args.target)
        if problem:
            raise BatchError(EXIT_USAGE, f"--landmarks: {problem}")
    return args
