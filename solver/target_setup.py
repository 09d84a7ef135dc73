# SPDX-License-Identifier: GPL-3.0-or-later
"""What a transfer measures once per source/target pair, and the operations every stage shares.

A :class:`TargetSetup` depends only on the source rest, the target rest, their shared
connectivity and the options: the mesh and its triangles, the hierarchy, the edge scales, the
global alignment, the target's gradient operator and its Laplacian, the target's own frames,
the springs and their rest lengths, the regulariser's weight, the preconditioner's weights,
the parts. It knows nothing of the caches or of the order of a solve's stages
(:class:`~solver.Transfer` keeps those); what it offers the stages is what they all need of the
pair: a deformed source measured and prepared, the rest lengths of eq. 1, the energy of a
prepared shape over a layout, the inverted-triangle test, and the placing of parts that
nothing holds.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from .chained_frames import ChainedTurns
from .deformation_gradient import GradientOperator, deformation_gradients
from .diagnostics import inverted_triangles
from .local_frames import RotationField, rest_rotation_field
from .matrices_3x3 import cofactor_3x3
from .mesh_geometry import spring_lengths, triangle_normals
from .mesh_hierarchy import build_hierarchy
from .mesh_topology import PolygonMesh, polygon_mesh
from .prepared_shapes import PreparedShape, SourceShape
from .rigid_alignment import align_parts, fit_rigid
from .spring_energy import FreeLayout, SpringEnergy
from .springs import EDGE, INTERNAL, SHEAR, SpringNetwork, build_springs, casting_triangles
from .transfer_options import TransferOptions

# Internal struts are cast from the vertices of the finest level with at most this many
# (every vertex on smaller meshes); docs/benchmarks.md has what that changes.
STRUT_CAST_VERTICES = 8000
COARSEST_LEVEL = 3000  # the multigrid's coarsest level is factorised


class TargetSetup:
    """Everything that depends only on the source rest, the target rest, the connectivity and
    the options, found once and shared by every solve of the pair.

    Parameters
    ----------
    source_rest : (n, 3) float64 array
        Source reference mesh ``S``, as :func:`~solver.input_checks.check_positions` returns it.
    target_rest : (n, 3) float64 array
        Target reference mesh ``T``, checked likewise, same vertex order and connectivity.
    faces : (m, 3) or (m, 4) int array, a sequence of polygons, or :class:`~solver.Polygons`
    options : TransferOptions

    Attributes
    ----------
    mesh : PolygonMesh
        The parsed polygons; ``triangles`` are its triangulation.
    hierarchy : list of CoarseLevel
        The coarsened levels of the target (empty on meshes of at most
        ``STRUT_CAST_VERTICES`` vertices).
    edge_scale, source_edge_scale : float
        Mean polygon-edge length of the target and of the source rest: the scale of every
        threshold.
    alignment : RigidMotion
        The global similarity from source to target rest.
    gradient : GradientOperator
        The target's gradient operator (``triangle_valid``: the triangles it can use);
        ``laplacian_dg`` is its Laplacian.
    springs : SpringNetwork
        The spring network; ``rest_source`` and ``rest_target`` are its lengths on the two
        rests, ``zero_source`` the springs of (nearly) zero source length.
    regularization_unit, regularization_weight : float
        Springs' length per unit of area, and the gradient term's weight in that unit.
    preconditioner_weights : (s,) float array
        Per spring, its weight in the factorised preconditioner (0 leaves it out).
    n_parts, part : int, (n,) int array
        The connected parts and each vertex's part; ``loose`` marks vertices of no polygon.

    Raises
    ------
    ValueError
        On bad face indices, or when every edge of a rest mesh has zero length.
    """

    def __init__(
        self,
        source_rest: np.ndarray,
        target_rest: np.ndarray,
        faces,
        options: TransferOptions,
    ) -> None:
        self.source_rest = source_rest
        self.target_rest = target_rest
        self.options = options
        n = len(source_rest)
        self.mesh: PolygonMesh = polygon_mesh(faces, n)
        self.triangles = self.mesh.triangles
        # Coarsened from the casting triangles (the fan for triangles and quads): in a fan the
        # apex neighbours every corner of its n-gon, and coarsening kept almost nothing of it.
        self.hierarchy = (
            build_hierarchy(self.target_rest, casting_triangles(self.mesh), coarsest=COARSEST_LEVEL)
            if n > STRUT_CAST_VERTICES
            else []
        )
        # Edge lengths set the scale of every threshold below (polygon edges: the edge springs).
        edge_pairs = self.mesh.edges
        self.edge_scale = (
            float(spring_lengths(self.target_rest, edge_pairs).mean()) if len(edge_pairs) else 1.0
        )
        self.source_edge_scale = (
            float(spring_lengths(self.source_rest, edge_pairs).mean()) if len(edge_pairs) else 1.0
        )
        if not self.edge_scale > 0:
            raise ValueError("target_rest: every edge has zero length")
        if not self.source_edge_scale > 0:
            raise ValueError("source_rest: every edge has zero length")
        # Global similarity from source to target: deformation gradients are taken in the
        # target's frame, so a turned or moved target gets the same deformation, turned; the
        # scale sizes the offsets that place parts nothing holds.
        self.alignment = fit_rigid(self.source_rest, self.target_rest, with_scale=True)
        source_area = np.linalg.norm(triangle_normals(self.source_rest, self.triangles), axis=1)
        self.gradient = GradientOperator(
            self.target_rest, self.triangles, usable=source_area > 1e-12 * self.source_edge_scale**2
        )
        self.triangle_valid = self.gradient.valid
        self.laplacian_dg = self.gradient.laplacian()
        # The target's own frames need only the two rest shapes and the gradient operator:
        # they are found beside the springs, in a thread (SuperLU and NumPy's array arithmetic
        # release the GIL), when the stretch solve is to use them.
        self._frames: RotationField | None = None
        self._chained: ChainedTurns | None = None
        self._frames_lock = threading.Lock()  # siblings of a Transfer may ask at once
        if self.options.frames == "local":
            with ThreadPoolExecutor(max_workers=1) as pool:
                frames = pool.submit(self.find_frames)
                self._build_springs()
            self._frames = frames.result()
        else:
            self._build_springs()
        pairs = self.springs.pairs
        self.rest_source = spring_lengths(self.source_rest, pairs)
        self.rest_target = spring_lengths(self.target_rest, pairs)
        self.zero_source = self.rest_source <= 1e-9 * self.source_edge_scale
        # Unit of the regulariser: springs' length per unit of area, so that the weight is
        # comparable between coarse and fine meshes (spring energy ~ length x strain^2,
        # gradient energy ~ area x strain^2).
        area = float(self.gradient.area.sum())
        self.regularization_unit = float(self.rest_target.sum()) / area if area > 0 else 0.0
        self.regularization_weight = self.options.regularization * self.regularization_unit
        # The factorised preconditioner holds edge and shear springs and the short internal
        # ones: those are the stiff struts (k = 1/r) and, being short, add little fill-in.
        # Bending springs and long struts stay out (measured in docs/benchmarks.md).
        in_preconditioner = np.isin(self.springs.kinds, (EDGE, SHEAR)) | (
            (self.springs.kinds == INTERNAL) & (self.rest_target <= 8.0 * self.edge_scale)
        )
        self.preconditioner_weights = np.where(
            in_preconditioner, 1.0 / np.maximum(self.rest_target, 1e-3 * self.edge_scale), 0.0
        )
        self.n_parts, self.part = self.mesh.components
        self.loose = ~self.mesh.vertex_used

    @property
    def n_vertices(self) -> int:
        return len(self.source_rest)

    # -- the target's own frames -----------------------------------------------------------------

    @property
    def frames(self) -> RotationField:
        """How far each part of the target is turned from the source's rest (found with the
        springs when the stretch solve uses the target's own frames, else on first use)."""
        with self._frames_lock:
            if self._frames is None:
                self._frames = self.find_frames()
        return self._frames

    @property
    def chained_turns(self) -> ChainedTurns:
        """The target's side of :mod:`solver.chained_frames` (set up on first use)."""
        frames = self.frames
        with self._frames_lock:
            if self._chained is None:
                self._chained = ChainedTurns(
                    self.target_rest,
                    self.triangles,
                    self.mesh.edges,
                    self.gradient.triangle_areas,
                    self.laplacian_dg,
                    self.mesh.components,
                    self.mesh.vertex_used,
                    frames,
                )
        return self._chained

    def turn_gradients(self, source: SourceShape, frames: RotationField) -> np.ndarray:
        """``source``'s gradients in the target's own ``frames``: their rotations chained joint
        by joint from what the source holds (:mod:`solver.chained_frames`) where the target is
        turned anywhere, else as they are (a subclass may turn them otherwise:
        bench/coordinate_invariance.py measures ``R Q R^T`` that way)."""
        if not frames.any_turned:
            return frames.turn_gradients(source.gradients)
        return self.chained_turns.turn_gradients(source.gradients, source.static)

    def find_frames(self) -> RotationField:
        """The rotation field of :mod:`solver.local_frames` for this pair (a subclass may find
        another: bench/coordinate_invariance.py measures the variants that way)."""
        return rest_rotation_field(
            self.source_rest @ self.alignment.rotation.T,
            self.target_rest,
            self.triangles,
            self.gradient,
            self.laplacian_dg,
            hierarchy=self.hierarchy,
        )

    def _build_springs(self) -> None:
        cast_on = None
        for level in self.hierarchy:
            if len(level.vertices) <= STRUT_CAST_VERTICES:
                cast_on = (level.vertices, level.triangles)
                break
        self.springs: SpringNetwork = build_springs(
            self.mesh,
            self.target_rest,
            bending=self.options.bending,
            internal=self.options.internal,
            internal_cast_on=cast_on,
        )

    # -- one deformed source ----------------------------------------------------------------------

    def measure_source(self, deformed: np.ndarray) -> SourceShape:
        """The deformed source's gradients (in the aligned source's axes), the triangles it
        turns inside out and the vertices it does not move."""
        rest, moved = self._aligned(deformed)
        q = deformation_gradients(rest, moved, self.triangles, self.triangle_valid)
        flipped = (np.einsum("tij,tij->t", q, cofactor_3x3(q)) <= 0) & self.triangle_valid
        motion = np.linalg.norm(deformed - self.source_rest, axis=1)
        static = motion <= self.options.static_tolerance * self.source_edge_scale
        return SourceShape(q, flipped, static)

    def prepare_shape(
        self,
        source: SourceShape,
        deformed: np.ndarray,
        digest: bytes,
        ratio: float,
        frames: RotationField | None = None,
    ) -> PreparedShape:
        """``source`` (measured from ``deformed``, named by ``digest``) at ``ratio``: its
        gradients, their normal maps and the offset guide, in the target's own ``frames`` when
        given, else in the aligned source's axes."""
        rest, moved = self._aligned(deformed)
        if frames is not None and source.turned is None:
            source.turned = self.turn_gradients(source, frames)
        jac = source.jacobians(ratio, frames)
        # A linear map J sends a plane's normal along cof(J) n (= det(J) J^-T n): no polar
        # decomposition is needed to know which way a transferred triangle should face.
        normal_maps = cofactor_3x3(jac)
        offsets = moved - rest if frames is None else frames.turn_offsets(moved - rest)
        guide = self.target_rest + (ratio * self.alignment.scale) * offsets
        # What is remembered per shape (inversion repairs) holds for one choice of frames.
        digest += b"world" if frames is None else b"local"
        return PreparedShape(
            ratio, jac, normal_maps, source.flipped, guide, source.static, deformed, digest
        )

    def _aligned(self, deformed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The source rest and ``deformed`` in the aligned source's axes (turned by the global
        alignment, not yet scaled: the guide scales the offsets)."""
        rotation = self.alignment.rotation
        return self.source_rest @ rotation.T, deformed @ rotation.T

    # -- what every stage of a solve asks of the pair -------------------------------------------

    def rest_lengths(self, deformed_lengths: np.ndarray, ratio: float) -> np.ndarray:
        """Eq. 1 with a ratio: ``r_T * (r_S~ / r_S) ** ratio``, positive for every ratio.

        Springs of zero source length have no stretch ratio; they get the source's length
        change instead (``r_T + ratio (r_S~ - r_S)``, at least 0).
        """
        ok = ~self.zero_source
        rest = np.empty_like(self.rest_target)
        stretch = np.clip(deformed_lengths[ok] / self.rest_source[ok], 1e-6, 1e6)
        rest[ok] = self.rest_target[ok] * stretch**ratio
        rest[~ok] = np.maximum(
            self.rest_target[~ok] + ratio * (deformed_lengths[~ok] - self.rest_source[~ok]), 0.0
        )
        return rest

    def energy(
        self,
        layout: FreeLayout,
        shape: PreparedShape,
        center: np.ndarray,
        triangle_weights: np.ndarray | None = None,
    ) -> SpringEnergy:
        """The spring energy of ``shape`` (eq. 1 rest lengths) plus the regulariser, whose
        weight ``triangle_weights`` scales per usable triangle (the inversion repair's boost).

        A subclass may add or replace terms (bench/coordinate_invariance.py tries a
        rotation-free regulariser that way); every stage of a solve takes its energy here.
        """
        rest = self.rest_lengths(spring_lengths(shape.deformed, self.springs.pairs), shape.ratio)
        floor = 1e-3 * self.edge_scale
        if self.options.stiffness == "deformed":
            stiffness = 1.0 / np.maximum(rest, floor)
        else:
            stiffness = 1.0 / np.maximum(self.rest_target, floor)
        weight = self.regularization_weight
        linear = None
        if weight > 0:
            op = self.gradient
            linear = weight * op.divergence(shape.jacobians[op.triangle_index], triangle_weights)
        return SpringEnergy(layout, rest, stiffness, weight, linear, center=center)

    def inverted(self, positions: np.ndarray, shape: PreparedShape) -> np.ndarray:
        """Triangles turned against where the source turns them (those the source itself
        turns inside out are not counted)."""
        valid = self.triangle_valid & ~shape.source_flipped
        return inverted_triangles(
            positions, self.target_rest, self.triangles, shape.normal_maps, valid
        )

    def count_inverted(self, positions: np.ndarray, shape: PreparedShape) -> int:
        """How many triangles :meth:`inverted` finds."""
        return int(np.count_nonzero(self.inverted(positions, shape)))

    def place_floating(
        self, positions: np.ndarray, guess: np.ndarray, floating_parts: np.ndarray
    ) -> np.ndarray:
        """Parts that nothing holds (``floating_parts``, bool per part) are only defined up to a
        rigid motion: fit them onto the gradient-transfer ``guess``, which places them where
        the source moved them."""
        if not floating_parts.any():
            return positions
        return align_parts(positions, guess, self.part, floating_parts)
