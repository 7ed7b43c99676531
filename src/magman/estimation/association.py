"""Detections of several balls -> ball identities, kept from frame to frame.

The camera reports an unordered set of blob centres (a ball may be missing: occluded, merged
with a touching neighbour, dropped frame). Each ball's estimator predicts where the ball is at
the exposure time; the detections are matched to the predictions by the assignment that
minimizes the total squared distance, after gating: a detection farther than the gate from a
prediction may not be given to it. Among the admissible (gated) assignments the one with the
most matched balls wins, then the one with the smallest total cost (the same optimum as
``scipy.optimize.linear_sum_assignment`` with a huge cost on the gated-out pairs). The gate
grows with the time a ball has gone unseen (its prediction gets worse), so a ball missed for a
few frames is picked up again; a ball without an admissible detection gets NaN and its estimator
runs on its model alone.

Squared distances make the assignment prefer two moderate errors over one large one, which is
what keeps identities through a crossing, when both balls are near both predictions.

For the few balls of the platform (B, N <= :data:`EXHAUSTIVE_LIMIT`) the optimum is found by an
exhaustive depth-first search over the injective partial assignments in one numba kernel (34
leaves for three balls, three detections): a few microseconds, where building the cost matrix
with numpy and calling scipy's Hungarian solver costs about a hundred. Larger problems use
``linear_sum_assignment``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

Array = NDArray[np.float64]

_FORBIDDEN = 1e6  # cost of a gated-out pair in scipy's matrix, in squared gates (it needs finite costs)
EXHAUSTIVE_LIMIT = 6
"""Largest ball count and detection count solved by exhaustive search (6 balls: 13 327 leaves)."""


@dataclass(frozen=True)
class Association:
    """Result of one frame: ``measured`` (B, 2) positions per ball (NaN rows when unmatched),
    ``matched`` (B,) bool, ``detection`` (B,) index into the frame's detections or -1."""

    measured: Array
    matched: NDArray[np.bool_]
    detection: NDArray[np.intp]


@numba.njit(cache=True)
def _gated_costs(det, pred, last_seen, t, gate, gate_growth, max_gate, cost, allowed):
    """cost[b, n] = |pred_b - det_n|^2 / gate_b^2; allowed where <= 1 and both rows are finite."""
    for b in range(pred.shape[0]):
        unseen = t - last_seen[b] if np.isfinite(last_seen[b]) else np.inf
        g = min(gate + gate_growth * max(unseen, 0.0), max_gate)
        usable = np.isfinite(pred[b, 0]) and np.isfinite(pred[b, 1])
        for n in range(det.shape[0]):
            dx = pred[b, 0] - det[n, 0]
            dy = pred[b, 1] - det[n, 1]
            c = (dx * dx + dy * dy) / (g * g)
            ok = usable and np.isfinite(det[n, 0]) and np.isfinite(det[n, 1]) and c <= 1.0
            cost[b, n] = c if ok else _FORBIDDEN
            allowed[b, n] = ok


@numba.njit(cache=True)
def _exhaustive_assignment(cost, allowed, choice):
    """Best injective partial assignment ball -> detection (or -1): most matches, then least cost.

    Depth-first over balls; ``choice`` (B,) receives the answer. Iterative (numba-friendly): each
    ball's candidate runs -1 (unmatched), then the free admissible detections in order.
    """
    B, N = cost.shape
    current = np.full(B, -2, dtype=np.intp)  # -2: not tried yet at this depth
    used = np.zeros(N, dtype=np.bool_)
    best_count = -1
    best_cost = np.inf
    for b in range(B):
        choice[b] = -1
    b = 0
    while b >= 0:
        c = current[b]
        if c >= 0:
            used[c] = False
        c += 1
        while c >= 0 and c < N and (used[c] or not allowed[b, c]):
            c += 1
        if c >= N:
            current[b] = -2
            b -= 1
            continue
        current[b] = c
        if c >= 0:
            used[c] = True
        if b < B - 1:
            b += 1
            continue
        count = 0
        total = 0.0
        for i in range(B):
            if current[i] >= 0:
                count += 1
                total += cost[i, current[i]]
        if count > best_count or (count == best_count and total < best_cost):
            best_count = count
            best_cost = total
            for i in range(B):
                choice[i] = current[i]


@numba.njit(cache=True)
def _apply_choice(det, choice, last_seen, misses, t, measured, matched):
    """Write the chosen detections, update the last-seen times and miss counters."""
    for b in range(choice.shape[0]):
        j = choice[b]
        if j >= 0:
            measured[b, 0] = det[j, 0]
            measured[b, 1] = det[j, 1]
            matched[b] = True
            last_seen[b] = t
            misses[b] = 0
        else:
            measured[b, 0] = np.nan
            measured[b, 1] = np.nan
            matched[b] = False
            misses[b] += 1


class DetectionAssociator:
    """Gated minimum-cost assignment of detections to ball tracks.

    Parameters
    ----------
    ball_count
        Number of tracked balls B.
    gate
        Largest distance (m) between a prediction and the detection given to it, for a ball
        seen in the previous frame.
    gate_growth
        Gate growth (m/s) per second since the ball was last matched: the prediction's error
        grows with the unseen time (unknown accelerations).
    max_gate
        Upper bound of the grown gate (m).
    """

    def __init__(self, ball_count: int, *, gate: float = 0.02, gate_growth: float = 0.15, max_gate: float = 0.08):
        self.ball_count = int(ball_count)
        self.gate = float(gate)
        self.gate_growth = float(gate_growth)
        self.max_gate = float(max_gate)
        self.last_seen = np.full(self.ball_count, -np.inf)
        self.misses = np.zeros(self.ball_count, dtype=np.int64)
        # cost / admissibility buffers per detection count (a frame has 0..B detections, rarely more)
        self._buffers: dict[int, tuple[Array, NDArray[np.bool_]]] = {}

    def reset(self, t: float = -np.inf) -> None:
        """Forget the history: every ball counts as seen at ``t``."""
        self.last_seen[:] = t
        self.misses[:] = 0

    def gates(self, t: float) -> Array:
        """(B,) gate radius of each ball at time t."""
        unseen = np.where(np.isfinite(self.last_seen), t - self.last_seen, np.inf)
        return np.minimum(self.gate + self.gate_growth * np.maximum(unseen, 0.0), self.max_gate)

    def _costs(self, det: Array, pred: Array, t: float) -> tuple[Array, NDArray[np.bool_]]:
        n = det.shape[0]
        buffers = self._buffers.get(n)
        if buffers is None:
            buffers = (np.empty((self.ball_count, n)), np.empty((self.ball_count, n), dtype=np.bool_))
            self._buffers[n] = buffers
        cost, allowed = buffers
        _gated_costs(det, pred, self.last_seen, float(t), self.gate, self.gate_growth, self.max_gate, cost, allowed)
        return cost, allowed

    def assign(self, detections: ArrayLike, predicted: ArrayLike, t: float) -> Association:
        """Match ``detections`` (N, 2) (NaN rows ignored) to ``predicted`` (B, 2) ball positions.

        ``t`` is the exposure time of the frame (s); it drives the gate growth of unseen balls.
        """
        det = np.ascontiguousarray(detections, dtype=np.float64).reshape(-1, 2)
        pred = np.ascontiguousarray(predicted, dtype=np.float64).reshape(self.ball_count, 2)
        B = self.ball_count
        choice = np.full(B, -1, dtype=np.intp)
        if det.shape[0]:
            cost, allowed = self._costs(det, pred, t)
            if B <= EXHAUSTIVE_LIMIT and det.shape[0] <= EXHAUSTIVE_LIMIT:
                _exhaustive_assignment(cost, allowed, choice)
            else:
                rows, cols = linear_sum_assignment(cost)
                keep = allowed[rows, cols]
                choice[rows[keep]] = cols[keep]
        measured = np.empty((B, 2))
        matched = np.empty(B, dtype=np.bool_)
        _apply_choice(det, choice, self.last_seen, self.misses, float(t), measured, matched)
        return Association(measured=measured, matched=matched, detection=choice)
