"""Hurwitz check of the linearized closed loop, in pure Python (no numpy)."""

import cmath

from .errors import GainError


def closed_loop_poles(k1, k2, k0=0.0):
    """Roots of ``s^2 - k2*s - k1`` (``k0 == 0``) or ``s^3 - k2*s^2 - k1*s - k0``.

    Returns a list of complex numbers, sorted by real then imaginary part.
    """
    if k0 == 0.0:
        disc = cmath.sqrt(k2 * k2 + 4.0 * k1)
        roots = [(k2 + disc) / 2.0, (k2 - disc) / 2.0]
    else:
        roots = _durand_kerner([1.0, -k2, -k1, -k0])
    return sorted((complex(round(r.real, 12), round(r.imag, 12)) for r in roots), key=lambda r: (r.real, r.imag))


def _durand_kerner(coeffs, iterations=500):
    """All roots of a monic polynomial, highest power first."""
    n = len(coeffs) - 1
    roots = [complex(0.4, 0.9) ** i for i in range(n)]

    def p(x):
        acc = 0j
        for c in coeffs:
            acc = acc * x + c
        return acc

    for _ in range(iterations):
        new = []
        for i, r in enumerate(roots):
            denom = 1.0 + 0j
            for j, s in enumerate(roots):
                if i != j:
                    denom *= (r - s) if r != s else 1e-12
            new.append(r - p(r) / denom)
        done = max(abs(a - b) for a, b in zip(new, roots)) < 1e-15
        roots = new
        if done:
            break
    return roots


def is_hurwitz(k1, k2, k0=0.0):
    """Routh-Hurwitz test, exact for degree 2 and 3."""
    if k0 == 0.0:
        # s^2 + a1 s + a0 with a1 = -k2, a0 = -k1
        return -k2 > 0.0 and -k1 > 0.0
    a2, a1, a0 = -k2, -k1, -k0
    return a2 > 0.0 and a1 > 0.0 and a0 > 0.0 and a2 * a1 > a0


def check_hurwitz(k1, k2, k0=0.0):
    """Raise :class:`GainError` naming the gains and the poles unless the loop is Hurwitz."""
    if not is_hurwitz(k1, k2, k0):
        poles = ", ".join(f"{p.real:.6g}{p.imag:+.6g}j" for p in closed_loop_poles(k1, k2, k0))
        if k0 == 0.0:
            valid = "gains with s^2 - k2*s - k1 Hurwitz, i.e. k1 < 0 and k2 < 0"
        else:
            valid = "gains with s^3 - k2*s^2 - k1*s - k0 Hurwitz, i.e. k0, k1, k2 < 0 and k2*k1 > -k0"
        raise GainError("(k1, k2, k0)", (k1, k2, k0), valid, f"closed-loop poles: {poles}")
