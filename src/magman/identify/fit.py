"""Verification and multiple-shooting identification of the plant parameters on measured windows.

**Residuals.** For every frame assigned to a window: model exposure mean minus measured centre
(:mod:`.simulation`), divided by ``SIGMA`` (0.3 mm, only a scale: the standard deviations use the
residuals' own variance).

**Verification** (thesis §3.7, Fig. 3.4): each window's start state is estimated from its first
``estimate_frames`` frames only (a Gauss-Newton fit of x, y, vx, vy through the model with the
platform's parameters), the model is run over the whole window with the logged currents, and the
errors on the frames after those are reported.

**Identification.** Unknowns: the parameters theta and every window's start state (x, y, vx, vy;
the spin about the normal is taken as 0, it does not act on the flat where the identification
experiment keeps the ball). The windows are independent shooting segments without continuity
conditions, so a long log never has to be followed in one simulation (single shooting over a
minute of a rolling ball diverges from any start) and the windows are exchangeable for the
bootstrap. ``scipy.optimize.least_squares`` (trust region reflective, bounds) minimises the
residuals (each step by LSMR on the sparse Jacobian: the dense one's SVD would cost far more than the
simulations); its Jacobian is computed here by forward differences in one batched simulation: the
start-state columns of all windows are perturbed at once (a window's residuals depend only on its
own start state), each parameter by its own variant, the latency on the same trajectories.

**Uncertainty.** Eliminating each window's start state from the Gauss-Newton normal equations
gives the parameters' information as a sum over windows, ``H = sum_w S_w`` (a Schur complement
per window), and the gradient per window ``g_w``. Covariance ``s^2 H^-1`` with ``s^2`` = residual
sum of squares / degrees of freedom. The bootstrap resamples windows with replacement and takes
the Gauss-Newton step of the reweighted problem from the optimum, ``-(sum c_w S_w)^-1 sum c_w g_w``
(a one-step bootstrap: exact to first order, no refit), whose spread checks the Jacobian's standard
deviations against correlated residuals and model error.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix

from . import parameters as pm
from .simulation import Variant, camera_means, simulate_variants
from .windows import Windows, cut_windows, guess_states

#: Residual scale (m): the nominal camera noise.
SIGMA = 3e-4
VERBOSE = 0
#: Scales of the start states in the fit (m, m, m/s, m/s) and their finite-difference steps.
STATE_SCALE = np.array([1e-3, 1e-3, 1e-2, 1e-2])
STATE_STEP = np.array([1e-6, 1e-6, 1e-5, 1e-5])
#: Relative finite-difference step of the parameters (of their typical size).
PARAMETER_STEP = 1e-4
#: Relative cost change at which the fit stops. One standard deviation of a parameter changes the cost
#: (half the sum of squared scaled residuals) by 0.5; with costs of 10^2-10^4 (a few thousand frames) a
#: step changing it by 1e-5 of that moves every parameter by well under a tenth of its deviation. The
#: inexact (LSMR) steps keep finding such crumbs long after that, so a tighter tolerance only burns the
#: evaluation budget and then reports a converged fit as unconverged.
FTOL = 1e-5
#: Frames of each window that verification uses to estimate its start state.
ESTIMATE_FRAMES = 6


# --------------------------------------------------------------------------- start states only
def estimate_states(windows: Windows, platform, latency: float, guess: np.ndarray, *, frames: int | None = None,
                    iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Start states (W, 4) fitted through the model with the parameters of ``platform``; and the frame mask used.

    ``frames``: fit on each window's first ``frames`` frames only (None: all). Batched Gauss-Newton
    (Levenberg-damped) over the windows: one simulation per iteration carries every window's five
    variants (the state and its four shifts).
    """
    used = np.ones(len(windows.window), dtype=bool)
    ticks = None
    if frames is not None:
        rank = _rank_in_window(windows)
        used = rank < frames
        last = windows.arrival[used].max() - windows.latency_bounds[0] + windows.exposure
        ticks = min(windows.ticks, int(math.ceil(last / windows.tick)) + 1)
    index = np.nonzero(used)[0]
    w = windows.window[index]
    states = guess.copy()
    damping = np.full(windows.count, 1e-3)
    cost = None
    previous = states.copy()
    for _ in range(iterations):
        variants = [Variant(platform, states)]
        for k in range(4):
            shifted = states.copy()
            shifted[:, k] += STATE_STEP[k]
            variants.append(Variant(platform, shifted))
        trajectories = simulate_variants(windows, variants, ticks)
        means = camera_means(windows, trajectories, latency, index)  # (5, F, 2)
        r = (means[0] - windows.measured[index]) / SIGMA
        J = (means[1:] - means[0]) / SIGMA / STATE_STEP[:, None, None]  # (4, F, 2)
        now = _per_window(r[:, 0] ** 2 + r[:, 1] ** 2, w, windows.count)
        if cost is not None:
            worse = now > cost
            # a step that made a window worse is taken back and damped more
            states[worse] = previous[worse]
            damping[worse] *= 10
            damping[~worse] = np.maximum(damping[~worse] / 3, 1e-6)
            if np.any(worse):
                continue
        cost, previous = now, states.copy()
        JtJ = np.zeros((windows.count, 4, 4))
        Jtr = np.zeros((windows.count, 4))
        Jf = np.transpose(J, (1, 2, 0))  # (F, 2, 4)
        np.add.at(JtJ, w, np.einsum("fai,faj->fij", Jf, Jf))
        np.add.at(Jtr, w, np.einsum("fai,fa->fi", Jf, r))
        diagonal = np.einsum("wii->wi", JtJ)
        A = JtJ + damping[:, None, None] * np.eye(4) * (diagonal[:, :, None] + 1e-12)
        step = -np.linalg.solve(A, Jtr[..., None])[..., 0]
        states = states + step
    return states, used


def _rank_in_window(windows: Windows) -> np.ndarray:
    rank = np.zeros(len(windows.window), dtype=int)
    for w in range(windows.count):
        index = windows.frames_of(w)
        rank[index] = np.arange(len(index))
    return rank


def _per_window(values: np.ndarray, w: np.ndarray, count: int) -> np.ndarray:
    out = np.zeros(count)
    np.add.at(out, w, values)
    return out


# --------------------------------------------------------------------------- verification
@dataclass
class Verification:
    """Per-window and overall errors of the model started from estimated states."""

    windows: Windows
    states: np.ndarray
    means: np.ndarray
    """(F, 2) model exposure means of every frame."""
    estimated: np.ndarray
    """(F,) True for the frames the start state was estimated from."""
    trajectories: np.ndarray
    """(S, W, 4) the model's states at every plant step."""
    rms: np.ndarray
    """(W,) RMS distance over each window's frames after the estimation frames (m)."""
    max_error: np.ndarray
    final_error: np.ndarray
    platform: Any = None

    @property
    def overall_rms(self) -> float:
        errors = self.errors[~self.estimated]
        return float(np.sqrt(np.mean(errors**2))) if len(errors) else math.nan

    @property
    def errors(self) -> np.ndarray:
        """(F,) distance between model and measurement per frame (m)."""
        return np.linalg.norm(self.means - self.windows.measured, axis=1)

    def summary(self) -> dict[str, Any]:
        w = self.windows
        return {
            "windows": w.count, "window": w.duration, "estimate_frames": int(self.estimated.sum() // max(w.count, 1)),
            "rms": self.overall_rms, "rms_median_window": float(np.nanmedian(self.rms)),
            "max": float(np.nanmax(self.max_error)),
            "per_window": [{"start": float(w.start_time[i]), "rms": float(self.rms[i]),
                            "max": float(self.max_error[i]), "final": float(self.final_error[i])}
                           for i in range(w.count)],
        }


def verify(logs, *, window: float = 0.5, estimate_frames: int = ESTIMATE_FRAMES, platform=None) -> Verification:
    """Thesis §3.7 on ``logs``: the model from estimated start states against the measurement, window by window."""
    platform = platform or logs[0].platform
    windows = cut_windows(logs, window, min_frames=estimate_frames + 2, platform=platform)
    latency = platform.camera.latency
    states, used = estimate_states(windows, platform, latency, guess_states(windows, latency), frames=estimate_frames)
    trajectories = simulate_variants(windows, [Variant(platform, states)])[0]
    means = camera_means(windows, trajectories, latency)
    errors = np.linalg.norm(means - windows.measured, axis=1)
    rms = np.full(windows.count, np.nan)
    largest = np.full(windows.count, np.nan)
    final = np.full(windows.count, np.nan)
    for w in range(windows.count):
        index = windows.frames_of(w)
        later = index[~used[index]]
        if len(later):
            rms[w] = np.sqrt(np.mean(errors[later] ** 2))
            largest[w] = errors[later].max()
            final[w] = errors[later[-1]]
    return Verification(windows, states, means, used, trajectories, rms, largest, final, platform)


# --------------------------------------------------------------------------- identification
@dataclass
class Identification:
    """The result of :func:`identify`: values, standard deviations, diagnosis and what the report needs."""

    names: tuple[str, ...]
    initial: np.ndarray
    values: np.ndarray
    std: np.ndarray
    bootstrap_std: np.ndarray
    correlation: np.ndarray
    rms_before: float
    rms_after: float
    windows: Windows
    states: np.ndarray
    residuals_before: np.ndarray
    residuals_after: np.ndarray
    means_after: np.ndarray
    converged: bool
    message: str
    iterations: int
    seconds: float
    platform: Any
    fitted_platform: Any
    diagnosis: dict[str, dict[str, Any]] = field(default_factory=dict)
    excitation: dict[str, Any] = field(default_factory=dict)

    def value(self, name: str) -> float:
        return float(self.values[self.names.index(name)])

    def public_params(self) -> dict[str, dict[str, float]]:
        """Values and standard deviations by the names of the issue (tilt as tilt_deg / tilt_azimuth_deg)."""
        out: dict[str, dict[str, float]] = {}
        for i, name in enumerate(self.names):
            if name in ("tilt_x", "tilt_y"):
                continue
            out[name] = {"value": float(self.values[i]), "std": float(self.std[i]),
                         "bootstrap_std": float(self.bootstrap_std[i]), "initial": float(self.initial[i])}
        if "tilt_x" in self.names:
            out.update(_tilt_entries(self))
        return out


def _tilt_entries(result: Identification) -> dict[str, dict[str, float]]:
    ix, iy = result.names.index("tilt_x"), result.names.index("tilt_y")
    tx, ty = result.values[ix], result.values[iy]
    tilt, azimuth = pm.tilt_polar(tx, ty)
    tilt0, azimuth0 = pm.tilt_polar(result.initial[ix], result.initial[iy])
    # first-order propagation of the components' covariance to (tilt, azimuth)
    r2 = max(tx * tx + ty * ty, 1e-30)
    r = math.sqrt(r2)
    G = np.array([[tx / r, ty / r], [-ty / r2 * 180 / math.pi, tx / r2 * 180 / math.pi]])

    def propagate(std, correlation):
        cov = np.outer(std[[ix, iy]], std[[ix, iy]]) * correlation[np.ix_([ix, iy], [ix, iy])]
        return np.sqrt(np.maximum(np.diag(G @ cov @ G.T), 0.0))

    jac = propagate(result.std, result.correlation)
    boot = propagate(result.bootstrap_std, result.correlation)
    return {"tilt_deg": {"value": tilt, "std": float(jac[0]), "bootstrap_std": float(boot[0]), "initial": tilt0},
            "tilt_azimuth_deg": {"value": azimuth, "std": float(jac[1]), "bootstrap_std": float(boot[1]),
                                 "initial": azimuth0}}


class _Problem:
    """The stacked unknowns z = [theta / scale, states / STATE_SCALE] and the batched residuals and Jacobian."""

    def __init__(self, windows: Windows, platform, names: tuple[str, ...]):
        self.windows, self.platform, self.names = windows, platform, names
        self.scale = np.array([pm.PARAMETERS[n].scale for n in names])
        self.p = len(names)
        self.latency_index = names.index("latency") if "latency" in names else None
        self.plant_indices = [i for i, n in enumerate(names) if pm.PARAMETERS[n].in_plant]
        self._cache: tuple[bytes, np.ndarray, np.ndarray] | None = None
        self.evaluations = 0
        self.jacobians = 0
        self.progress = None

    def split(self, z):
        theta = z[: self.p] * self.scale
        states = z[self.p:].reshape(-1, 4) * STATE_SCALE
        return theta, states

    def join(self, theta, states):
        return np.concatenate([theta / self.scale, (states / STATE_SCALE).ravel()])

    def platform_of(self, theta):
        plant_names = [self.names[i] for i in self.plant_indices]
        return pm.apply(self.platform, plant_names, theta[self.plant_indices]) if plant_names else self.platform

    def latency_of(self, theta) -> float:
        return float(theta[self.latency_index]) if self.latency_index is not None else self.platform.camera.latency

    def residuals(self, z) -> np.ndarray:
        key = z.tobytes()
        if self._cache is not None and self._cache[0] == key:
            return self._cache[1]
        theta, states = self.split(z)
        trajectories = simulate_variants(self.windows, [Variant(self.platform_of(theta), states)])[0]
        r = self._residual(trajectories, self.latency_of(theta))
        self._cache = (key, r, trajectories)
        self.evaluations += 1
        return r

    def _residual(self, trajectories, latency) -> np.ndarray:
        return ((camera_means(self.windows, trajectories, latency) - self.windows.measured) / SIGMA).ravel()

    def jacobian(self, z) -> np.ndarray:
        theta, states = self.split(z)
        base_platform = self.platform_of(theta)
        latency = self.latency_of(theta)
        variants = [Variant(base_platform, states)]
        for k in range(4):
            shifted = states.copy()
            shifted[:, k] += STATE_STEP[k]
            variants.append(Variant(base_platform, shifted))
        steps = PARAMETER_STEP * self.scale
        for i in self.plant_indices:
            moved = theta.copy()
            moved[i] += steps[i]
            variants.append(Variant(self.platform_of(moved), states))
        trajectories = simulate_variants(self.windows, variants)
        r0 = self._residual(trajectories[0], latency)
        F = len(self.windows.window)
        A = np.zeros((2 * F, self.p))  # parameter columns
        B = np.zeros((2 * F, 4))  # each row's derivatives by its own window's start state
        for k in range(4):
            B[:, k] = (self._residual(trajectories[1 + k], latency) - r0) / (STATE_STEP[k] / STATE_SCALE[k])
        for n, i in enumerate(self.plant_indices):
            A[:, i] = (self._residual(trajectories[5 + n], latency) - r0) / PARAMETER_STEP
        if self.latency_index is not None:
            i = self.latency_index
            A[:, i] = (self._residual(trajectories[0], latency + steps[i]) - r0) / PARAMETER_STEP
        self._cache = (z.tobytes(), r0, trajectories[0])
        self.blocks = (A, B)
        self.evaluations += 1
        self.jacobians += 1
        if self.progress is not None:
            self.progress(f"step {self.jacobians}: RMS {1e3 * _rms_distance(r0):.3f} mm")
        return self.sparse(A, B)

    def sparse(self, A: np.ndarray, B: np.ndarray):
        """The Jacobian as a sparse matrix: dense parameter columns, a 4-column block per window."""
        rows = A.shape[0]
        rows_w = np.repeat(self.windows.window, 2)
        state_columns = self.p + 4 * rows_w[:, None] + np.arange(4)[None, :]
        row_index = np.concatenate([np.repeat(np.arange(rows), self.p), np.repeat(np.arange(rows), 4)])
        column_index = np.concatenate([np.tile(np.arange(self.p), rows), state_columns.ravel()])
        values = np.concatenate([A.ravel(), B.ravel()])
        return csr_matrix((values, (row_index, column_index)), shape=(rows, self.p + 4 * self.windows.count))

    def bounds(self):
        low = np.full(self.p + 4 * self.windows.count, -np.inf)
        high = np.full_like(low, np.inf)
        for i, name in enumerate(self.names):
            parameter = pm.PARAMETERS[name]
            low[i], high[i] = parameter.low / parameter.scale, parameter.high / parameter.scale
            if name == "latency":
                low[i], high[i] = (bound / parameter.scale for bound in self.windows.latency_bounds)
        return low, high


def window_information(problem: _Problem, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-window Schur complements S_w (W, p, p) and gradients g_w (W, p) of the parameters (scaled units),
    from the blocks of the last Jacobian."""
    A_all, B_all = problem.blocks
    p, W = problem.p, problem.windows.count
    rows_w = np.repeat(problem.windows.window, 2)
    S = np.zeros((W, p, p))
    g = np.zeros((W, p))
    for w in range(W):
        rows = rows_w == w
        A, B, rw = A_all[rows], B_all[rows], r[rows]
        BtB = B.T @ B + 1e-12 * np.eye(4)
        AtB = A.T @ B
        S[w] = A.T @ A - AtB @ np.linalg.solve(BtB, AtB.T)
        g[w] = A.T @ rw - AtB @ np.linalg.solve(BtB, B.T @ rw)
    return S, g


def bootstrap_std(S: np.ndarray, g: np.ndarray, *, samples: int = 400, seed: int = 0) -> np.ndarray:
    """Standard deviations (scaled units) of the one-step bootstrap over windows."""
    rng = np.random.default_rng(seed)
    W = S.shape[0]
    steps = []
    for _ in range(samples):
        counts = np.bincount(rng.integers(0, W, W), minlength=W).astype(float)
        H = np.einsum("w,wij->ij", counts, S)
        G = counts @ g
        try:
            steps.append(-np.linalg.solve(H, G))
        except np.linalg.LinAlgError:
            continue
    steps = np.array(steps)
    return steps.std(axis=0, ddof=1) if len(steps) > 2 else np.full(S.shape[1], np.nan)


def identify(logs, names=pm.DEFAULT_FIT, *, window: float = 0.5, platform=None, max_iterations: int = 30,
             bootstrap: int = 400, seed: int = 0, progress=None) -> Identification:
    """Fit ``names`` (``--fit`` names) to ``logs`` by multiple shooting over windows of ``window`` s."""
    from .diagnosis import diagnose, excitation_summary

    started = time.perf_counter()
    platform = platform or logs[0].platform
    names = pm.resolve_fit(names)
    windows = cut_windows(logs, window, platform=platform)
    problem = _Problem(windows, platform, names)
    problem.progress = progress
    theta0 = pm.current_values(platform, names)
    latency0 = platform.camera.latency
    guess = guess_states(windows, latency0)
    if progress:
        progress("start states with the configured parameters")
    states0, _ = estimate_states(windows, platform, latency0, guess)
    z0 = problem.join(theta0, states0)
    r_before = problem.residuals(z0)
    low, high = problem.bounds()
    z0 = np.minimum(np.maximum(z0, low), high)
    if progress:
        progress(f"fitting {len(names)} parameters and {windows.count} start states on {len(windows.window)} frames")
    solution = least_squares(problem.residuals, z0, jac=problem.jacobian, bounds=(low, high), method="trf",
                             tr_solver="lsmr", verbose=VERBOSE, x_scale="jac", max_nfev=max_iterations,
                             xtol=1e-7, ftol=FTOL, gtol=1e-8)
    z = solution.x
    theta, states = problem.split(z)
    r_after = problem.residuals(z)
    problem.progress = None
    problem.jacobian(z)
    S, g = window_information(problem, r_after)
    dof = max(len(r_after) - len(z), 1)
    s2 = float(r_after @ r_after) / dof
    H = S.sum(axis=0)
    try:
        cov = s2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov = np.full((problem.p, problem.p), np.nan)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0)) * np.abs(problem.scale)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = np.sqrt(np.diag(cov))
        correlation = cov / np.outer(d, d)
    # (the one-step bootstrap's steps are in the scaled units of z: their spread carries the residuals' size)
    boot = bootstrap_std(S, g, samples=bootstrap, seed=seed) * np.abs(problem.scale) if bootstrap \
        else np.full(problem.p, np.nan)
    converged = bool(solution.status > 0)
    message = solution.message if converged else f"did not converge: {solution.message}"
    at_bound = [names[i] for i in range(problem.p)
                if np.isclose(z[i], low[i], rtol=1e-6, atol=1e-9) or np.isclose(z[i], high[i], rtol=1e-6, atol=1e-9)]
    trajectories = problem._cache[2]
    means = camera_means(windows, trajectories, problem.latency_of(theta))
    fitted = problem.platform_of(theta)
    if "latency" in names:
        from magman import config

        fitted = config.replace(fitted, camera={"latency": float(theta[problem.latency_index])})
    result = Identification(
        names=names, initial=theta0, values=theta, std=std, bootstrap_std=boot, correlation=correlation,
        rms_before=_rms_distance(r_before), rms_after=_rms_distance(r_after), windows=windows, states=states,
        residuals_before=r_before.reshape(-1, 2) * SIGMA, residuals_after=r_after.reshape(-1, 2) * SIGMA,
        means_after=means, converged=converged, message=message, iterations=int(solution.nfev),
        seconds=time.perf_counter() - started, platform=platform, fitted_platform=fitted,
    )
    result.excitation = excitation_summary(windows, states, platform)
    result.diagnosis = diagnose(result, at_bound)
    return result


def _rms_distance(r: np.ndarray) -> float:
    """RMS of the model-measurement distance (m) from the stacked scaled residuals."""
    d2 = (r.reshape(-1, 2) ** 2).sum(axis=1) * SIGMA**2
    return float(np.sqrt(np.mean(d2)))
