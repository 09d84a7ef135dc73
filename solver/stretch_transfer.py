# SPDX-License-Identifier: GPL-3.0-or-later
"""Stretch transfer: the public ``transfer`` function and the reusable ``Transfer`` class.

One :class:`Transfer` holds everything that depends only on the source reference, the target
reference and their shared connectivity (its :class:`~solver.target_setup.TargetSetup`:
springs, source/target rest lengths, the target's gradient operator, its own frames) and, per
set of fixed vertices, the factorised matrices. Each :meth:`Transfer.solve` then costs one
shape's worth of work.

Here: the order of a solve (checks, frames, shape, the gradient transfer, where its gradients
are ambiguous, the equilibrium of the springs there, the repair, placement, soft pins) and
what is kept between solves to save work: the deformed sources measured, the fixed sets, the
preconditioners, and L-BFGS's memory for a warm start the caller asks for. None of it
changes an answer: the same shape and options give the same positions, to the bit, whatever
was solved before. Everything below it is a module of its own that imports nothing from here:
the setup in :mod:`solver.target_setup`, the per-shape records in
:mod:`solver.prepared_shapes`, what is built per set of held vertices in
:mod:`solver.fixed_sets`, where the springs act in :mod:`solver.gradient_ambiguity`, a region's
problem in :mod:`solver.equilibrium_problems`, the inversion repair in
:mod:`solver.inversion_repair`, a stage's minimisation and report in
:mod:`solver.solve_stages`, the options in :mod:`solver.transfer_options`.
"""

from __future__ import annotations

import hashlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .diagnostics import TransferInfo
from .equilibrium_problems import Problems, RegionProblem
from .fixed_sets import FixedSets
from .gradient_ambiguity import EquilibriumRegion, equilibrium_region, whole_region
from .input_checks import (
    check_flag,
    check_pins,
    check_positions,
    check_ratio,
    check_tolerance,
    check_whole_number,
)
from .inversion_repair import inverted_in, region_rows, repair_inversions
from .local_frames import RotationField
from .lru_cache import LRUCache
from .mesh_topology import polygon_mesh
from .prepared_shapes import PreparedShape, SourceShape
from .rigid_alignment import is_mirror_image
from .solve_stages import keep_stage_answer, minimize_stage
from .surface_correspondence import (
    Correspondence,
    check_correspondence,
    check_landmarks,
    find_correspondence,
)
from .target_setup import TargetSetup
from .transfer_options import TransferOptions

# New methods go last: Blender stores an enum property by its position, so a key's recipe
# saved in a .blend file keeps naming the method it was made with.
METHODS = ("stretch", "deformation_gradient", "offset", "local_deformation_gradient")
# The methods that take the source's gradients and offsets in the target's own frames; the
# plain deformation gradient stays Sumner and Popovic's, in world axes.
_LOCAL_METHODS = ("local_deformation_gradient",)
CACHE_SIZE = 4  # entries of each cache: fixed sets, source shapes, preconditioners
# The reflection a target that is a mirror image of the source is solved through.
MIRROR = np.array([-1.0, 1.0, 1.0])
MIRRORED_WARNING = (
    "the target is a mirror image of the source (a negative scale?): it got the mirror image"
    " of the transfer onto its reflection"
)


@dataclass
class TransferResult:
    """``positions``: (n, 3) float64 target deformed mesh; ``info``: :class:`TransferInfo`.

    ``guess`` is the deformation-gradient transfer the stretch solve was measured against
    (None for other methods): passed back as ``previous=``, the correction over it carries on.
    """

    positions: np.ndarray
    info: TransferInfo
    guess: np.ndarray | None = None


class _FromSetup:
    """An attribute of :class:`Transfer` that is its setup's, under the same name.

    Read-only: assigning one on a ``Transfer`` would leave the setup, which every solve reads,
    as it was; change ``transfer.setup`` itself where an experiment must (and clear the fixed
    sets built from it).
    """

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, transfer: Transfer | None, owner: type | None = None) -> Any:
        if transfer is None:
            return self
        return getattr(transfer.setup, self.name)

    def __set__(self, transfer: Transfer, value: Any) -> None:
        raise AttributeError(
            f"{self.name} is the setup's: set transfer.setup.{self.name} (read by every solve)"
        )


class Transfer:
    """Transfers deformations of one source onto one target, reusing all precomputation.

    Not thread-safe: :meth:`solve` fills caches (factorisations per set of fixed vertices and
    per region, the last deformed shapes). Serialise calls on one object; separate objects
    are independent, and so are the :meth:`sibling` objects that share one setup: independent
    shapes are solved in parallel on siblings, one per thread. The caches only save work: a
    solve's answer depends on its shape and options alone, never on what was solved before,
    except where a caller asks for a warm start (``initial=``, ``previous=``).

    The keyword options (``bending``, ``internal``, ``regularization``, ``equilibrium``,
    ``stiffness``, ``tolerance``, ``max_iterations``, ``max_seconds``, ``keep_static``,
    ``static_tolerance``, ``solver``, ``multigrid``, ``repair_inversions``, ``frames``) are
    those of :class:`~solver.transfer_options.TransferOptions`, which says what each does and
    accepts; the defaults are its defaults. They are checked and kept, read-only, as
    ``self.options``. A solve's own ``tolerance`` and ``repair_inversions`` are arguments of
    :meth:`solve`.

    What depends only on the pair and the options is ``self.setup``, a
    :class:`~solver.target_setup.TargetSetup` (of the class ``setup_class``); its attributes
    (``springs``, ``edge_scale``, ``gradient``, ...) read the same, read-only, on the
    ``Transfer``.

    Parameters
    ----------
    source_rest : (n, 3) float array
        Source reference mesh ``S``.
    target_rest : (n, 3) or, with ``target_faces``, (k, 3) float array
        Target reference mesh ``T``, same vertex order and connectivity (unless
        ``target_faces`` says otherwise).
    faces : (m, 3) or (m, 4) int array, a sequence of polygons, or :class:`~solver.Polygons`
        The source's faces (and the target's, without ``target_faces``).
    target_faces : as ``faces``, optional
        The target's own faces, when its topology is not the source's. Each target vertex is
        then bound to a point of the source's surface (found from geometry, in this call:
        ``self.correspondence``, :mod:`solver.surface_correspondence`), and every solve
        transfers through those points onto the target's own springs and frames. Solves
        still take the source's ``(n, 3)`` deformed shapes, and return the target's ``(k, 3)``.
        Faces equal to the source's take the same-topology path.
    landmarks : sequence of (source vertices, target vertices), optional
        With ``target_faces``: features the correspondence must keep together, each a pair of
        index arrays (one vertex each for a point; a loop or a patch each for a rim or an
        area). :mod:`solver.surface_correspondence` says how they pull.
    correspondence : Correspondence, optional
        With ``target_faces``: the ``correspondence`` of an earlier ``Transfer`` of the same
        rest shapes, faces and landmarks, used instead of finding it again (a binding kept
        with the target). It is checked against both meshes, not against how it was found.

    Raises
    ------
    ValueError
        On arrays of the wrong shape, NaN, infinite or overflowing coordinates, bad face
        indices, options of the wrong type or value, or a target the source does not cover.
    """

    # A subclass may measure the pair its own way (bench/coordinate_invariance.py swaps the
    # rotation field and the regulariser).
    setup_class: type[TargetSetup] = TargetSetup

    # The setup's, under the names they have on a Transfer (TargetSetup says what each holds).
    source_rest = _FromSetup()
    options = _FromSetup()
    mesh = _FromSetup()
    triangles = _FromSetup()
    edge_scale = _FromSetup()
    alignment = _FromSetup()
    gradient = _FromSetup()
    springs = _FromSetup()

    def __init__(
        self,
        source_rest,
        target_rest,
        faces,
        *,
        target_faces=None,
        landmarks=None,
        correspondence: Correspondence | None = None,
        bending: bool = TransferOptions.bending,
        internal: bool = TransferOptions.internal,
        regularization: float = TransferOptions.regularization,
        equilibrium: str = TransferOptions.equilibrium,
        stiffness: str = TransferOptions.stiffness,
        tolerance: float = TransferOptions.tolerance,
        max_iterations: int = TransferOptions.max_iterations,
        max_seconds: float = TransferOptions.max_seconds,
        keep_static: bool = TransferOptions.keep_static,
        static_tolerance: float = TransferOptions.static_tolerance,
        solver: str = TransferOptions.solver,
        multigrid: str | bool = TransferOptions.multigrid,
        repair_inversions: bool = TransferOptions.repair_inversions,
        frames: str = TransferOptions.frames,
    ) -> None:
        start = time.perf_counter()
        source_rest = check_positions("source_rest", source_rest)
        self.n_source_vertices = len(source_rest)
        # A target of its own topology is solved through a source of its topology: the
        # target's vertices bound to the source's surface (solver/surface_correspondence.py).
        self.correspondence: Correspondence | None = None
        count = None if target_faces is not None else len(source_rest)
        target_rest = check_positions("target_rest", target_rest, count)
        if landmarks is not None:
            if target_faces is None:
                raise ValueError(
                    "landmarks: they tie a target of another topology to the source, so they "
                    "need target_faces"
                )
            landmarks = check_landmarks(landmarks, len(source_rest), len(target_rest))
        if correspondence is not None:
            if target_faces is None:
                raise ValueError(
                    "correspondence: it binds a target of another topology, so it "
                    "needs target_faces"
                )
            check_correspondence(correspondence, len(source_rest), len(target_rest))
        if target_faces is not None:
            source_triangles = polygon_mesh(faces, len(source_rest)).triangles
            target_mesh = polygon_mesh(target_faces, len(target_rest))
            same = len(target_rest) == len(source_rest) and np.array_equal(
                target_mesh.triangles, source_triangles
            )
            if not same and correspondence is not None:
                self.correspondence = correspondence
            elif not same:
                found = time.perf_counter()
                self.correspondence = find_correspondence(
                    source_rest,
                    source_triangles,
                    target_rest,
                    target_mesh.triangles,
                    landmarks or (),
                )
                self.correspondence.seconds = time.perf_counter() - found
            if not same:
                source_rest = self.correspondence.binding.read(source_rest)
                faces = target_faces
        # A mirror image of the source (inside out under their shared faces) is solved as the
        # mirror image of the transfer onto its reflection, which faces the source's way.
        self.mirrored = is_mirror_image(source_rest, target_rest)
        if self.mirrored:
            target_rest = target_rest * MIRROR
        options = TransferOptions(
            bending=bending,
            internal=internal,
            regularization=regularization,
            equilibrium=equilibrium,
            stiffness=stiffness,
            tolerance=tolerance,
            max_iterations=max_iterations,
            max_seconds=max_seconds,
            keep_static=keep_static,
            static_tolerance=static_tolerance,
            solver=solver,
            multigrid=multigrid,
            repair_inversions=repair_inversions,
            frames=frames,
        )
        self.setup: TargetSetup = self.setup_class(source_rest, target_rest, faces, options)
        self._start_caches()
        self.setup_seconds = time.perf_counter() - start

    def _start_caches(self) -> None:
        """What solves fill and later solves reuse, empty."""
        self._fixed_sets = FixedSets(CACHE_SIZE)
        self._source_shapes: LRUCache[bytes, SourceShape] = LRUCache(CACHE_SIZE)
        self._problems = Problems(CACHE_SIZE)
        # The last stretch solve's L-BFGS curvature pairs, keyed by the region they belong to:
        # a warm start the caller asks for continues with them.
        self._curvature: tuple = (None, [])

    def sibling(self) -> Transfer:
        """Another ``Transfer`` on this one's setup, with caches of its own.

        The setup (rest shapes, frames, springs) is shared, so siblings may solve at the same
        time in separate threads at no cost of setting up again; what one solve keeps for
        later ones (factorisations) stays with its object. Every answer is the one this object
        would give.
        """
        other = object.__new__(type(self))
        other.setup = self.setup
        other.mirrored = self.mirrored
        other.n_source_vertices = self.n_source_vertices
        other.correspondence = self.correspondence
        other._start_caches()
        other.setup_seconds = 0.0
        return other

    # -- public ---------------------------------------------------------------------------------

    @property
    def n_vertices(self) -> int:
        return self.setup.n_vertices

    @property
    def target_rest(self) -> np.ndarray:
        """The target reference mesh as given (the setup holds its reflection when the target
        is a mirror image of the source: ``mirrored``)."""
        rest = self.setup.target_rest
        return rest * MIRROR if self.mirrored else rest

    @property
    def frames(self) -> RotationField:
        """How far each part of the target is turned from the source's rest (found during
        the setup when the options take the target's own frames, else on first use)."""
        return self.setup.frames

    def forget_shapes(self) -> None:
        """Drop what is kept per deformed source (its gradients) and per region (their
        factorisations, L-BFGS memory); the precomputation for the target stays. The next
        solve of a shape then costs what a new shape costs (the benchmark's further pose)."""
        self._source_shapes.clear()
        self._problems.clear()
        self._curvature = (None, [])

    def solve(
        self,
        source_deformed,
        ratio: float = 1.0,
        pinned=None,
        method: str = "stretch",
        initial=None,
        previous: TransferResult | None = None,
        *,
        tolerance: float | None = None,
        max_iterations: int | None = None,
        repair_inversions: bool | None = None,
    ) -> TransferResult:
        """Deform the target as ``source_deformed`` deforms the source.

        Parameters
        ----------
        source_deformed : (n, 3) float array
            Source deformed mesh ``S~``.
        ratio : float
            0 gives the target itself, 1 the full transfer, values between interpolate and
            values above 1 exaggerate (rest lengths ``r_T * (r_S~ / r_S) ** ratio`` stay
            positive for every ratio); limited to [-10, 10].
        pinned : None, int array, bool mask or float weights in [0, 1]
            Vertices held at their target positions. A weight ``w`` keeps that share of the
            vertex where the target has it: it moves ``1 - w`` of the way the transfer
            without soft pins moves it (1 holds it exactly, and the transfer around it knows;
            0 leaves it free). An int array is a list of indices, but one of length n holding
            only 0s and 1s is read as a mask (see :func:`~solver.input_checks.check_pins`).
        method : {"stretch", "deformation_gradient", "offset", "local_deformation_gradient"}
            The stretch transfer; Sumner and Popovic's deformation-gradient transfer in world
            axes (after the global similarity fit), the reference of the field; the plain
            offset copy ``T + ratio (S~ - S)``; or the deformation-gradient transfer with
            every source gradient turned into the target's own frames (the stretch solve's
            starting guess).
        initial : (n, 3) float array, optional
            A previous answer to start the stretch solve from (a warm start); used when it
            has lower energy than the gradient transfer.
        previous : TransferResult, optional
            The result of an earlier solve on this object (the previous frame of an
            animation): how far its answer moved from its own gradient transfer is carried
            onto this solve's, another starting candidate. When a warm start or this
            candidate is chosen, the last stretch solve's L-BFGS memory (over the same
            region) starts this one too, so nearby solves (the ratio slider's steps) take
            fewer iterations.
        tolerance : float, optional
            This solve's stopping rule instead of the object's (the share of the target's
            size that the last step may still move a vertex; the ratio slider's drag preview
            uses a looser one).
        max_iterations : int, optional
            This solve's cap on each stage's iterations instead of the object's, so that one
            setup serves solves of several qualities.
        repair_inversions : bool, optional
            Run the inversion repair for this solve or not, instead of the object's option.

        Returns
        -------
        TransferResult
        """
        t_start = time.perf_counter()
        setup = self.setup
        deformed = check_positions("source_deformed", source_deformed, self.n_source_vertices)
        if self.correspondence is not None:
            deformed = self.correspondence.binding.read(deformed)
        ratio = check_ratio(ratio)
        if method not in METHODS:
            raise ValueError(f"method: expected one of {', '.join(METHODS)}, got {method!r}")
        pins = check_pins(pinned, self.n_vertices)
        if initial is not None:
            initial = check_positions("initial", initial, self.n_vertices)
        if self.mirrored:  # the setup solves the target's reflection
            if initial is not None:
                initial = initial * MIRROR
            if previous is not None and previous.guess is not None:
                previous = TransferResult(
                    previous.positions * MIRROR, previous.info, previous.guess * MIRROR
                )
        tolerance = setup.options.tolerance if tolerance is None else check_tolerance(tolerance)
        if max_iterations is None:
            max_iterations = setup.options.max_iterations
        else:
            max_iterations = check_whole_number("max_iterations", max_iterations)
        if repair_inversions is None:
            repair_inversions = setup.options.repair_inversions
        else:
            repair_inversions = check_flag("repair_inversions", repair_inversions)
        info = TransferInfo(method=method, ratio=ratio, parts=setup.n_parts)
        info.tolerance = tolerance
        info.size = setup.size
        info.move_tolerance = tolerance * setup.size
        info.max_iterations = max_iterations
        info.degenerate_polygons = setup.mesh.n_degenerate
        info.degenerate_triangles = int(np.count_nonzero(~setup.triangle_valid))
        info.loose_vertices = int(setup.loose.sum())

        # A solve over a region of the springs casts struts from it. What they are cast
        # against does not depend on the shape: it is made on the other core while this one
        # measures the shape.
        over_region = (
            method == "stretch" and ratio != 0.0 and setup.options.equilibrium != "everywhere"
        )
        walls_ahead = None
        if over_region and not setup.casting_prepared:
            walls_ahead = _InBackground(setup.prepare_casting)
        local = method in _LOCAL_METHODS or (
            method == "stretch" and setup.options.frames == "local"
        )
        try:
            t0 = time.perf_counter()
            frames = self.frames if local else None
            frames_seconds = time.perf_counter() - t0
            shape = self._prepare_shape(deformed, ratio, frames)
        except BaseException:
            if walls_ahead is not None:  # never left running past the solve
                walls_ahead.wait()
            raise
        if frames is not None:
            info.seconds["frames"] = frames_seconds
            info.frames = "local"
            info.turned_triangles = int(np.count_nonzero(frames.triangle_turned))
            info.largest_turn_degrees = float(frames.vertex_degrees.max(initial=0.0))
        hard = pins >= 1.0
        soft = (pins > 0) & ~hard
        static = shape.static if setup.options.keep_static else np.zeros(self.n_vertices, bool)
        info.static_vertices = int(static.sum())
        info.pinned_vertices = int(hard.sum())
        info.soft_pinned_vertices = int(soft.sum())
        info.source_inverted_triangles = int(np.count_nonzero(shape.source_flipped))
        info.seconds["prepare"] = time.perf_counter() - t_start

        held = static | hard | setup.loose
        guess = None
        if method == "offset" or ratio == 0.0:
            positions = setup.target_rest + ratio * (deformed - setup.source_rest)
        else:
            # The springs' region and its struts need only the shape: they are found on the
            # other core while the gradient transfer factorises and solves.
            ahead = None
            if over_region:
                ahead = _InBackground(self._region_and_struts, shape, held, early=True)
            try:
                t0 = time.perf_counter()
                fixed_set = self._fixed_sets.get(setup, held)
                info.seconds["factorize"] = time.perf_counter() - t0
                info.free_vertices = int(fixed_set.free.sum())
                if fixed_set.grids:
                    info.multigrid_levels = [fixed_set.grids[0].shape[0]] + [
                        grid.shape[1] for grid in fixed_set.grids
                    ]
                t0 = time.perf_counter()
                guess = fixed_set.gradient_solver.solve(
                    shape.jacobians, setup.target_rest, shape.guide, 1e-8
                )
                info.seconds["guess"] = time.perf_counter() - t0
                guess_inverted = setup.inverted(guess, shape)
                info.inverted_in_guess = int(np.count_nonzero(guess_inverted))
                positions, inverted = guess, guess_inverted
                if method == "stretch":
                    # What needs no struts, while they are cast; nothing for a shape the
                    # springs have nowhere to solve (a pair of only those never makes it).
                    early = None if ahead is None else ahead.early_value()
                    if early is not None and early.n_free:
                        setup.prepare_surface()
                    positions, inverted = self._equilibrium(
                        shape,
                        held,
                        guess,
                        guess_inverted,
                        initial,
                        previous,
                        info,
                        repair_inversions,
                        None if ahead is None else ahead.result(),
                    )
                    setup.note_shape_solved()
            finally:
                # Never left running past the solve, whatever it raised.
                for thread in (walls_ahead, ahead):
                    if thread is not None:
                        thread.wait()
        if positions is guess:  # the result's guess stays the gradient transfer as it came
            positions = np.array(guess, copy=True)
        positions[setup.loose] = shape.guide[setup.loose]
        if soft.any():
            # A soft pin of weight w keeps that share of the vertex at the target's shape.
            rest = setup.target_rest[soft]
            positions[soft] = rest + (1.0 - pins[soft])[:, None] * (positions[soft] - rest)
        if guess is None or soft.any():
            info.inverted_triangles = setup.count_inverted(positions, shape)
        else:
            info.inverted_triangles = int(np.count_nonzero(inverted))
        if info.inverted_triangles > info.inverted_in_guess and method == "stretch":
            info.warnings.append(
                f"{info.inverted_triangles} triangles came out inverted "
                f"({info.inverted_in_guess} in the gradient transfer it started from)"
            )
        if not np.all(np.isfinite(positions)):  # never hand NaN to a caller
            raise FloatingPointError("transfer produced non-finite positions")
        guess = guess if method == "stretch" else None
        if self.mirrored:
            info.mirrored = True
            info.warnings.append(MIRRORED_WARNING)
            positions = positions * MIRROR
            guess = None if guess is None else guess * MIRROR
        if self.correspondence is not None:
            distance = self.correspondence.distance
            info.correspondence = {
                "median_distance": float(np.median(distance)) if len(distance) else 0.0,
                "largest_distance": float(distance.max()) if len(distance) else 0.0,
                "folded_share": self.correspondence.folded_share,
            }
            info.warnings.append(
                "the target has its own topology: its vertices were bound to the source's "
                f"surface from geometry ({self.correspondence.folded_share:.1%} of its "
                "triangles folded there); in a face an expression can slide onto the part "
                "next to it"
            )
            if self.correspondence.wants_landmarks(self.n_source_vertices):
                info.warnings.append(
                    f"the target has {len(distance)} vertices to the source's "
                    f"{self.n_source_vertices}: a feature of its face is a few of its vertices, "
                    "which a binding from geometry alone can miss; landmarks on the lids, lips "
                    "and brows hold them"
                )
        info.seconds["total"] = time.perf_counter() - t_start
        return TransferResult(positions, info, guess)

    # -- pieces ---------------------------------------------------------------------------------

    def _prepare_shape(
        self, deformed: np.ndarray, ratio: float, frames: RotationField | None = None
    ) -> PreparedShape:
        """The source's gradients, their normal maps and the offset guide for one solve, in
        the target's own ``frames`` when given, else in the aligned source's axes (the
        deformed source measured once, then kept)."""
        digest = hashlib.blake2b(deformed.tobytes(), digest_size=16).digest()
        source = self._source_shapes.get(digest)
        if source is None:
            source = self._source_shapes.put(digest, self.setup.measure_source(deformed))
        return self.setup.prepare_shape(source, deformed, digest, ratio, frames)

    def _region(self, shape: PreparedShape, held: np.ndarray) -> EquilibriumRegion:
        """Where the springs solve this shape: around its ambiguous gradients, or everywhere."""
        setup = self.setup
        regularization = setup.options.regularization
        if setup.options.equilibrium == "everywhere":
            return whole_region(setup.gradient, held, regularization)
        ambiguity = setup.ambiguity(shape.jacobians)
        return equilibrium_region(setup.mesh, setup.gradient, ambiguity, held, regularization)

    def _region_and_struts(
        self, hand: Callable[[EquilibriumRegion], None], shape: PreparedShape, held: np.ndarray
    ) -> EquilibriumRegion:
        """:meth:`_region`, handed on (``hand``) as soon as it is found, with the struts from
        its free vertices cast (and kept)."""
        region = self._region(shape, held)
        hand(region)
        if region.n_free:
            self.setup.cast_struts(region.free)
        return region

    def _equilibrium(
        self,
        shape: PreparedShape,
        held: np.ndarray,
        guess: np.ndarray,
        guess_inverted: np.ndarray,
        initial: np.ndarray | None,
        previous: TransferResult | None,
        info: TransferInfo,
        repair: bool,
        region: EquilibriumRegion | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The equilibrium of the springs over the shape's ``region`` (found here if not
        given), every other vertex at the gradient transfer ``guess`` (whose inverted
        triangles are ``guess_inverted``), repaired where the springs flipped triangles; and
        its inverted triangles."""
        setup = self.setup
        t0 = time.perf_counter()
        if region is None:
            region = self._region(shape, held)
        info.ambiguous_triangles = region.seeds
        info.equilibrium_vertices = region.n_free
        info.start = "deformation gradient"
        if region.n_free == 0:
            info.seconds["solve"] = time.perf_counter() - t0
            return guess, guess_inverted
        whole = setup.options.equilibrium == "everywhere"
        problem = self._problems.problem(setup, region, shape, guess, whole)
        info.springs = problem.network.springs.counts()
        info.zero_length_springs = int(problem.network.zero_source.sum())
        if info.zero_length_springs:
            info.warnings.append(
                f"{info.zero_length_springs} springs have zero length in the source reference; "
                "their length change is copied instead of their stretch ratio"
            )
        carried = None
        if previous is not None and previous.guess is not None:
            carried = guess + (previous.positions - previous.guess)
        positions = self._minimize(problem, shape, guess, initial, carried, info)
        info.seconds["solve"] = time.perf_counter() - t0
        if repair and setup.options.regularization >= 0:
            t0 = time.perf_counter()
            positions = repair_inversions(
                setup,
                self._problems,
                region,
                shape,
                guess,
                positions,
                guess_inverted,
                info,
                whole,
                info.move_tolerance,
            )
            info.seconds["repair"] = time.perf_counter() - t0
        rows = region_rows(setup, region)
        return positions, inverted_in(setup, positions, shape, guess_inverted, rows)

    def _minimize(
        self,
        problem: RegionProblem,
        shape: PreparedShape,
        guess: np.ndarray,
        initial: np.ndarray | None,
        carried: np.ndarray | None,
        info: TransferInfo,
    ) -> np.ndarray:
        """The region's equilibrium from the lowest-energy start: the gradient transfer, or a
        warm start the caller gave (an earlier answer, or an earlier correction carried)."""
        setup = self.setup
        free_index = problem.free_index
        energy, reference = problem.energy, problem.reference
        positions = np.array(guess, copy=True)
        # Below this the springs already rest at the target (parts that only move rigidly):
        # the force is round-off, nothing to solve.
        negligible = 1e-10 * float(np.linalg.norm(energy.stiffness)) * setup.edge_scale
        if reference <= negligible:
            return positions
        candidates = {"deformation gradient": guess}
        if initial is not None:
            candidates["warm start"] = initial
        if carried is not None:
            candidates["previous correction"] = carried
        energies = {name: energy.energy(x[free_index]) for name, x in candidates.items()}
        info.start = min(energies, key=energies.get)
        info.warm_started = info.start != "deformation gradient"
        curvature = ()
        if info.warm_started and self._curvature[0] == problem.key:
            curvature = self._curvature[1]
        positions[free_index], stats = minimize_stage(
            energy,
            candidates[info.start][free_index],
            problem.preconditioner,
            reference,
            info,
            "solve",
            setup.options,
            info.move_tolerance,
            curvature,
        )
        keep_stage_answer(info, stats, reference, "solve")
        self._curvature = problem.key, stats.curvature
        return setup.place_floating(positions, guess, problem.region.free)


def transfer(
    source_rest,
    source_deformed,
    target_rest,
    faces,
    ratio: float = 1.0,
    pinned=None,
    method: str = "stretch",
    *,
    target_faces=None,
    **options,
) -> np.ndarray:
    """Deform ``target_rest`` as ``source_deformed`` deforms ``source_rest``.

    One-shot form of :class:`Transfer`; ``options`` are its keyword arguments, and
    ``target_faces`` the target's own faces when its topology is not the source's. Returns the
    (n, 3) float64 target deformed positions.
    """
    return (
        Transfer(source_rest, target_rest, faces, target_faces=target_faces, **options)
        .solve(source_deformed, ratio=ratio, pinned=pinned, method=method)
        .positions
    )


class _InBackground:
    """``function(*args)`` run on a thread of its own; :meth:`result` waits for it and returns
    its value or raises what it raised. With ``early``, ``function`` gets a first argument
    ``hand`` it may call once with a value wanted before it ends: :meth:`early_value` waits
    for that value (or for the end, and then gives None)."""

    def __init__(self, function, *args, early: bool = False) -> None:
        self._value: Any = None
        self._early: Any = None
        self._handed = threading.Event()
        self._error: BaseException | None = None
        if early:
            args = (self._hand, *args)
        self._thread = threading.Thread(target=self._run, args=(function, args), daemon=True)
        self._thread.start()

    def _hand(self, value: Any) -> None:
        self._early = value
        self._handed.set()

    def _run(self, function, args) -> None:
        try:
            self._value = function(*args)
        except BaseException as error:  # handed to the caller by result()
            self._error = error
        finally:
            self._handed.set()

    def early_value(self) -> Any:
        self._handed.wait()
        return self._early

    def wait(self) -> None:
        """Wait for it to finish, raising nothing."""
        self._thread.join()

    def result(self) -> Any:
        self._thread.join()
        if self._error is not None:
            raise self._error
        return self._value
