"""The exact rolling model of a homogeneous ball on the centre surface (physics.md §6), as numba kernels.

State of one ball: ``(x, y, vx, vy, s)``, the horizontal centre position, its horizontal velocity
and the spin ``s = omega . n`` about the surface normal. The centre lies on ``z = f(x, y)``, so
(x, y) is a global chart and no orientation coordinates are needed. With ``n`` the unit normal
(contact -> centre), ``ndot = (dn/dr) v``, ``J = k m r_b^2`` and ``F`` the applied force through the
centre (gravity, coils, drag) with tangential part ``F_t``:

    vdot = -(v . ndot) n + (k / (1 + k)) r_b s (n x ndot) + F_t / ((1 + k) m)
    sdot = (1 / r_b) (n x v) . ndot

The x, y components of ``vdot`` are the chart accelerations (the z component is implied by the
surface). The *simplified* model (thesis §3.9) drops the spin: s = 0 and the point of inertance
(1 + k) m moves on the same surface.

Surface evaluation is analytic for the flat disc and the circular-arc rim, and a dense table for
any other rim (see :func:`surface_kernel`). The profiles are only C1 at the join rho = R, where the
curvature jumps; every kernel therefore takes a *branch* (0: the inner flat formula, 1: the outer
rim formula) and evaluates that formula's smooth extension, so an integration step never straddles
the jump (the integrators split steps at the join, :mod:`magman.dynamics.episode`).

Packed parameters (all float64 so one numba signature serves every configuration):

``ball`` (6,): mass, radius, inertia factor k, coil scale c*force_scale, profile index, spare.
``prof_kind`` (P,): 0 flat, 1 arc rim, 2 tabulated rim.
``prof_par`` (P, 6): R (join radius), arc radius, rho_max, z0, boundary (0 edge, 1 wall), table step.
``prof_table`` (P, T, 3): z, z', z'' at rho = R + i * step (tabulated rims only).
``env`` (ENV_SIZE,): see the ``ENV_*`` indices.
``bumps`` (J, 4): amplitude, kx, ky, phase of the unevenness sum  h = sum a sin(kx x + ky y + phase).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

STATE_SIZE = 5

# indices into the packed per-ball parameter row
BALL_MASS, BALL_RADIUS, BALL_K, BALL_COIL_SCALE, BALL_PROFILE = 0, 1, 2, 3, 4
BALL_SIZE = 6

# indices into the packed environment vector
ENV_GX, ENV_GY, ENV_GZ = 0, 1, 2  # gravity vector (m/s^2)
ENV_DRAG = 3  # viscous drag b (kg/s), eddy damping included
ENV_ROLLING = 4  # rolling-resistance coefficient (force / normal load)
ENV_PULL = 5  # extra rolling resistance per newton of downward coil pull
ENV_COIL_MODE = 6  # 0 off, 1 planar law at height d (horizontal only), 2 3-D law at the true height
ENV_COIL_HEIGHT = 7  # d (m)
ENV_RESTITUTION_WALL = 8
ENV_RESTITUTION_BALL = 9
ENV_ATTRACTION = 10  # peak mutual attraction at contact (N)
ENV_ATTRACTION_RANGE = 11  # decay length of the attraction (m)
ENV_MODEL = 12  # 0 exact, 1 simplified (s = 0)
ENV_MU_S = 13  # static friction coefficient for the slip check
ENV_ROLLING_SPEED = 14  # speed below which the rolling resistance fades linearly (m/s)
ENV_SLIDING = 15  # 1: the ball slides when friction runs out (sliding.py), 0: it always rolls
ENV_MU_K = 16  # kinetic friction coefficient while sliding
ENV_SIZE = 17

KIND_FLAT, KIND_ARC, KIND_TABLE = 0, 1, 2
PROF_R, PROF_ARC, PROF_RHO_MAX, PROF_Z0, PROF_BOUNDARY, PROF_STEP = 0, 1, 2, 3, 4, 5
BOUNDARY_EDGE, BOUNDARY_WALL = 0, 1

# diagnostics written by the right-hand side
DIAG_NORMAL_LOAD = 0  # N . n (N), > 0 while in contact
DIAG_TANGENTIAL = 1  # |N_t| (N), the friction force the rolling constraint demands
DIAG_PULL = 2  # downward coil pull along -n (N)
DIAG_SIZE = 4

jit = nb.njit(cache=True, fastmath=False, error_model="numpy")
# the per-ball helpers are inlined into their callers (numba IR inlining): no call boundaries in the hot loop
inline_jit = nb.njit(cache=True, error_model="numpy", inline="always")


@inline_jit
def arc_meridian(u, r, z0):
    """z, z', z'' of the circular-arc rim (radius r) at u = rho - R past the join."""
    inverse = 1.0 / math.sqrt(max(r * r - u * u, 1e-300))
    return z0 + r - 1.0 / inverse, u * inverse, r * r * inverse * inverse * inverse


@inline_jit
def _meridian(kind, par, table, p, rho, branch, general):
    """z, z', z'' of meridian ``p`` at ``rho`` on the given branch (smooth extensions across the join).

    ``general`` False (a compile-time constant of the lean kernels) promises no tabulated profile.
    """
    z0 = par[p, PROF_Z0]
    if branch == 0 or kind[p] == KIND_FLAT:
        return z0, 0.0, 0.0
    u = rho - par[p, PROF_R]
    if kind[p] == KIND_ARC or not general:
        return arc_meridian(u, par[p, PROF_ARC], z0)
    # Tabulated rim: cubic Hermite of z' (nodes z', z'') so z'' is its exact derivative; z by the cubic
    # Hermite of (z, z'). Below the join and beyond the table the rim continues by its Taylor quadratic.
    step = par[p, PROF_STEP]
    last = table.shape[1] - 1
    if u <= 0.0:
        zpp = table[p, 0, 2]
        return table[p, 0, 0] + 0.5 * zpp * u * u, zpp * u, zpp
    position = u / step
    i = int(position)
    if i >= last:
        du = u - last * step
        zpp = table[p, last, 2]
        return table[p, last, 0] + table[p, last, 1] * du + 0.5 * zpp * du * du, table[p, last, 1] + zpp * du, zpp
    t = position - i
    h = step
    z_a, d_a, c_a = table[p, i, 0], table[p, i, 1], table[p, i, 2]
    z_b, d_b, c_b = table[p, i + 1, 0], table[p, i + 1, 1], table[p, i + 1, 2]
    t2 = t * t
    t3 = t2 * t
    h00 = 2 * t3 - 3 * t2 + 1
    h10 = t3 - 2 * t2 + t
    h01 = -2 * t3 + 3 * t2
    h11 = t3 - t2
    z = h00 * z_a + h10 * h * d_a + h01 * z_b + h11 * h * d_b
    zp = h00 * d_a + h10 * h * c_a + h01 * d_b + h11 * h * c_b
    g00 = (6 * t2 - 6 * t) / h
    g10 = 3 * t2 - 4 * t + 1
    g01 = (-6 * t2 + 6 * t) / h
    g11 = 3 * t2 - 2 * t
    zpp = g00 * d_a + g10 * c_a + g01 * d_b + g11 * c_b
    return z, zp, zpp


@inline_jit
def surface_kernel(kind, par, table, p, bumps, x, y, branch):
    """Height, gradient and Hessian of the centre surface z = f(x, y) (profile plus unevenness).

    Returns (z, fx, fy, fxx, fxy, fyy). The Hessian of a surface of revolution is
    z'' e e^T + (z'/rho)(I - e e^T) with e = (x, y)/rho; on the axis it is z''(0) I.
    """
    return surface_point(kind, par, table, p, bumps, x, y, branch, True)


@inline_jit
def revolution_surface(x, y, rho, z, zp, zpp):
    """(z, fx, fy, fxx, fxy, fyy) of a surface of revolution from its meridian values at rho = |(x, y)|."""
    if zp == 0.0 and zpp == 0.0:
        fx = 0.0
        fy = 0.0
        fxx = 0.0
        fxy = 0.0
        fyy = 0.0
    elif rho > 1e-12:
        inverse = 1.0 / rho
        ex = x * inverse
        ey = y * inverse
        ratio = zp * inverse
        fx = zp * ex
        fy = zp * ey
        fxx = zpp * ex * ex + ratio * (1.0 - ex * ex)
        fxy = (zpp - ratio) * ex * ey
        fyy = zpp * ey * ey + ratio * (1.0 - ey * ey)
    else:
        fx = 0.0
        fy = 0.0
        fxx = zpp
        fxy = 0.0
        fyy = zpp
    return z, fx, fy, fxx, fxy, fyy


@inline_jit
def surface_point(kind, par, table, p, bumps, x, y, branch, general):
    """:func:`surface_kernel`; ``general`` False (compile-time constant) promises analytic profiles, no unevenness."""
    rho = math.sqrt(x * x + y * y)
    z, zp, zpp = _meridian(kind, par, table, p, rho, branch, general)
    z, fx, fy, fxx, fxy, fyy = revolution_surface(x, y, rho, z, zp, zpp)
    for j in range(bumps.shape[0] if general else 0):
        a = bumps[j, 0]
        kx = bumps[j, 1]
        ky = bumps[j, 2]
        phase = kx * x + ky * y + bumps[j, 3]
        sn = math.sin(phase)
        cs = math.cos(phase)
        z += a * sn
        fx += a * kx * cs
        fy += a * ky * cs
        fxx -= a * kx * kx * sn
        fxy -= a * kx * ky * sn
        fyy -= a * ky * ky * sn
    return z, fx, fy, fxx, fxy, fyy


@inline_jit
def environment_scalars(env):
    """The environment entries the right-hand side reads, as a tuple of scalars (hoisted out of step loops).

    (gx, gy, gz, drag, rolling, pull friction, rolling fade speed, coil mode, coil height d, simplified).
    """
    return (env[ENV_GX], env[ENV_GY], env[ENV_GZ], env[ENV_DRAG], env[ENV_ROLLING], env[ENV_PULL],
            env[ENV_ROLLING_SPEED], env[ENV_COIL_MODE], env[ENV_COIL_HEIGHT], 1.0 if env[ENV_MODEL] > 0.5 else 0.0)


@inline_jit
def coil_force(coils, weights, w_row, x, y, z, mode, coil_height, scale):
    """Force of the coils on a ball centre at (x, y, z): (cx, cy, cz) N (physics.md §3).

    mode 0: off; 1: planar law at the fixed height d (horizontal only, the G(p) of the allocation);
    2: 3-D law at the true height d + z. F = scale * sum_k w_k r_k / |r_k|^6 with r_k = p - coil_k.
    """
    # no branch around the loop: an array used on one branch only gets reference-count updates that
    # numba cannot prune (atomic, and shared between threads, in the hot loop)
    count = coils.shape[0] if mode > 0.0 else 0
    height = coil_height + z if mode > 1.5 else coil_height
    h2 = height * height
    cx = 0.0
    cy = 0.0
    cz = 0.0
    for j in range(count):
        wj = weights[w_row, j]
        if wj != 0.0:
            rx = x - coils[j, 0]
            ry = y - coils[j, 1]
            q = rx * rx + ry * ry + h2
            gain = wj / (q * q * q)
            cx += gain * rx
            cy += gain * ry
            cz += gain
    cx *= scale
    cy *= scale
    cz = cz * scale * height if mode > 1.5 else 0.0
    return cx, cy, cz


@inline_jit
def rolling_rhs(vx, vy, s, fx, fy, fxx, fxy, fyy, m, rb, k, Fx, Fy, Fz, cx, cy, cz, environment, general):
    """The exact rolling model at one point of the centre surface, all in scalars.

    ``fx .. fyy`` are the surface gradient and Hessian there, ``(Fx, Fy, Fz)`` gravity plus any extra
    force through the centre, ``(cx, cy, cz)`` the coil force, ``environment`` the tuple of
    :func:`environment_scalars`. Returns (vxdot, vydot, sdot, normal load N.n, |N_t|, downward coil pull).
    ``general`` False is a compile-time promise of the lean kernels (coils off, no drag, no rolling
    resistance): the code of those effects is then left out, the formula is the same.
    """
    _, _, _, drag, rolling, pull_friction, fade, mode, _, simplified_flag = environment
    # The curved-surface formulas reduce exactly to the flat ones when the Hessian (gradient) is zero;
    # the lean kernels always take them (no data-dependent branch), the others skip the work.
    curved = not general or fxx != 0.0 or fxy != 0.0 or fyy != 0.0
    if not general or fx != 0.0 or fy != 0.0:
        inv_w = 1.0 / math.sqrt(1.0 + fx * fx + fy * fy)
        nx, ny, nz = -fx * inv_w, -fy * inv_w, inv_w
    else:
        inv_w = 1.0
        nx, ny, nz = 0.0, 0.0, 1.0
    vz = fx * vx + fy * vy
    if curved:
        # ndot = (gdot - n (n . gdot)) / w with g = (-fx, -fy, 1)
        gx = -(fxx * vx + fxy * vy)
        gy = -(fxy * vx + fyy * vy)
        ng = nx * gx + ny * gy
        ndx = (gx - nx * ng) * inv_w
        ndy = (gy - ny * ng) * inv_w
        ndz = (-nz * ng) * inv_w
        v_ndot = vx * ndx + vy * ndy + vz * ndz
    else:
        ndx = 0.0
        ndy = 0.0
        ndz = 0.0
        v_ndot = 0.0

    # applied force through the centre (without the rolling resistance, which needs the normal load)
    pull = 0.0
    if general and mode > 0.0:
        if mode > 1.5:
            pull = max(-(cx * nx + cy * ny + cz * nz), 0.0)
        Fx += cx
        Fy += cy
        Fz += cz
    if general and drag != 0.0:
        Fx -= drag * vx
        Fy -= drag * vy
        Fz -= drag * vz
    F_n = Fx * nx + Fy * ny + Fz * nz
    normal_load = -m * v_ndot - F_n
    resist = rolling * max(normal_load, 0.0) + pull_friction * pull if general else 0.0
    if resist != 0.0:
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        # Coulomb-like resistance opposing v, faded linearly below a small speed so it stays Lipschitz.
        factor = resist / speed if speed > fade else resist / fade
        Fx -= factor * vx
        Fy -= factor * vy
        Fz -= factor * vz
    # tangential part F_t = F - (F . n) n   (the resistance is tangential, F . n is unchanged)
    Ftx = Fx - F_n * nx
    Fty = Fy - F_n * ny
    Ftz = Fz - F_n * nz
    inv_inertance = 1.0 / ((1.0 + k) * m)
    simplified = simplified_flag > 0.5
    spin = 0.0 if simplified else s
    share = k / (1.0 + k)
    if curved:
        # n x ndot
        cnx = ny * ndz - nz * ndy
        cny = nz * ndx - nx * ndz
        cnz = nx * ndy - ny * ndx
        spin_gain = share * rb * spin
        ax = -v_ndot * nx + spin_gain * cnx + Ftx * inv_inertance
        ay = -v_ndot * ny + spin_gain * cny + Fty * inv_inertance
        if simplified:
            sdot = 0.0
        else:
            # (n x v) . ndot
            sdot = ((ny * vz - nz * vy) * ndx + (nz * vx - nx * vz) * ndy + (nx * vy - ny * vx) * ndz) / rb
        # contact force N = m vdot - F: its tangential part (k/(1+k)) (m r_b s n x ndot - F_t)
        ntx = share * (m * rb * spin * cnx - Ftx)
        nty = share * (m * rb * spin * cny - Fty)
        ntz = share * (m * rb * spin * cnz - Ftz)
    else:
        ax = Ftx * inv_inertance
        ay = Fty * inv_inertance
        sdot = 0.0
        ntx = -share * Ftx
        nty = -share * Fty
        ntz = -share * Ftz
    tangential = math.sqrt(ntx * ntx + nty * nty + ntz * ntz)
    return ax, ay, sdot, normal_load, tangential, pull


@inline_jit
def point_derivative(x, y, vx, vy, s, kind, par, table, p, bumps, coils, weights, w_row, m, rb, k, scale, environment,
                     ext_x, ext_y, ext_z, branch, general):
    """State derivative of one ball given its properties as scalars: surface, coil force, :func:`rolling_rhs`.

    Returns (vxdot, vydot, sdot, normal load, |N_t|, pull); the hot loops call this directly with
    the ball and environment hoisted into registers. ``general``: see :func:`rolling_rhs` and
    :func:`surface_point` (True everywhere but in the lean kernels).
    """
    z, fx, fy, fxx, fxy, fyy = surface_point(kind, par, table, p, bumps, x, y, branch, general)
    gx, gy, gz, _, _, _, _, mode, coil_height, _ = environment
    cx, cy, cz = coil_force(coils, weights, w_row, x, y, z, mode if general else 0.0, coil_height, scale)
    return rolling_rhs(vx, vy, s, fx, fy, fxx, fxy, fyy, m, rb, k, m * gx + ext_x, m * gy + ext_y, m * gz + ext_z,
                       cx, cy, cz, environment, general)


@inline_jit
def disc_arc_derivative(x, y, vx, vy, s, on_rim, join, arc, inv_arc, gx, gy, gz, beta, inv_rb, exact):
    """(vxdot, vydot, sdot) of the lean case: a flat disc joined at rho = ``join`` to a circular-arc rim.

    The same model as :func:`rolling_rhs` (the ideal plant with coils off), written in the polar
    frame (e, e_perp, z) of a surface of revolution so that it needs two square roots and one
    division instead of three and four, and has no data-dependent branch (a loop over balls of it is
    vectorized). With theta the meridian slope angle (sin = S, cos = C, tan = T), n = (-S e, C),
    theta_dot = z'' C^2 v_r, omega = v_t / rho:

        ndot      = -C theta_dot e - S omega e_perp - S theta_dot z
        v . ndot  = -theta_dot v_r / C - S v_t omega
        n x ndot  = C S omega e - theta_dot e_perp + S^2 omega z
        sdot      = v_t (theta_dot - T v_r / rho) / r_b

    On the arc (radius ``arc``, u = rho - join, q = sqrt(arc^2 - u^2)): S = u / arc, C = q / arc,
    T = u / q, theta_dot = v_r / q; on the disc S = T = theta_dot = 0 and C = 1, which leaves the
    acceleration exactly g (the horizontal acceleration is g_h plus terms along e and e_perp that
    all carry S or theta_dot, so the undefined e at the axis never matters).

    ``on_rim``: the branch (the arc's smooth extension is used for u < 0). ``gx, gy, gz``: gravity
    divided by (1 + k); ``beta`` = k r_b / (1 + k); ``exact`` 1.0 (exact model) or 0.0 (simplified:
    spin ignored, sdot = 0).
    """
    rho = math.sqrt(max(x * x + y * y, 1e-300))
    u = rho - join if on_rim else 0.0
    q = math.sqrt(max(arc * arc - u * u, 1e-300))
    # one division for both reciprocals
    inv_product = 1.0 / (rho * q)
    inv_rho = q * inv_product
    inv_q = rho * inv_product
    ex = x * inv_rho
    ey = y * inv_rho
    v_r = ex * vx + ey * vy
    v_t = ex * vy - ey * vx
    sin = u * inv_arc
    cos = q * inv_arc if on_rim else 1.0
    sec = arc * inv_q if on_rim else 1.0
    tan = u * inv_q
    theta_dot = v_r * inv_q if on_rim else 0.0
    omega = v_t * inv_rho
    v_ndot = -sec * theta_dot * v_r - sin * v_t * omega
    g_normal = cos * gz - sin * (gx * ex + gy * ey)
    spin = s * exact
    # vdot = -(v . ndot) n + beta s (n x ndot) + g_t, horizontal part, less g_h: components along e, e_perp
    along = sin * (v_ndot + g_normal + beta * spin * cos * omega)
    across = -beta * spin * theta_dot
    sdot = exact * v_t * (theta_dot - v_r * tan * inv_rho) * inv_rb
    return gx + along * ex - across * ey, gy + along * ey + across * ex, sdot


@jit
def ball_derivative(x, y, vx, vy, s, ball, b, kind, par, table, bumps, env, coils, weights, w_row, ext_x, ext_y, ext_z,
                    branch):
    """Time derivative of ball ``b``'s state (x, y, vx, vy, s) and its contact diagnostics.

    Returns (xdot, ydot, vxdot, vydot, sdot, normal load N.n, |N_t|, downward coil pull).
    ``ext_*`` is an extra force through the centre (mutual attraction of balls); ``weights[w_row]``
    are the coil weights. Scalars in and out, so the hot loop creates no array views.
    """
    ax, ay, sdot, normal_load, tangential, pull = point_derivative(
        x, y, vx, vy, s, kind, par, table, int(ball[b, BALL_PROFILE]), bumps, coils, weights, w_row, ball[b, BALL_MASS],
        ball[b, BALL_RADIUS], ball[b, BALL_K], ball[b, BALL_COIL_SCALE], environment_scalars(env), ext_x, ext_y, ext_z,
        branch, True)
    return vx, vy, ax, ay, sdot, normal_load, tangential, pull


@inline_jit
def point_energy(x, y, vx, vy, s, z, fx, fy, m, rb, k, environment):
    """E = (1+k)/2 m |v|^2 + k/2 m r_b^2 s^2 - m g . r at a point (z, fx, fy) of the surface."""
    gx, gy, gz = environment[0], environment[1], environment[2]
    vz = fx * vx + fy * vy
    kinetic = 0.5 * (1.0 + k) * m * (vx * vx + vy * vy + vz * vz)
    if environment[9] < 0.5:
        kinetic += 0.5 * k * m * rb * rb * s * s
    return kinetic - m * (gx * x + gy * y + gz * z)


@jit
def ball_energy(x, y, vx, vy, s, ball, b, kind, par, table, bumps, env, branch):
    """E = (1+k)/2 m |v|^2 + k/2 m r_b^2 s^2 - m g . r (the spin term is absent in the simplified model)."""
    z, fx, fy, _, _, _ = surface_kernel(kind, par, table, int(ball[b, BALL_PROFILE]), bumps, x, y, branch)
    return point_energy(x, y, vx, vy, s, z, fx, fy, ball[b, BALL_MASS], ball[b, BALL_RADIUS], ball[b, BALL_K],
                        environment_scalars(env))


@inline_jit
def branch_at(rho, x, y, vx, vy, kind, par, p):
    """:func:`branch_of` for a known rho = |(x, y)| (the step loops carry rho from the previous step)."""
    if kind[p] == KIND_FLAT:
        return 0
    return join_branch(rho, x, y, vx, vy, par[p, PROF_R])


@inline_jit
def join_branch(rho, x, y, vx, vy, join):
    """1 outside the join radius, 0 inside; within rounding of the join, where the ball is heading."""
    if abs(rho - join) > 1e-9 * max(join, 1e-3):
        return 1 if rho > join else 0
    return 1 if x * vx + y * vy > 0.0 else 0


@jit
def branch_of(x, y, vx, vy, kind, par, p):
    """Which formula the ball is on: 1 outside the join, 0 inside; at the join itself, where it is heading."""
    return branch_at(math.sqrt(x * x + y * y), x, y, vx, vy, kind, par, p)


def reference_derivative(states, platform_arrays, profiles, coil_model, weights, env, bumps):
    """Second formulation of the exact model in vectorized numpy, for cross-checks (not a hot path).

    Uses the geometry profiles' own ``gradient_xy``/``hessian_xy`` and the 2 x 2 chart system of
    physics.md §6:  (I + grad f grad f^T) [xdd, ydd] = [a_t . e1 - f_x Q, a_t . e2 - f_y Q],
    e1 = (1, 0, f_x), e2 = (0, 1, f_y), Q = v^T Hess f v, a_t the tangential acceleration.
    ``states`` (B, 5); ``profiles`` one Profile per ball; returns (B, 5).
    """
    states = np.asarray(states, dtype=float)
    xy = states[:, :2]
    v2 = states[:, 2:4]
    s = states[:, 4]
    mass, radius, k = platform_arrays["mass"], platform_arrays["radius"], platform_arrays["k"]
    grad = np.stack([p.gradient_xy(xy[i]) for i, p in enumerate(profiles)])
    hess = np.stack([p.hessian_xy(xy[i]) for i, p in enumerate(profiles)])
    z = np.array([p.height_xy(xy[i]) for i, p in enumerate(profiles)])
    if bumps is not None and len(bumps):
        phase = xy @ bumps[:, 1:3].T + bumps[:, 3]
        z = z + np.sin(phase) @ bumps[:, 0]
        kvec = bumps[:, 1:3]
        grad = grad + (np.cos(phase) * bumps[:, 0]) @ kvec
        hess = hess - np.einsum("bj,ji,jk->bik", np.sin(phase) * bumps[:, 0], kvec, kvec)
    n = np.concatenate([-grad, np.ones((len(states), 1))], axis=1)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    w = np.sqrt(1 + np.sum(grad**2, axis=1))
    v3 = np.concatenate([v2, np.sum(grad * v2, axis=1, keepdims=True)], axis=1)
    gdot = np.concatenate([-(hess @ v2[:, :, None])[:, :, 0], np.zeros((len(states), 1))], axis=1)
    ndot = (gdot - n * np.sum(n * gdot, axis=1, keepdims=True)) / w[:, None]
    gravity = np.array([env[ENV_GX], env[ENV_GY], env[ENV_GZ]])
    force = mass[:, None] * gravity
    mode = env[ENV_COIL_MODE]
    if mode > 0 and weights is not None and np.any(weights):
        if mode > 1.5:
            heights = env[ENV_COIL_HEIGHT] + z
            g3 = coil_model.force_matrix_3d(xy, heights)
            force = force + np.einsum("bik,k->bi", g3, weights)
        else:
            g2 = coil_model.force_matrix(xy)
            force[:, :2] += np.einsum("bik,k->bi", g2, weights)
    force = force - env[ENV_DRAG] * v3
    f_n = np.sum(force * n, axis=1)
    load = -mass * np.sum(v3 * ndot, axis=1) - f_n
    resist = env[ENV_ROLLING] * np.maximum(load, 0.0)
    if env[ENV_PULL] and mode > 1.5 and weights is not None and np.any(weights):
        coil_force = np.einsum("bik,k->bi", coil_model.force_matrix_3d(xy, env[ENV_COIL_HEIGHT] + z), weights)
        resist = resist + env[ENV_PULL] * np.maximum(-np.sum(coil_force * n, axis=1), 0.0)
    speed = np.linalg.norm(v3, axis=1)
    force = force - (resist / np.maximum(speed, env[ENV_ROLLING_SPEED]))[:, None] * v3
    f_t = force - n * np.sum(force * n, axis=1, keepdims=True)
    spin = np.zeros_like(s) if env[ENV_MODEL] > 0.5 else s
    a_t = (k / (1 + k) * radius * spin)[:, None] * np.cross(n, ndot) + f_t / ((1 + k) * mass)[:, None]
    q = np.einsum("bi,bij,bj->b", v2, hess, v2)
    rhs = np.stack([a_t[:, 0] + a_t[:, 2] * grad[:, 0], a_t[:, 1] + a_t[:, 2] * grad[:, 1]], axis=1)
    rhs -= grad * q[:, None]
    metric = np.eye(2) + grad[:, :, None] * grad[:, None, :]
    acc = np.linalg.solve(metric, rhs[:, :, None])[:, :, 0]
    sdot = np.sum(np.cross(n, v3) * ndot, axis=1) / radius
    if env[ENV_MODEL] > 0.5:
        sdot = np.zeros_like(sdot)
    return np.concatenate([v2, acc, sdot[:, None]], axis=1)
