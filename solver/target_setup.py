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
from dataclasses import dataclass

import numpy as np

from .chained_frames import ChainedTurns
from .deformation_gradient import GradientOperator, deformation_gradients, triangle_frames
from .diagnostics import inverted_triangles
from .gradient_ambiguity import (
    EquilibriumRegion,
    gradient_ambiguity,
    may_be_ambiguous,
    own_rotations,
)
from .local_frames import RotationField, rest_rotation_field
from .matrices_3x3 import apply_3x3, cofactor_3x3, inverse_3x3
from .mesh_geometry import spring_lengths, triangle_normals
from .mesh_hierarchy import build_hierarchy
from .mesh_topology import PolygonMesh, any_corner, polygon_mesh
from .prepared_shapes import PreparedShape, SourceShape
from .rigid_alignment import align_parts, fit_rigid
from .spring_energy import FreeLayout, SpringEnergy, TriangleBlocks
from .springs import EDGE, INTERNAL, SHEAR, SpringNetwork, TargetSprings, casting_triangles
from .transfer_options import TransferOptions

# Internal struts are cast from the vertices of the finest level with at most this many
# (every vertex on smaller meshes); docs/benchmarks.md has what that changes.
STRUT_CAST_VERTICES = 8000
COARSEST_LEVEL = 3000  # the multigrid's coarsest level is factorised
# Struts up to this many mean edge lengths long join the factorised preconditioner: they are
# the stiff ones (k = 1/r) and, being short, add little fill-in.
PRECONDITIONER_STRUT_EDGES = 8.0


@dataclass(frozen=True)
class NetworkLengths:
    """A spring network with what every solve over it needs of the two rests.

    ``rest_source`` and ``rest_target`` are the springs' lengths on the source and target
    rests, ``zero_source`` marks those of (nearly) zero source length, and
    ``preconditioner_weights`` each spring's weight in the factorised preconditioner (0 leaves
    it out: bending springs and long struts, measured in docs/benchmarks.md).
    """

    springs: SpringNetwork
    rest_source: np.ndarray
    rest_target: np.ndarray
    zero_source: np.ndarray
    preconditioner_weights: np.ndarray

    @property
    def pairs(self) -> np.ndarray:
        return self.springs.pairs

    def subset(self, keep: np.ndarray) -> NetworkLengths:
        return NetworkLengths(
            self.springs.subset(keep),
            self.rest_source[keep],
            self.rest_target[keep],
            self.zero_source[keep],
            self.preconditioner_weights[keep],
        )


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
    size : float
        The diagonal of the target's bounding box: the stopping rule's unit.
    alignment : RigidMotion
        The global similarity from source to target rest.
    gradient : GradientOperator
        The target's gradient operator (``triangle_valid``: the triangles it can use);
        ``laplacian_dg`` is its Laplacian.
    target_springs : TargetSprings
        The springs, built as solves need them; ``springs`` is the whole network (built on
        first use) and :meth:`network` the springs a solve over some free vertices feels.
    regularization_unit : float
        The edge springs' length per unit of area: the unit of the gradient term's weight.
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
        # The target's size, the stopping rule's unit: the diagonal of its bounding box.
        self.size = float(np.linalg.norm(np.ptp(self.target_rest, axis=0)))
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
        self.target_normals = triangle_normals(self.target_rest, self.triangles)
        self.laplacian_dg = self.gradient.laplacian()
        self._frames: RotationField | None = None
        self._chained: ChainedTurns | None = None
        self._own: np.ndarray | None = None  # own rotations, found per triangle on first use
        self._own_known: np.ndarray | None = None
        self._rest_inverses: np.ndarray | None = None  # of the aligned source rest's frames
        self._whole: NetworkLengths | None = None
        self._frames_lock = threading.Lock()  # siblings of a Transfer may ask at once
        self._springs_lock = threading.Lock()
        # The surface springs have a lock of their own: they are made while struts are cast.
        self._surface_lock = threading.Lock()
        if self.options.frames == "local":
            self._frames = self.find_frames()
        cast_on = None
        for level in self.hierarchy:
            if len(level.vertices) <= STRUT_CAST_VERTICES:
                cast_on = (level.vertices, level.triangles)
                break
        self.target_springs = TargetSprings(
            self.mesh,
            self.target_rest,
            bending=self.options.bending,
            internal=self.options.internal,
            cast_on=cast_on,
        )
        # Unit of the regulariser: the edge springs' length per unit of area, so that the weight
        # is comparable between coarse and fine meshes (spring energy ~ length x strain^2,
        # gradient energy ~ area x strain^2).
        area = float(self.gradient.area.sum())
        edge_length = float(spring_lengths(self.target_rest, edge_pairs).sum())
        self.regularization_unit = edge_length / area if area > 0 else 0.0
        self.n_parts, self.part = self.mesh.components
        self.loose = ~self.mesh.vertex_used

    @property
    def n_vertices(self) -> int:
        return len(self.source_rest)

    # -- the target's own frames -----------------------------------------------------------------

    @property
    def frames(self) -> RotationField:
        """How far each part of the target is turned from the source's rest (found in the
        setup when the options take the target's own frames, else on first use)."""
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
            apply_3x3(self.source_rest, self.alignment.rotation),
            self.target_rest,
            self.triangles,
            self.gradient,
            self.laplacian_dg,
            hierarchy=self.hierarchy,
        )

    def own_rotations(self, rows: np.ndarray) -> np.ndarray:
        """(k, 3, 3) the own rotation from the source rest to the target rest of each triangle
        of ``rows``, relative to its frame (:func:`~solver.gradient_ambiguity.own_rotations`),
        found on first use per triangle and kept."""
        frames = self.frames
        with self._frames_lock:
            if self._own is None:
                self._own = np.empty((len(self.triangles), 3, 3))
                self._own_known = np.zeros(len(self.triangles), dtype=bool)
            new = rows[~self._own_known[rows]]
            if len(new):
                self._own[new] = own_rotations(
                    apply_3x3(self.source_rest, self.alignment.rotation),
                    self.target_rest,
                    self.gradient.valid[new],
                    self.triangles[new],
                    frames.triangle[new],
                    frames.triangle_turned[new],
                )
                self._own_known[new] = True
            return self._own[rows]

    def ambiguity(self, jacobians: np.ndarray) -> np.ndarray:
        """(t,) :func:`~solver.gradient_ambiguity.gradient_ambiguity` of a shape's gradients,
        0 where it cannot reach the ramp (:func:`~solver.gradient_ambiguity.may_be_ambiguous`)."""
        rows = np.flatnonzero(may_be_ambiguous(jacobians))
        ambiguity = np.zeros(len(jacobians))
        ambiguity[rows] = gradient_ambiguity(jacobians[rows], self.own_rotations(rows))
        return ambiguity

    # -- the springs ------------------------------------------------------------------------------

    @property
    def springs(self) -> SpringNetwork:
        """Every spring of the mesh (built on first use)."""
        return self.whole_network.springs

    @property
    def whole_network(self) -> NetworkLengths:
        """:meth:`network` of every vertex (built on first use, kept)."""
        with self._springs_lock:
            if self._whole is None:
                self._whole = self._lengths(self.target_springs.whole())
        return self._whole

    def network(self, free: np.ndarray | None = None) -> NetworkLengths:
        """The springs a solve over the ``free`` vertices feels (the surface springs with an
        end among them and the struts cast from them), or every spring (None)."""
        if free is None:
            return self.whole_network
        self.prepare_surface()
        with self._springs_lock:
            springs = self.target_springs.around(free)
        return self._lengths(springs)

    def network_within(self, network: NetworkLengths, free: np.ndarray) -> np.ndarray:
        """Which springs of ``network`` (a solve's over a superset of the ``free`` vertices)
        :meth:`network` of ``free`` holds, in the same order: a patch of a solved region takes
        its springs from the region's."""
        with self._springs_lock:
            return self.target_springs.felt_by(network.springs, free)

    def prepare_surface(self) -> None:
        """Make the surface springs that :meth:`network` gathers from, ahead of it (after a
        pair's first solve, which takes its region's alone)."""
        with self._surface_lock:
            if self.target_springs.whole_surface_wanted:
                self.target_springs.surface_by_vertex()

    def note_shape_solved(self) -> None:
        """A shape is solved: the next solves gather their surface springs from the whole
        mesh's, made once (a pair that solved one shape has more coming)."""
        self.target_springs.whole_surface_wanted = True

    @property
    def casting_prepared(self) -> bool:
        """Whether the struts need nothing more before :meth:`cast_struts` (none are cast,
        or what they are cast against is made)."""
        return not self.options.internal or self.target_springs.has_casting_walls

    def prepare_casting(self) -> None:
        """Make what the struts are cast against (their walls, tree and normals), ahead of
        :meth:`cast_struts`."""
        if self.options.internal:
            with self._springs_lock:
                self.target_springs.casting_walls()

    def cast_struts(self, free: np.ndarray) -> None:
        """Cast (and keep) the struts from the ``free`` vertices (bool per vertex) that
        :meth:`network` will need, ahead of it."""
        if self.options.internal:
            with self._springs_lock:
                self.target_springs.struts_from(np.flatnonzero(free))

    def _lengths(self, springs: SpringNetwork) -> NetworkLengths:
        pairs = springs.pairs
        rest_source = spring_lengths(self.source_rest, pairs)
        rest_target = spring_lengths(self.target_rest, pairs)
        in_preconditioner = np.isin(springs.kinds, (EDGE, SHEAR)) | (
            (springs.kinds == INTERNAL)
            & (rest_target <= PRECONDITIONER_STRUT_EDGES * self.edge_scale)
        )
        weights = np.where(
            in_preconditioner, 1.0 / np.maximum(rest_target, 1e-3 * self.edge_scale), 0.0
        )
        return NetworkLengths(
            springs,
            rest_source,
            rest_target,
            rest_source <= 1e-9 * self.source_edge_scale,
            weights,
        )

    # -- one deformed source ----------------------------------------------------------------------

    def measure_source(self, deformed: np.ndarray) -> SourceShape:
        """The deformed source's gradients (in the aligned source's axes), the triangles it
        turns inside out and the vertices it does not move."""
        rest, moved = self._aligned(deformed)
        if self._rest_inverses is None:
            inverses = np.broadcast_to(np.eye(3), (len(self.triangles), 3, 3)).copy()
            valid = self.triangle_valid
            inverses[valid] = inverse_3x3(triangle_frames(rest, self.triangles[valid]))
            self._rest_inverses = inverses
        q = deformation_gradients(
            rest, moved, self.triangles, self.triangle_valid, self._rest_inverses
        )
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
        expected = np.einsum("tij,tj->ti", cofactor_3x3(jac), self.target_normals)
        countable = self.triangle_valid & ~source.flipped
        offsets = moved - rest if frames is None else frames.turn_offsets(moved - rest)
        guide = self.target_rest + (ratio * self.alignment.scale) * offsets
        # What is remembered per shape (inversion repairs) holds for one choice of frames.
        digest += b"world" if frames is None else b"local"
        return PreparedShape(
            ratio, jac, expected, countable, source.flipped, guide, source.static, deformed, digest
        )

    def _aligned(self, deformed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The source rest and ``deformed`` in the aligned source's axes (turned by the global
        alignment, not yet scaled: the guide scales the offsets)."""
        rotation = self.alignment.rotation
        return apply_3x3(self.source_rest, rotation), apply_3x3(deformed, rotation)

    # -- what every stage of a solve asks of the pair -------------------------------------------

    @staticmethod
    def rest_lengths(
        network: NetworkLengths, deformed_lengths: np.ndarray, ratio: float
    ) -> np.ndarray:
        """Eq. 1 with a ratio: ``r_T * (r_S~ / r_S) ** ratio``, positive for every ratio.

        Springs of zero source length have no stretch ratio; they get the source's length
        change instead (``r_T + ratio (r_S~ - r_S)``, at least 0).
        """
        ok = ~network.zero_source
        rest = np.empty_like(network.rest_target)
        stretch = np.clip(deformed_lengths[ok] / network.rest_source[ok], 1e-6, 1e6)
        rest[ok] = network.rest_target[ok] * stretch**ratio
        rest[~ok] = np.maximum(
            network.rest_target[~ok] + ratio * (deformed_lengths[~ok] - network.rest_source[~ok]),
            0.0,
        )
        return rest

    def quadratic(self, region: EquilibriumRegion) -> tuple[np.ndarray, TriangleBlocks]:
        """The usable triangles a solve over ``region`` feels (rows of the gradient operator
        with a free corner) and the gradient term's Laplacian over them, weighted."""
        op = self.gradient
        rows = np.flatnonzero(any_corner(region.free, op.corners))
        return rows, op.laplacian_blocks(region.weights, rows)

    def layout(
        self,
        network: NetworkLengths,
        region: EquilibriumRegion,
        fixed_positions: np.ndarray,
        springs_layout: FreeLayout | None = None,
    ) -> tuple[FreeLayout, np.ndarray]:
        """The springs and the gradient term over ``region``'s free vertices, every other vertex
        held at ``fixed_positions``; and the gradient operator's rows it covers.
        ``springs_layout``, the same springs over the same free vertices and fixed positions
        without the gradient term, is reused when given."""
        rows, quadratic = self.quadratic(region)
        if springs_layout is None:
            springs_layout = FreeLayout(network.pairs, region.free, fixed_positions)
        return springs_layout.with_quadratic(quadratic), rows

    def spring_constants(self, network: NetworkLengths, shape: PreparedShape) -> tuple:
        """Eq. 1's rest lengths of ``network``'s springs for ``shape`` and their constants
        ``k = 1 / r`` (of the transferred length, as the seed says, or of the target's with
        ``stiffness="target"``)."""
        rest = self.rest_lengths(
            network, spring_lengths(shape.deformed, network.pairs), shape.ratio
        )
        floor = 1e-3 * self.edge_scale
        if self.options.stiffness == "deformed":
            stiffness = 1.0 / np.maximum(rest, floor)
        else:
            stiffness = 1.0 / np.maximum(network.rest_target, floor)
        return rest, stiffness

    def energy(
        self,
        layout: FreeLayout,
        rest: np.ndarray,
        stiffness: np.ndarray,
        rows: np.ndarray,
        region: EquilibriumRegion,
        shape: PreparedShape,
        center: np.ndarray,
    ) -> SpringEnergy:
        """The spring energy of ``shape`` over ``layout`` (``rest`` and ``stiffness`` from
        :meth:`spring_constants`) plus the gradient term, weighted per triangle by ``region``
        (``rows`` from :meth:`layout`).

        A subclass may add or replace terms (bench/coordinate_invariance.py tries a
        rotation-free regulariser that way); every stage of a solve takes its energy here.
        """
        unit = self.regularization_unit
        linear = None
        if unit > 0 and len(rows):
            gathered = shape.jacobians[self.gradient.triangle_index[rows]]
            linear = unit * self.gradient.divergence(gathered, region.weights, rows)
        return SpringEnergy(layout, rest, stiffness, unit, linear, center=center)

    def inverted(
        self, positions: np.ndarray, shape: PreparedShape, rows: np.ndarray | None = None
    ) -> np.ndarray:
        """Triangles turned against where the source turns them (those the source itself
        turns inside out are not counted): a mask over every triangle, or over ``rows``."""
        if rows is None:
            return inverted_triangles(
                positions, self.triangles, shape.expected_normals, shape.countable
            )
        return inverted_triangles(
            positions, self.triangles[rows], shape.expected_normals[rows], shape.countable[rows]
        )

    def count_inverted(self, positions: np.ndarray, shape: PreparedShape) -> int:
        """How many triangles :meth:`inverted` finds."""
        return int(np.count_nonzero(self.inverted(positions, shape)))

    def place_floating(
        self, positions: np.ndarray, guess: np.ndarray, free: np.ndarray
    ) -> np.ndarray:
        """Parts whose every vertex is ``free`` have nothing holding them but their own springs:
        each is fitted rigidly onto where the gradient transfer ``guess`` put it, which places
        it where the source moved it."""
        held_parts = np.zeros(self.n_parts, dtype=bool)
        held_parts[self.part[self.mesh.vertex_used & ~free]] = True
        if held_parts.all():
            return positions
        return align_parts(positions, guess, self.part, ~held_parts)
