# SPDX-License-Identifier: GPL-3.0-or-later
"""Minimisers that find the equilibrium of a :class:`~solver.spring_energy.SpringEnergy`.

Newton-Raphson is the seed's method; L-BFGS with a prefactored Laplacian as its first Hessian
guess (the quasi-Newton method of Liu, Bouaziz and Kavan 2017) is measured against it in
``docs/benchmarks.md``. Both:

- never accept a step that raises the energy (backtracking Armijo line search),
- stop when no vertex is predicted to move further than ``move_tolerance`` (a length: the
  largest vertex move of the full quasi-Newton or Newton step, which for the local quadratic
  model is the distance still to go), when the gradient norm falls below
  ``gradient_tolerance`` (an absolute force), after ``max_iterations``, after
  ``max_seconds``, or when the line search can no longer lower the energy (``stalled``).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from .sparse_factorization import FactorizedSPD
from .spring_energy import SpringEnergy

Preconditioner = Callable[[np.ndarray], np.ndarray]


@dataclass
class SolveStats:
    """What one minimisation did.

    ``trace`` holds ``(seconds since start, gradient norm)`` after every iteration, which the
    benchmark uses to read off the time to each tolerance; ``moves`` the largest predicted
    vertex move at each iteration's start (what the stopping rule compares).
    """

    method: str
    iterations: int = 0
    energy: float = float("nan")
    gradient_norm: float = float("nan")
    predicted_move: float = float("inf")
    converged: bool = False
    stalled: bool = False
    seconds: float = 0.0
    trace: list[tuple[float, float]] = field(default_factory=list)
    moves: list[float] = field(default_factory=list)
    # L-BFGS's curvature pairs at the end (s, t, 1 / s.t): a nearby solve can start with them.
    curvature: list[tuple[np.ndarray, np.ndarray, float]] = field(default_factory=list, repr=False)
    started: float = field(default_factory=time.perf_counter, repr=False)

    def record(self, iteration: int, gradient_norm: float) -> None:
        self.iterations = iteration
        self.trace.append((time.perf_counter() - self.started, gradient_norm))

    def finish(
        self, energy: float, gradient_norm: float, tolerance: float, move_tolerance: float
    ) -> SolveStats:
        self.energy, self.gradient_norm = energy, gradient_norm
        if gradient_norm <= tolerance and not np.isfinite(self.predicted_move):
            self.predicted_move = 0.0  # stopped before any step: nothing left to move
        self.converged = gradient_norm <= tolerance or self.predicted_move <= move_tolerance
        self.seconds = time.perf_counter() - self.started
        return self

    def predict(self, step: np.ndarray) -> float:
        """Note the largest vertex move of a full ``step`` (f, 3) and return it."""
        self.predicted_move = _largest_move(step)
        self.moves.append(self.predicted_move)
        return self.predicted_move


def _largest_move(step: np.ndarray) -> float:
    return float(np.sqrt(np.einsum("ij,ij->i", step, step).max(initial=0.0)))


# Up to this many numbers a dot product is BLAS's (a third of einsum's cost, on one thread at
# this length: the regions the springs solve are this small); longer ones are einsum's, which
# never spreads over the cores another solve is using, nor sums in an order that depends on
# the machine's cores.
BLAS_DOT_LENGTH = 8000


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    if a.size <= BLAS_DOT_LENGTH:
        return float(np.vdot(a, b))
    return float(np.einsum("ij,ij->", a, b))


def _line_search(
    energy: SpringEnergy, y: np.ndarray, e0: float, g: np.ndarray, p: np.ndarray
) -> tuple[np.ndarray | None, float, np.ndarray | None]:
    """Armijo backtracking along ``p``: full step first, then the minimiser of the parabola
    through the last trial (kept within [0.1, 0.5] of it).

    Trial points cost an energy only; the gradient is evaluated once, at the accepted point.
    Returns (y, energy, gradient) of that point, or ``(None, e0, None)`` when no step lowers
    the energy.
    """
    slope = _dot(g, p)
    if not slope < 0:
        return None, e0, None
    step = 1.0
    for _ in range(40):
        y_new = y + step * p
        e_new = energy.energy(y_new)
        if e_new <= e0 + 1e-4 * step * slope:
            e_new, g_new = energy.energy_gradient(y_new)
            return y_new, e_new, g_new
        curvature = e_new - e0 - slope * step
        best = -slope * step * step / (2.0 * curvature) if curvature > 0 else 0.5 * step
        step = float(np.clip(best, 0.1 * step, 0.5 * step))
    return None, e0, None


def newton_raphson(
    energy: SpringEnergy,
    y0: np.ndarray,
    gradient_tolerance: float,
    max_iterations: int = 50,
    max_seconds: float = np.inf,
    move_tolerance: float = 0.0,
) -> tuple[np.ndarray, SolveStats]:
    """Newton-Raphson with the projected (positive semidefinite) Hessian and a line search.

    The Hessian is assembled and factorised every iteration (SuperLU): the seed's method,
    slow beyond a few thousand vertices.

    Parameters
    ----------
    energy : SpringEnergy
    y0 : (f, 3) float array
        Starting free positions.
    gradient_tolerance : float
        Stop once ``|grad E| <= gradient_tolerance``.
    move_tolerance : float
        Stop once the Newton step moves no vertex further than this.
    """
    stats = SolveStats(method="newton-direct")
    y = np.array(y0, dtype=np.float64)
    e, g = energy.energy_gradient(y)
    gnorm = energy.gradient_norm(g)
    stats.record(0, gnorm)
    for it in range(max_iterations):
        if gnorm <= gradient_tolerance or time.perf_counter() - stats.started > max_seconds:
            break
        p = _newton_direction(energy, y, g)
        if stats.predict(p) <= move_tolerance:
            break
        y_new, e_new, g_new = _line_search(energy, y, e, g, p)
        if y_new is None:
            stats.stalled = True
            break
        y, e, g = y_new, e_new, g_new
        gnorm = energy.gradient_norm(g)
        stats.record(it + 1, gnorm)
    return y, stats.finish(e, gnorm, gradient_tolerance, move_tolerance)


def _newton_direction(energy: SpringEnergy, y: np.ndarray, g: np.ndarray) -> np.ndarray:
    h = energy.hessian(y)
    # A tiny shift keeps floating parts (rigid motions) and flat directions factorable.
    shift = 1e-9 * float(h.diagonal().mean())
    h = h + sp.identity(h.shape[0], format="csc") * shift
    factor = FactorizedSPD(h, block=3)
    return -factor.solve(g.ravel()).reshape(g.shape)


def lbfgs(
    energy: SpringEnergy,
    y0: np.ndarray,
    gradient_tolerance: float,
    preconditioner: Preconditioner,
    max_iterations: int = 500,
    max_seconds: float = np.inf,
    memory: int = 8,
    curvature: Sequence[tuple[np.ndarray, np.ndarray, float]] = (),
    move_tolerance: float = 0.0,
) -> tuple[np.ndarray, SolveStats]:
    """L-BFGS whose initial inverse Hessian is ``preconditioner`` (a prefactored Laplacian).

    Parameters
    ----------
    energy : SpringEnergy
    y0 : (f, 3) float array
    gradient_tolerance : float
    preconditioner : callable
        ``v -> M^-1 v`` on (f, 3) arrays, ``M`` symmetric positive definite.
    memory : int
        Number of past steps kept.
    curvature : sequence of (s, t, rho), optional
        Curvature pairs left by an earlier solve of a nearby energy (``stats.curvature``): the
        memory starts with them instead of empty.
    move_tolerance : float
        Stop once the full quasi-Newton step moves no vertex further than this.
    """
    stats = SolveStats(method="lbfgs")
    y = np.array(y0, dtype=np.float64)
    e, g = energy.energy_gradient(y)
    gnorm = energy.gradient_norm(g)
    stats.record(0, gnorm)
    s_list: deque[np.ndarray] = deque((c[0] for c in curvature), maxlen=memory)
    t_list: deque[np.ndarray] = deque((c[1] for c in curvature), maxlen=memory)
    rho: deque[float] = deque((c[2] for c in curvature), maxlen=memory)
    flat_steps = 0
    for it in range(max_iterations):
        if gnorm <= gradient_tolerance or time.perf_counter() - stats.started > max_seconds:
            break
        q = -g
        alphas = []
        for s_k, t_k, r_k in zip(reversed(s_list), reversed(t_list), reversed(rho), strict=True):
            a = r_k * _dot(s_k, q)
            alphas.append(a)
            q = q - a * t_k
        p = preconditioner(q)
        for (s_k, t_k, r_k), a in zip(
            zip(s_list, t_list, rho, strict=True), reversed(alphas), strict=True
        ):
            b = r_k * _dot(t_k, p)
            p = p + (a - b) * s_k
        if stats.predict(p) <= move_tolerance:
            break
        y_new, e_new, g_new = _line_search(energy, y, e, g, p)
        if y_new is not None and e - e_new <= 1e-15 * max(abs(e), 1e-300):
            flat_steps += 1  # energy no longer changes beyond round-off
            if flat_steps >= 5:
                stats.stalled = True
                break
        else:
            flat_steps = 0
        if y_new is None:
            if s_list:  # a stale memory can mislead: restart from the preconditioner alone
                s_list.clear()
                t_list.clear()
                rho.clear()
                continue
            stats.stalled = True
            break
        s_k, t_k = y_new - y, g_new - g
        st = _dot(s_k, t_k)
        if st > 1e-12 * np.sqrt(_dot(s_k, s_k) * _dot(t_k, t_k)):
            s_list.append(s_k)
            t_list.append(t_k)
            rho.append(1.0 / st)
        y, e, g = y_new, e_new, g_new
        gnorm = energy.gradient_norm(g)
        stats.record(it + 1, gnorm)
    stats.curvature = list(zip(s_list, t_list, rho, strict=True))
    return y, stats.finish(e, gnorm, gradient_tolerance, move_tolerance)
