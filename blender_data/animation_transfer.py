# SPDX-License-Identifier: GPL-3.0-or-later
"""Animation transfer: the evaluated source frame by frame, solved warm, stored to play back.

Each frame's evaluated source (armature, modifiers, shape-key animation: whatever Blender shows)
is one deformed source. One solver setup serves the whole range, and each frame is offered a
warm start from the answers before it: the previous answer moved on by its last change (a
linear extrapolation in time), or the previous answer alone on the second frame, and the
previous frame's result itself, whose correction over its gradient-transfer guess the solver
carries onto this frame's guess. The solver takes whichever start has the lowest energy: each
candidate wins on some kind of motion (bench/bench_animation.py measures which). The result
goes either into a point cache (``.pc2``) that a Mesh Cache modifier on the target plays, or
into one shape key per frame, keyed so that exactly one is fully on at each frame.

:func:`compute_animation` checks the input and solves every frame through ``pairs`` (the code
path of every other transfer); :func:`commit_animation` makes the result visible.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import bpy
import numpy as np

from ..solver.surface_correspondence import Correspondence
from . import kept_bindings, mesh_arrays, mesh_checks, pairs, point_cache, shape_key_writer
from .errors import BadOptionError, CannotWriteError, require
from .options import TransferOptions
from .shape_key_writer import KeySettings

if TYPE_CHECKING:
    from ..solver import TransferResult

FrameSolve = Callable[[int, np.ndarray, "np.ndarray | None"], tuple["TransferResult", np.ndarray]]
Progress = Callable[[int, int, str], None]

MAX_FRAMES = 1_048_574  # Blender's own frame limit (MAXFRAME)


@dataclass
class FrameReport:
    """How one frame went; :meth:`as_dict` for JSON reports."""

    frame: int
    iterations: int
    relative_residual: float
    converged: bool
    inverted_triangles: int
    warm_started: bool
    solve_seconds: float  # the solver's own time
    seconds: float  # the frame's wall time: evaluating the source, solving, storing
    warnings: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "frame": self.frame,
            "iterations": self.iterations,
            "relative_residual": self.relative_residual,
            "converged": self.converged,
            "inverted_triangles": self.inverted_triangles,
            "warm_started": self.warm_started,
            "solve_seconds": self.solve_seconds,
            "seconds": self.seconds,
            "warnings": list(self.warnings),
        }


@dataclass
class PendingAnimation:
    """A solved frame range, not yet visible in Blender.

    For a point cache the samples sit in a hidden temporary file beside ``cache_path`` (see
    :class:`~point_cache.PointCacheWriter`); for shape keys ``local_positions`` holds them.
    :meth:`discard` throws the work away (``api.write_animation`` writes it).
    """

    source: bpy.types.Object
    target: bpy.types.Object
    frames: range
    reports: list[FrameReport]
    seconds: float
    mask_group: str | None
    cache: point_cache.PointCacheWriter | None = None
    local_positions: list[np.ndarray] | None = None
    key_prefix: str = ""
    replace: bool = False
    warnings: list[str] = field(default_factory=list)
    target_state: bytes = b""  # the target's shape fingerprint when it was solved
    # A target of its own topology: its binding to the source, to keep with it (digest, binding).
    binding: tuple[str, Correspondence] | None = None

    @property
    def cache_path(self) -> Path | None:
        return None if self.cache is None else self.cache.path

    @property
    def frames_per_second(self) -> float:
        return len(self.frames) / self.seconds if self.seconds > 0 else float("inf")

    def discard(self) -> None:
        """Drop the temporary cache file, if any (nothing else was written)."""
        if self.cache is not None:
            self.cache.discard()

    def move_cache(self) -> Path | None:
        """Move the finished cache file into place (once); its path, or None without one."""
        if self.cache is None:
            return None
        if not self.cache.committed:
            self.cache.commit()
        return self.cache.path


@dataclass
class AnimationOutcome:
    """A written animation: the cache and its modifier, or the per-frame keys."""

    target: bpy.types.Object
    frames: range
    reports: list[FrameReport]
    seconds: float
    cache_path: Path | None = None
    modifier: bpy.types.Modifier | None = None
    keys: list[bpy.types.ShapeKey] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    @property
    def frames_per_second(self) -> float:
        return len(self.frames) / self.seconds if self.seconds > 0 else float("inf")


def check_frame_range(frames: range | Sequence[int]) -> range:
    """``frames`` as a range of whole frames: a ``range`` with step 1, or ``(first, last)``."""
    if isinstance(frames, range):
        if frames.step != 1 or len(frames) == 0:
            raise BadOptionError(f"frames: expected a non-empty range with step 1, got {frames!r}")
        first, last = frames.start, frames.stop - 1
    else:
        try:
            first, last = (int(f) for f in frames)
        except (TypeError, ValueError):
            raise BadOptionError(
                f"frames: expected (first, last) whole frames, got {frames!r}"
            ) from None
        if any(int(f) != f for f in frames):
            raise BadOptionError(f"frames: expected whole frames, got {frames!r}")
    if last < first:
        raise BadOptionError(f"frames: the last frame {last} comes before the first {first}")
    if max(abs(first), abs(last)) > MAX_FRAMES:
        raise BadOptionError(f"frames: Blender's frames end at ±{MAX_FRAMES}")
    return range(first, last + 1)


def default_cache_path(target: bpy.types.Object) -> Path:
    """``<target name>.pc2`` beside the saved .blend file; an error for an unsaved one."""
    if not bpy.data.filepath:
        raise CannotWriteError(
            "The .blend file is not saved, so there is no folder for the point cache: "
            "save it first or give a cache path"
        )
    folder = Path(bpy.path.abspath("//"))
    return folder / f"{point_cache.file_name_part(target.name)}.pc2"


@contextmanager
def frame_restored(scene: bpy.types.Scene) -> Iterator[None]:
    """Put the scene back on its current frame (and subframe) afterwards."""
    frame, subframe = scene.frame_current, scene.frame_subframe
    try:
        yield
    finally:
        scene.frame_set(frame, subframe=subframe)


def evaluated_source(source: bpy.types.Object, scene: bpy.types.Scene, frame: int) -> np.ndarray:
    """(n, 3) world positions of ``source`` as Blender evaluates it at ``frame``."""
    scene.frame_set(frame)
    return mesh_arrays.evaluated_positions_world(source, bpy.context.evaluated_depsgraph_get())


def compute_animation(
    source: bpy.types.Object,
    target: bpy.types.Object,
    frames: range | Sequence[int],
    options: TransferOptions,
    *,
    cache_path: str | os.PathLike | None = None,
    as_shape_keys: bool = False,
    key_prefix: str | None = None,
    progress: Progress | None = None,
) -> PendingAnimation:
    """Check the input and solve every frame; a point cache streams into a hidden file."""
    frame_range = check_frame_range(frames)
    pairs.require_mesh(source, "source")
    if not as_shape_keys:
        cache_path = default_cache_path(target) if cache_path is None else Path(cache_path)
        require(point_cache.played_by_another(cache_path, target))
    scene = bpy.context.scene
    with frame_restored(scene):
        scene.frame_set(frame_range.start)  # rest shapes are placed as at the first frame
        recipe = pairs.make_recipe(source, None, options, None)
        pair = pairs.prepare_pair(source, target, recipe)

    def solve_frame(
        frame: int,
        evaluated: np.ndarray,
        initial: np.ndarray | None,
        previous: TransferResult | None = None,
    ):
        frame_recipe = dataclasses.replace(recipe, frame=frame, snapshot=evaluated)
        deformed_world, _ = pairs.read_deformed(pair, frame_recipe, None)
        name = f"{source.name} frame {frame}"
        result = pairs.solve(
            pair, frame_recipe, deformed_world, initial=initial, key_name=name, previous=previous
        )
        return result, pairs.to_local(pair, result)

    pending = solve_frames(
        source,
        target,
        frame_range,
        solve_frame,
        cache_path=None if as_shape_keys else cache_path,
        mask_group=options.mask_group,
        key_prefix=key_prefix or "",
        replace=options.replace,
        progress=progress,
    )
    pending.target_state = pair.target_state
    pending.binding = pair.binding_to_keep()
    return pending


def solve_frames(
    source: bpy.types.Object,
    target: bpy.types.Object,
    frames: range,
    solve_frame: FrameSolve,
    *,
    cache_path: str | os.PathLike | None,
    mask_group: str | None = None,
    key_prefix: str = "",
    replace: bool = False,
    progress: Progress | None = None,
) -> PendingAnimation:
    """Solve every frame of ``frames``, each warm-started from the answers before it.

    ``solve_frame(frame, evaluated_world, initial_world, previous_result)`` returns the
    solver's result and the answer in the target's local space; ``previous_result`` lets the
    solver carry the last frame's correction over its guess onto this one. With ``cache_path``
    the answers stream into a temporary point cache; without it they are kept for per-frame
    shape keys. The scene is left on the frame it was on. On any error the temporary cache
    is removed.
    """
    scene = bpy.context.scene
    n_vertices = len(target.data.vertices)
    cache = None
    if cache_path is not None:
        cache = point_cache.PointCacheWriter(cache_path, n_vertices, start_frame=frames.start)
    kept: list[np.ndarray] | None = None if cache is not None else []
    reports: list[FrameReport] = []
    warnings: dict[str, None] = {}
    t_start = time.perf_counter()
    previous = before_previous = None
    last_result = None
    try:
        with frame_restored(scene):
            for done, frame in enumerate(frames):
                if progress is not None:
                    progress(done, len(frames), f"frame {frame} onto '{target.name}'")
                t_frame = time.perf_counter()
                evaluated = evaluated_source(source, scene, frame)
                result, local = solve_frame(
                    frame, evaluated, warm_start(previous, before_previous), last_result
                )
                previous, before_previous, last_result = result.positions, previous, carry(result)
                if cache is not None:
                    cache.add_sample(local)
                else:
                    kept.append(local)
                info = result.info
                warnings.update((f"frame {frame}: {w}", None) for w in info.warnings)
                reports.append(
                    FrameReport(
                        frame=frame,
                        iterations=info.iterations,
                        relative_residual=info.relative_residual,
                        converged=info.converged,
                        inverted_triangles=info.inverted_triangles,
                        warm_started=info.warm_started,
                        solve_seconds=info.seconds.get("total", 0.0),
                        seconds=time.perf_counter() - t_frame,
                        warnings=list(info.warnings),
                    )
                )
    except BaseException:
        if cache is not None:
            cache.discard()
        raise
    if progress is not None:
        progress(len(frames), len(frames), f"onto '{target.name}'")
    return PendingAnimation(
        source=source,
        target=target,
        frames=frames,
        reports=reports,
        seconds=time.perf_counter() - t_start,
        mask_group=mask_group,
        cache=cache,
        local_positions=kept,
        key_prefix=key_prefix or f"{source.name} frame",
        replace=replace,
        warnings=list(warnings),
    )


def carry(result: TransferResult) -> TransferResult | None:
    """What the next frame's solve is told about this frame's (its correction over its
    guess, and its solver memory); ``bench/bench_animation.py`` turns it off to measure it."""
    return result


def warm_start(previous: np.ndarray | None, before: np.ndarray | None) -> np.ndarray | None:
    """The next frame's starting point: ``previous`` moved on by its last change, if known."""
    if previous is None or before is None:
        return previous
    return 2.0 * previous - before


def commit_animation(pending: PendingAnimation, move_cache: bool = True) -> AnimationOutcome:
    """Make a solved animation visible: move the cache into place and attach its modifier, or
    write the per-frame shape keys with their keyframes.

    With ``move_cache=False`` the modifier already points at the cache's final path, but the
    file stays hidden until ``pending.move_cache()``: a batch run saves its .blend first and
    moves every file into place only when all of them are written.
    """
    target = pending.target
    what = f"the animation of frames {pending.frames.start}-{pending.frames.stop - 1}"
    require(mesh_checks.changed_problem(target, pending.target_state, what))
    outcome = AnimationOutcome(
        target=target,
        frames=pending.frames,
        reports=pending.reports,
        seconds=pending.seconds,
        warnings=list(pending.warnings),
    )
    if pending.cache is not None:
        outcome.cache_path = pending.move_cache() if move_cache else pending.cache.path
        outcome.modifier = point_cache.attach_mesh_cache(
            target, outcome.cache_path, pending.frames.start, pending.mask_group
        )
    else:
        outcome.keys = write_frame_keys(
            target,
            pending.key_prefix,
            pending.frames,
            pending.local_positions,
            mask_group=pending.mask_group,
            replace=pending.replace,
        )
    if pending.binding is not None:
        kept_bindings.keep_binding(target, *pending.binding)
    shape_key_writer.tag_changed(target)
    return outcome


def frame_key_name(prefix: str, frame: int) -> str:
    return shape_key_writer.key_name(f"{prefix} {frame}")


def write_frame_keys(
    target: bpy.types.Object,
    prefix: str,
    frames: range,
    local_positions: Sequence[np.ndarray],
    *,
    mask_group: str | None = None,
    replace: bool = False,
) -> list[bpy.types.ShapeKey]:
    """One shape key per frame, keyed 1 at its frame and 0 at the neighbouring frames.

    Keys are interpolated linearly, so between two frames the two neighbouring keys cross-fade
    (their values add up to 1) and sub-frames (motion blur) fall between the solved shapes.
    Before the range the first key stays on, after it the last.
    """
    shown = min(max(bpy.context.scene.frame_current, frames.start), frames.stop - 1)
    keys = []
    for frame, local in zip(frames, local_positions, strict=True):
        key, _ = shape_key_writer.write_shape_key(
            target, frame_key_name(prefix, frame), local, replace=replace
        )
        shape_key_writer.apply_key_settings(
            key, KeySettings(slider_min=0.0, slider_max=1.0, vertex_group=mask_group or "")
        )
        key.value = 0.0
        for neighbour in (frame - 1, frame + 1):
            if neighbour in frames:
                key.keyframe_insert("value", frame=neighbour)
        key.value = 1.0
        key.keyframe_insert("value", frame=frame)
        set_linear(key, "value")
        key.value = 1.0 if frame == shown else 0.0  # as the keyframes have it now
        keys.append(key)
    return keys


def set_linear(struct: bpy.types.bpy_struct, prop: str) -> None:
    """Make every keyframe of ``struct.prop`` interpolate linearly.

    Python's ``keyframe_insert`` makes Bezier keys whatever the preferences say. The F-curve
    is found in the action's slot (Blender 4.4 and later) or in ``action.fcurves`` (4.2).
    """
    animation = struct.id_data.animation_data
    action = animation.action
    data_path = struct.path_from_id(prop)
    if hasattr(action, "fcurves"):
        fcurves = action.fcurves
    else:
        from bpy_extras import anim_utils

        fcurves = anim_utils.action_get_channelbag_for_slot(action, animation.action_slot).fcurves
    fcurve = fcurves.find(data_path)
    for point in fcurve.keyframe_points:
        point.interpolation = "LINEAR"
