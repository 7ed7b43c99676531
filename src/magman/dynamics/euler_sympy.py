"""The thesis's own model (chapter 3): ZXZ Euler angles and the Lagrange-d'Alembert equations.

Derived symbolically with ``sympy.physics.mechanics`` (nothing typed in by hand): the ball is a
rigid body B oriented from the world frame N by body-fixed Z-X-Z rotations (phi, theta, psi), its
centre P at (x, y, f(x, y)) on the centre surface, f an *undefined* function so one derivation
serves every surface (its value and first and second derivatives are inputs of the numeric code).
The Lagrangian is T - m g f, the applied force F acts at P, and the rolling constraint
(thesis eq. 3.13) h = v_P + omega x r_c = 0, r_c = r_b (f_x, f_y, -1) / |(f_x, f_y, -1)| the
vector to the contact point, gives the two nonholonomic constraints (its x, y components).
``LagrangesMethod`` forms  M(q, qd) [qd, qdd, lambda] = forcing(q, qd); sympy's common
subexpression elimination turns M and forcing into Python source that numba compiles. The
source is written once to a cache folder (``generated/`` in ``$MAGMAN_CACHE`` or
``~/.cache/magman``), keyed by a hash of this derivation, the wrappers around it and the sympy
version, so later runs skip the ~10 s derivation. Since that file is code that gets imported, the
folder is made owner-only (0o700), the file and a ``.sha256`` of its content owner-only (0o600);
before import the folder and file must belong to the user and be writable by nobody else, and the
content must match its hash (else it is derived and written again). The bytes checked are the
bytes executed (no second read).

State: (x, y, phi, theta, psi, xd, yd, phid, thetad, psid). The rotational block of M is
J [[1, 0, cos(theta)], [0, 1, 0], [cos(theta), 0, 1]] (phi, theta, psi order), whose determinant
J^3 sin(theta)^2 vanishes at theta = 0 (k pi): there phi and psi are not defined (thesis §3.8),
the Euler rates needed for a finite omega grow like 1/sin(theta), and the integration degrades
or fails. :func:`euler_breakdown` measures this against the exact model.

The model is the thesis's ideal one: gravity through the potential plus the coil force
(planar law at height d); the realistic plant's effects are not part of it.
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import math
import os
import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

from magman.errors import MagmanError

from . import exact as ex
from .episode import Episode, diagnostics_series
from .exact import branch_of, surface_kernel
from .results import SimulationResult

THESIS_ORIENTATION = (math.pi / 4, math.pi / 4, math.pi / 4)
DERIVATION_VERSION = "zxz-lagrange-dalembert-1"


def derive():
    """Symbolic derivation; returns (M, forcing, omega_N, symbols) with plain symbols in place of functions."""
    import sympy as sp
    from sympy.physics import mechanics as me

    x, y, phi, theta, psi = me.dynamicsymbols("x y phi theta psi")
    q = [x, y, phi, theta, psi]
    m, J, rb, g = sp.symbols("m J r_b g", positive=True)
    Fx, Fy, Fz = sp.symbols("F_x F_y F_z")
    f = sp.Function("f")(x, y)
    N = me.ReferenceFrame("N")
    B = N.orientnew("B", "Body", (phi, theta, psi), "ZXZ")
    origin = me.Point("O")
    origin.set_vel(N, 0)
    P = origin.locatenew("P", x * N.x + y * N.y + f * N.z)
    omega = B.ang_vel_in(N)
    ball = me.RigidBody("ball", P, B, m, (me.inertia(B, J, J, J), P))
    ball.potential_energy = m * g * f
    L = me.Lagrangian(N, ball)
    fx, fy = f.diff(x), f.diff(y)
    contact = rb * (fx * N.x + fy * N.y - N.z) / sp.sqrt(1 + fx**2 + fy**2)
    h = P.vel(N) + omega.cross(contact)
    lm = me.LagrangesMethod(L, q, forcelist=[(P, Fx * N.x + Fy * N.y + Fz * N.z)], frame=N,
                            nonhol_coneqs=[h.dot(N.x), h.dot(N.y)])
    lm.form_lagranges_equations()
    M = lm.mass_matrix_full
    forcing = lm.forcing_full
    omega_n = sp.Matrix([omega.dot(N.x), omega.dot(N.y), omega.dot(N.z)])

    # plain symbols for the surface values and the state
    z_s, fx_s, fy_s, fxx_s, fxy_s, fyy_s = sp.symbols("f f_x f_y f_xx f_xy f_yy")
    surface = {
        f.diff(x, 2): fxx_s, f.diff(y, 2): fyy_s, f.diff(x, y): fxy_s, f.diff(y, x): fxy_s,
        f.diff(x): fx_s, f.diff(y): fy_s,
    }
    q_s = sp.symbols("q0:5")
    u_s = sp.symbols("u0:5")
    speeds = {qi.diff(me.dynamicsymbols._t): ui for qi, ui in zip(q, u_s)}
    coords = dict(zip(q, q_s))

    def plain(expr):
        expr = expr.xreplace(surface).xreplace({f: z_s})
        return expr.xreplace(speeds).xreplace(coords)

    M, forcing, omega_n = plain(M), plain(forcing), plain(omega_n)
    inputs = list(q_s) + list(u_s) + [z_s, fx_s, fy_s, fxx_s, fxy_s, fyy_s, m, J, rb, g, Fx, Fy, Fz]
    return M, forcing, omega_n, inputs


def _generate_source() -> str:
    import sympy as sp
    from sympy.printing.pycode import pycode

    M, forcing, omega_n, inputs = derive()
    entries = list(M) + list(forcing) + list(omega_n)
    replacements, reduced = sp.cse(entries, symbols=sp.numbered_symbols("c"))
    size = M.shape[0]
    lines = [
        '"""Generated by magman.dynamics.euler_sympy from the sympy derivation: do not edit."""',
        "import math",
        "import numba",
        "",
        "",
        "@numba.njit(cache=True)",
        f"def euler_terms({', '.join(str(s) for s in inputs)}, M, F, W):",
    ]
    for symbol, expr in replacements:
        lines.append(f"    {symbol} = {pycode(expr, fully_qualified_modules=True)}")
    for index, expr in enumerate(reduced[: size * size]):
        if expr != 0:
            lines.append(f"    M[{index // size}, {index % size}] = {pycode(expr)}")
    for index, expr in enumerate(reduced[size * size : size * size + size]):
        lines.append(f"    F[{index}] = {pycode(expr)}")
    for index, expr in enumerate(reduced[size * size + size :]):
        lines.append(f"    W[{index}] = {pycode(expr)}")
    lines.append("")
    lines.append(f"MATRIX_SIZE = {size}")
    return "\n".join(lines) + "\n" + _WRAPPERS


def _cache_dir() -> Path:
    root = os.environ.get("MAGMAN_CACHE")
    return Path(root) if root else Path.home() / ".cache" / "magman"


@lru_cache(maxsize=1)
def generated_module():
    """Import the generated numeric code (derive and write it first if it is not cached)."""
    import sympy as sp

    recipe = inspect.getsource(derive) + inspect.getsource(_generate_source) + _WRAPPERS
    key = hashlib.sha256((DERIVATION_VERSION + sp.__version__ + recipe).encode()).hexdigest()[:16]
    folder = _cache_dir() / "generated"  # a folder of its own: the cache root may have looser permissions
    path = folder / f"euler_zxz_{key}.py"
    source = read_verified(path)
    if source is None:
        source = _generate_source().encode("utf-8")
        write_private(path, source)
    spec = importlib.util.spec_from_file_location(f"magman_euler_zxz_{key}", path)
    module = importlib.util.module_from_spec(spec)
    # numba's on-disk cache finds the module again by name when it loads compiled code
    sys.modules[spec.name] = module
    exec(compile(source, str(path), "exec"), module.__dict__)
    return module


def _private_folder(folder: Path) -> None:
    """Make ``folder`` (0o700 when created) and check it belongs to us and nobody else may write to it."""
    from magman.errors import MagmanError

    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    info = folder.stat()
    if info.st_uid != os.getuid() or info.st_mode & 0o022:
        raise MagmanError(f"{folder}: the cache of generated code must belong to you and be writable by nobody "
                          f"else (mode {info.st_mode & 0o777:o}); chmod go-w it or set MAGMAN_CACHE")


def write_private(path: Path, content: bytes) -> None:
    """Write generated code owner-only (0o600), with its SHA-256 next to it, each atomically."""
    _private_folder(path.parent)
    digest = hashlib.sha256(content).hexdigest().encode("ascii")
    for target, data in ((path.with_suffix(".sha256"), digest), (path, content)):
        temporary = target.with_name(f".{target.name}.tmp{os.getpid()}")
        descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        with os.fdopen(descriptor, "wb") as handle:
            handle.write(data)
        os.replace(temporary, target)


def read_verified(path: Path) -> bytes | None:
    """The content of generated code if it is ours, private, and matches its SHA-256; None otherwise."""
    _private_folder(path.parent)
    try:
        descriptor = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return None
    with os.fdopen(descriptor, "rb") as handle:
        info = os.fstat(handle.fileno())
        if info.st_uid != os.getuid() or info.st_mode & 0o077:
            return None  # not written by write_private: derive it again
        content = handle.read()
    try:
        expected = path.with_suffix(".sha256").read_bytes().strip()
    except OSError:
        return None
    return content if hashlib.sha256(content).hexdigest().encode("ascii") == expected else None


_WRAPPERS = '''

import numpy as np
from magman.dynamics import exact as ex
from magman.dynamics.exact import surface_kernel


@numba.njit(cache=True)
def derivative(y, ball, kind, par, table, bumps, env, coils, weights, branch, out):
    """d/dt (q, qd) of the Euler-angle model: solve M [qd, qdd, lambda] = forcing."""
    m = ball[0, ex.BALL_MASS]
    rb = ball[0, ex.BALL_RADIUS]
    J = ball[0, ex.BALL_K] * m * rb * rb
    p = int(ball[0, ex.BALL_PROFILE])
    z, fx, fy, fxx, fxy, fyy = surface_kernel(kind, par, table, p, bumps, y[0], y[1], branch)
    Fx = m * env[ex.ENV_GX]
    Fy = m * env[ex.ENV_GY]
    if env[ex.ENV_COIL_MODE] > 0.0:
        d = env[ex.ENV_COIL_HEIGHT]
        for j in range(coils.shape[0]):
            rx = y[0] - coils[j, 0]
            ry = y[1] - coils[j, 1]
            qq = rx * rx + ry * ry + d * d
            gain = ball[0, ex.BALL_COIL_SCALE] * weights[j] / (qq * qq * qq)
            Fx += gain * rx
            Fy += gain * ry
    M = np.zeros((MATRIX_SIZE, MATRIX_SIZE))
    F = np.zeros(MATRIX_SIZE)
    W = np.zeros(3)
    euler_terms(y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8], y[9], z, fx, fy, fxx, fxy, fyy, m, J, rb,
                -env[ex.ENV_GZ], Fx, Fy, 0.0, M, F, W)
    solution = np.linalg.solve(M, F)
    for i in range(10):
        out[i] = solution[i]


@numba.njit(cache=True)
def omega(y, ball, kind, par, table, bumps, branch):
    """Angular velocity (world frame) and the full mass matrix at state y."""
    m = ball[0, ex.BALL_MASS]
    rb = ball[0, ex.BALL_RADIUS]
    p = int(ball[0, ex.BALL_PROFILE])
    z, fx, fy, fxx, fxy, fyy = surface_kernel(kind, par, table, p, bumps, y[0], y[1], branch)
    M = np.zeros((MATRIX_SIZE, MATRIX_SIZE))
    F = np.zeros(MATRIX_SIZE)
    W = np.zeros(3)
    euler_terms(y[0], y[1], y[2], y[3], y[4], y[5], y[6], y[7], y[8], y[9], z, fx, fy, fxx, fxy, fyy, m, 1.0, rb, 9.81,
                0.0, 0.0, 0.0, M, F, W)
    return W, M
'''


def kernels():
    """The compiled (derivative, omega) functions of the generated module."""
    module = generated_module()
    return module.derivative, module.omega


@dataclass
class EulerState:
    """Converts between the five-state (x, y, vx, vy, s) and the Euler-angle state."""

    system: object

    def args(self):
        s = self.system
        return s.ball[:1], s.profiles.kind, s.profiles.par, s.profiles.table, s.effects.bumps

    def branch(self, y):
        ball, kind, par = self.system.ball, self.system.profiles.kind, self.system.profiles.par
        return branch_of(y[0], y[1], y[5], y[6], kind, par, int(ball[0, ex.BALL_PROFILE]))

    def from_five(self, state, orientation):
        """Euler rates giving omega = (1/r_b) n x v + s n at the given angles (singular where sin(theta) = 0)."""
        _, omega_fn = kernels()
        x, y_, vx, vy, s = state
        ball, kind, par, table, bumps = self.args()
        y = np.array([x, y_, *orientation, vx, vy, 0.0, 0.0, 0.0])
        branch = self.branch(y)
        _, fx, fy, *_ = surface_kernel(kind, par, table, int(ball[0, ex.BALL_PROFILE]), bumps, x, y_, branch)
        n = np.array([-fx, -fy, 1.0]) / math.sqrt(1 + fx * fx + fy * fy)
        v = np.array([vx, vy, fx * vx + fy * vy])
        target = np.cross(n, v) / ball[0, ex.BALL_RADIUS] + s * n
        # omega is linear in the Euler rates: columns by unit rates
        columns = []
        for i in range(3):
            trial = y.copy()
            trial[7 + i] = 1.0
            trial[5:7] = 0.0
            columns.append(omega_fn(trial, ball, kind, par, table, bumps, branch)[0])
        rates = np.linalg.solve(np.column_stack(columns), target)
        y[7:] = rates
        return y

    def to_five(self, y):
        _, omega_fn = kernels()
        ball, kind, par, table, bumps = self.args()
        branch = self.branch(y)
        _, fx, fy, *_ = surface_kernel(kind, par, table, int(ball[0, ex.BALL_PROFILE]), bumps, y[0], y[1], branch)
        n = np.array([-fx, -fy, 1.0]) / math.sqrt(1 + fx * fx + fy * fy)
        omega = omega_fn(np.ascontiguousarray(y), ball, kind, par, table, bumps, branch)[0]
        return np.array([y[0], y[1], y[5], y[6], float(omega @ n)])


def integrate_euler(system, state0, times, weights, orientation=THESIS_ORIENTATION, engine="accurate", rtol=1e-10,
                    atol=1e-12, max_step=np.inf):
    """Integrate the Euler-angle model; returns (states5 (N, 5), euler (N, 10), info dict)."""
    derivative, _ = kernels()
    conv = EulerState(system)
    ball, kind, par, table, bumps = conv.args()
    env = system.env(0.0, weights)
    coils = system.coils
    y = conv.from_five(np.asarray(state0, dtype=float), orientation)
    out = np.empty(10)
    evaluations = [0]

    def rhs(_t, yy, branch):
        evaluations[0] += 1
        derivative(np.ascontiguousarray(yy), ball, kind, par, table, bumps, env, coils, weights, branch, out)
        return out.copy()

    times = np.asarray(times, dtype=float)
    history = np.empty((len(times), 10))
    history[0] = y
    success = True
    message = "ok"
    if engine == "fast":
        dt = times[1] - times[0]
        for n in range(1, len(times)):
            b = conv.branch(y)
            try:
                k1 = rhs(0, y, b)
                k2 = rhs(0, y + 0.5 * dt * k1, b)
                k3 = rhs(0, y + 0.5 * dt * k2, b)
                k4 = rhs(0, y + dt * k3, b)
                y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            except np.linalg.LinAlgError:
                y = np.full(10, np.nan)
            if not np.all(np.isfinite(y)):
                history[n:] = history[n - 1]
                success, message = False, f"non-finite state at t = {times[n]:.4g} s"
                break
            history[n] = y
    else:
        t = times[0]
        filled = 1
        join = par[int(ball[0, ex.BALL_PROFILE]), ex.PROF_R]
        while t < times[-1] - 1e-14 and success:
            b = conv.branch(y)

            def crossing(_t, yy, _branch):
                return math.hypot(yy[0], yy[1]) - join

            crossing.terminal = True
            crossing.direction = -1 if b == 1 else 1
            events = [crossing] if kind[int(ball[0, ex.BALL_PROFILE])] != ex.KIND_FLAT else None
            try:
                sol = solve_ivp(rhs, (t, times[-1]), y, method="DOP853", rtol=rtol, atol=atol, dense_output=True,
                                events=events, args=(b,), max_step=max_step)
            except np.linalg.LinAlgError:
                success, message = False, f"singular mass matrix after t = {t:.4g} s"
                break
            if sol.status < 0:
                success, message = False, sol.message
            t_stop = float(sol.t[-1])
            index = np.nonzero((times > t + 1e-15) & (times <= t_stop + 1e-15))[0]
            index = index[index >= filled]
            if len(index):
                history[index] = sol.sol(times[index]).T
                filled = index[-1] + 1
            y = sol.y[:, -1].copy()
            t = t_stop
        if filled < len(times):
            history[filled:] = y
    states = np.array([conv.to_five(h) for h in history])
    info = {"evaluations": evaluations[0], "success": success, "message": message,
            "min_abs_sin_theta": float(np.min(np.abs(np.sin(history[:, 3]))))}
    return states, history, info


def simulate_euler(system, states0, n_steps, dt, weights_at, varying, *, engine="accurate", orientation=None):
    """``simulate(model="euler")``: one ball, fixed weights, the ideal plant."""
    if system.effects.name != "ideal":
        raise MagmanError("model = 'euler': the thesis's Euler-angle model is the ideal plant only (use plant='ideal')")
    if states0.shape[0] != 1:
        raise MagmanError(f"model = 'euler' simulates one ball, got {states0.shape[0]}")
    if varying:
        raise MagmanError("model = 'euler' takes fixed coil weights (an array), not a callable")
    weights = np.asarray(weights_at(0.0, states0), dtype=float)
    times = np.arange(n_steps + 1) * dt
    orientation = THESIS_ORIENTATION if orientation is None else tuple(float(a) for a in orientation)
    states, history, info = integrate_euler(system, states0[0], times, weights, orientation, engine=engine)
    # energy, load and slip of the five-state equivalent, by the exact model's diagnostics
    p = system.profiles
    env = system.env(0.0, weights)
    model = Episode(system.ball[:1], p.kind, p.par, p.table, system.effects.bumps, env, system.coils,
                    weights.reshape(1, -1), 0)
    samples = len(times)
    energy, load, slip = diagnostics_series(np.ascontiguousarray(states[:, None, :]), model, np.tile(env, (samples, 1)),
                                            np.tile(weights, (samples, 1)), np.ones((samples, 1), dtype=bool))
    return SimulationResult(times, states[:, None, :], energy, load, slip, np.zeros(1, dtype=bool), np.full(1, np.nan),
                            [], 0, float("inf"), "euler", system.effects.name, engine, system,
                            euler_angles=history[:, 2:5], euler_info=info)
