"""The exact feedback-linearization law, the paper's printed law, and a linear design.

Coordinates (paper, Sec. 3), with the reference r = w2d and its derivatives r1, r2::

    v1 = e2 = w2 - r
    v2 = Da1*w1 - w2 - Da2*w2**2 - r1          (= v1')

Differentiating v2 along the plant gives ``v2' = f_v + Da1*u`` with::

    f_v = a*[v1 + v2 + r + r1 + Da2*(v1 + r)**2] - [1 + 2*Da2*(v1 + r)]*(v2 + r1) - r2

so ``u = (-f_v + k1*v1 + k2*v2 + k0*z)/Da1`` gives ``v2' = k1*v1 + k2*v2 + k0*z``
exactly.  Every function takes and returns plain floats (it runs at every FMU step).
"""


def coordinates(w1, w2, r, r1, Da1, Da2):
    """The linearizing coordinates ``(v1, v2)``."""
    return w2 - r, Da1 * w1 - w2 - Da2 * w2 * w2 - r1


def exact_fv(v1, v2, r, r1, r2, Da2, a):
    """The drift ``f_v`` of ``v2' = f_v + Da1*u`` (exact, any Da1, Da2, reference)."""
    w2 = v1 + r
    return a * (v1 + v2 + r + r1 + Da2 * w2 * w2) - (1.0 + 2.0 * Da2 * w2) * (v2 + r1) - r2


def saturate(u, u_min, u_max):
    """Clamp u to [u_min, u_max]."""
    if u < u_min:
        return u_min
    if u > u_max:
        return u_max
    return u


def exact_control(w1, w2, r, r1, r2, z, Da1, Da2, a, k1, k2, k0=0.0, u_min=float("-inf"), u_max=float("inf")):
    """The exact law ``u = (-f_v + k1*v1 + k2*v2 + k0*z)/Da1``, saturated.

    Parameters are the measurements ``w1, w2``, the reference ``r, r1, r2``
    (w2d, w2d', w2d''), the integral state ``z``, the controller's model
    ``Da1, Da2, a`` and its gains and limits.
    """
    v1, v2 = coordinates(w1, w2, r, r1, Da1, Da2)
    fv = exact_fv(v1, v2, r, r1, r2, Da2, a)
    return saturate((-fv + k1 * v1 + k2 * v2 + k0 * z) / Da1, u_min, u_max)


def paper_control(w1, w2, w1d, r, r1, r2, Da1, Da2, k1, k2):
    """The law exactly as printed in the paper (eqs. 4-5), errors included.

    ``f_v = (1 - Da1)/Da1*[v1 + v2 + w1d + w2d' + Da2*(v1 + w1d)**2]
    - [1 + 2*v1 + w1d]*[v2 + w2d'] - w2d''`` and ``u = -f_v + k1*v1 + k2*v2``.
    Kept only to show where it fails; it matches :func:`exact_control` only when
    Da1 = Da2 = 1 and w1d = 2*w2d (both paper cases).
    """
    v1, v2 = coordinates(w1, w2, r, r1, Da1, Da2)
    fv = (1.0 - Da1) / Da1 * (v1 + v2 + w1d + r1 + Da2 * (v1 + w1d) ** 2) - (1.0 + 2.0 * v1 + w1d) * (v2 + r1) - r2
    return -fv + k1 * v1 + k2 * v2


def linear_gains(w2d, Da1, Da2, a, k1, k2, k0=0.0):
    """State-feedback gains of the Jacobian-linearized plant at the setpoint w2d.

    The linearization at ``(w1d, w2d, u_ss)`` is ``A = [[a, 0], [Da1, b]]``,
    ``B = [1, 0]`` with ``b = -1 - 2*Da2*w2d``; with the integral state
    ``z' = w2 - w2d`` appended, ``u = u_ss - K1*e1 - K2*e2 - K3*z`` places the
    closed-loop poles at the roots of ``s^3 - k2*s^2 - k1*s - k0`` (``s^2 - k2*s - k1``
    when ``k0 = 0``), the same poles as the exact design.

    Returns
    -------
    (K1, K2, K3) : tuple of float
    """
    b = -1.0 - 2.0 * Da2 * w2d
    c = k2 - b  # closed-loop (1,1) entry a - K1
    return a - c, (-k1 - b * c) / Da1, -k0 / Da1


def linear_control(w1, w2, r, z, gains, w1d, u_ss, u_min=float("-inf"), u_max=float("inf")):
    """``u = u_ss - K1*(w1 - w1d) - K2*(w2 - r) - K3*z``, saturated."""
    K1, K2, K3 = gains
    return saturate(u_ss - K1 * (w1 - w1d) - K2 * (w2 - r) - K3 * z, u_min, u_max)
