"""Detections of several balls -> ball identities, kept from frame to frame.

The camera reports an unordered set of blob centres (a ball may be missing: occluded, merged
with a touching neighbour, dropped frame). Each ball's estimator predicts where the ball is at
the exposure time; the detections are matched to the predictions by the assignment that
minimizes the total squared distance (Hungarian algorithm, ``scipy.optimize.linear_sum_assignment``),
after gating: a detection farther than the gate from a prediction may not be given to it. The
gate grows with the time a ball has gone unseen (its prediction gets worse), so a ball missed for
a few frames is picked up again; a ball without an admissible detection gets NaN and its
estimator runs on its model alone.

Squared distances make the assignment prefer two moderate errors over one large one, which is
what keeps identities through a crossing, when both balls are near both predictions.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import linear_sum_assignment

Array = NDArray[np.float64]

_FORBIDDEN = 1e6  # cost of a gated-out pair, in squared gates (the solver needs finite costs)


@dataclass(frozen=True)
class Association:
    """Result of one frame: ``measured`` (B, 2) positions per ball (NaN rows when unmatched),
    ``matched`` (B,) bool, ``detection`` (B,) index into the frame's detections or -1."""

    measured: Array
    matched: NDArray[np.bool_]
    detection: NDArray[np.intp]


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
        self.misses = np.zeros(self.ball_count, dtype=int)

    def reset(self, t: float = -np.inf) -> None:
        """Forget the history: every ball counts as seen at ``t``."""
        self.last_seen[:] = t
        self.misses[:] = 0

    def gates(self, t: float) -> Array:
        """(B,) gate radius of each ball at time t."""
        unseen = np.where(np.isfinite(self.last_seen), t - self.last_seen, np.inf)
        return np.minimum(self.gate + self.gate_growth * np.maximum(unseen, 0.0), self.max_gate)

    def assign(self, detections: ArrayLike, predicted: ArrayLike, t: float) -> Association:
        """Match ``detections`` (N, 2) (NaN rows ignored) to ``predicted`` (B, 2) ball positions.

        ``t`` is the exposure time of the frame (s); it drives the gate growth of unseen balls.
        """
        det = np.asarray(detections, dtype=float).reshape(-1, 2)
        pred = np.asarray(predicted, dtype=float).reshape(self.ball_count, 2)
        valid = np.flatnonzero(np.all(np.isfinite(det), axis=1))
        measured = np.full((self.ball_count, 2), np.nan)
        matched = np.zeros(self.ball_count, dtype=bool)
        index = np.full(self.ball_count, -1, dtype=np.intp)
        usable = np.all(np.isfinite(pred), axis=1)
        if valid.size and usable.any():
            gates = self.gates(t)
            rel = pred[:, None, :] - det[None, valid, :]
            cost = np.einsum("bnk,bnk->bn", rel, rel) / gates[:, None] ** 2  # in squared gates
            allowed = (cost <= 1.0) & usable[:, None]
            cost = np.where(allowed, cost, _FORBIDDEN)
            rows, cols = linear_sum_assignment(cost)
            keep = allowed[rows, cols]
            rows, cols = rows[keep], cols[keep]
            measured[rows] = det[valid[cols]]
            matched[rows] = True
            index[rows] = valid[cols]
        self.last_seen[matched] = t
        self.misses[matched] = 0
        self.misses[~matched] += 1
        return Association(measured=measured, matched=matched, detection=index)
