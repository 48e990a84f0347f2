"""Dormand-Prince 8(5,3) (DOP853) with its 7th-order dense output, in plain floats: the
continuous-time references' integrator (not bundled into the FMUs).

:func:`integrate_dense` takes the steps the tolerance allows and evaluates the dense output at
the times asked for (landing exactly on the last one), instead of landing on every output
time: the references ask for 10000-20000 times, ~100 times more than the steps they need at
rtol 1e-12. The same digits on every CPU (no numpy). Hairer, Norsett & Wanner, Solving
Ordinary Differential Equations I (2nd ed.), II.10; the coefficients are those of scipy's
``dop853_coefficients.py`` (BSD-3-Clause; the floats it computes, written out), and the step
control and error norm are those of scipy's ``DOP853``.
"""

import math

from .bounds import MAX_STEPS, Y_MAX
from .generated import compile_source
from .rk45 import IntegrationError

SAFETY, MIN_FACTOR, MAX_FACTOR = 0.9, 0.2, 10.0
N_STAGES = 12  # K[0..11]; K[12] = f(t + h, y_new); K[13..15] for the dense output

# fmt: off
C = (0.0, 0.05260015195876773, 0.0789002279381516, 0.1183503419072274, 0.2816496580927726, 0.3333333333333333, 0.25,
     0.3076923076923077, 0.6512820512820513, 0.6, 0.8571428571428571, 1.0, 1.0, 0.1, 0.2, 0.7777777777777778)
A = ((),
     (0.05260015195876773,),
     (0.0197250569845379, 0.0591751709536137),
     (0.02958758547680685, 0.0, 0.08876275643042054),
     (0.2413651341592667, 0.0, -0.8845494793282861, 0.924834003261792),
     (0.037037037037037035, 0.0, 0.0, 0.17082860872947386, 0.12546768756682242),
     (0.037109375, 0.0, 0.0, 0.17025221101954405, 0.06021653898045596, -0.017578125),
     (0.03709200011850479, 0.0, 0.0, 0.17038392571223998, 0.10726203044637328, -0.015319437748624402,
      0.008273789163814023),
     (0.6241109587160757, 0.0, 0.0, -3.3608926294469414, -0.868219346841726, 27.59209969944671, 20.154067550477894,
      -43.48988418106996),
     (0.47766253643826434, 0.0, 0.0, -2.4881146199716677, -0.590290826836843, 21.230051448181193, 15.279233632882423,
      -33.28821096898486, -0.020331201708508627),
     (-0.9371424300859873, 0.0, 0.0, 5.186372428844064, 1.0914373489967295, -8.149787010746927, -18.52006565999696,
      22.739487099350505, 2.4936055526796523, -3.0467644718982196),
     (2.273310147516538, 0.0, 0.0, -10.53449546673725, -2.0008720582248625, -17.9589318631188, 27.94888452941996,
      -2.8589982771350235, -8.87285693353063, 12.360567175794303, 0.6433927460157636),
     (0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585,
      0.3111643669578199, -0.1521609496625161, 0.20136540080403034, 0.04471061572777259),
     (0.056167502283047954, 0.0, 0.0, 0.0, 0.0, 0.0, 0.25350021021662483, -0.2462390374708025, -0.12419142326381637,
      0.15329179827876568, 0.00820105229563469, 0.007567897660545699, -0.008298),
     (0.03183464816350214, 0.0, 0.0, 0.0, 0.0, 0.028300909672366776, 0.053541988307438566, -0.05492374857139099, 0.0,
      0.0, -0.00010834732869724932, 0.0003825710908356584, -0.00034046500868740456, 0.1413124436746325),
     (-0.42889630158379194, 0.0, 0.0, 0.0, 0.0, -4.697621415361164, 7.683421196062599, 4.06898981839711,
      0.3567271874552811, 0.0, 0.0, 0.0, -0.0013990241651590145, 2.9475147891527724, -9.15095847217987))
B = (0.054293734116568765, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585,
     0.3111643669578199, -0.1521609496625161, 0.20136540080403034, 0.04471061572777259)
E3 = (-0.18980075407240762, 0.0, 0.0, 0.0, 0.0, 4.450312892752409, 1.8915178993145003, -5.801203960010585,
      -0.4226823213237919, -0.1521609496625161, 0.20136540080403034, 0.02265179219836082, 0.0)
E5 = (0.01312004499419488, 0.0, 0.0, 0.0, 0.0, -1.2251564463762044, -0.4957589496572502, 1.6643771824549864,
      -0.35032884874997366, 0.3341791187130175, 0.08192320648511571, -0.022355307863886294, 0.0)
D = ((-8.428938276109013, 0.0, 0.0, 0.0, 0.0, 0.5667149535193777, -3.0689499459498917, 2.38466765651207,
      2.117034582445028, -0.871391583777973, 2.2404374302607883, 0.6315787787694688, -0.08899033645133331,
      18.148505520854727, -9.194632392478356, -4.436036387594894),
     (10.427508642579134, 0.0, 0.0, 0.0, 0.0, 242.28349177525817, 165.20045171727028, -374.5467547226902,
      -22.113666853125306, 7.733432668472264, -30.674084731089398, -9.332130526430229, 15.697238121770845,
      -31.139403219565178, -9.35292435884448, 35.81684148639408),
     (19.985053242002433, 0.0, 0.0, 0.0, 0.0, -387.0373087493518, -189.17813819516758, 527.8081592054236,
      -11.57390253995963, 6.8812326946963, -1.0006050966910838, 0.7777137798053443, -2.778205752353508,
      -60.19669523126412, 84.32040550667716, 11.99229113618279),
     (-25.69393346270375, 0.0, 0.0, 0.0, 0.0, -154.18974869023643, -231.5293791760455, 357.6391179106141,
      93.40532418362432, -37.45832313645163, 104.0996495089623, 29.8402934266605, -43.53345659001114,
      96.32455395918828, -39.17726167561544, -149.72683625798564))
# fmt: on


def _combo(coefs, i, upto):
    """``sum(coefs[j] * K{j}_{i})`` over the nonzero coefficients with ``j < upto``, as code."""
    return " + ".join(f"{c!r} * K{j}_{i}" for j, c in enumerate(coefs[:upto]) if c != 0.0)


_TEMPLATE = """
def integrate_dense(f, t0, y0, times, rtol, atol, h0, *, max_steps=MAX_STEPS, y_max=Y_MAX):
    t = float(t0)
    {Y}, = y0
    {K0}, = f(t, ({Y},))
    out = []
    m = len(times)
    j = 0
    while j < m and times[j] <= t:
        out.append(({Y},))
        j += 1
    if j == m:
        return out
    t_end = times[-1]
    h = h0
    steps = 0
    rejected = False
    while True:
        if steps >= max_steps:
            raise IntegrationError(f"more than {{max_steps}} steps before t = {{times[j]!r}} (at t = {{t!r}}, "
                                   f"state {{({Y},)!r}}): the state escapes")
        steps += 1
        remaining = t_end - t
        last = h >= remaining * (1.0 - 1e-12)
        hh = remaining if last else h
{stages}
        {N}, = {yn},
        t_new = t_end if last else t + hh
        {K12}, = f(t_new, ({N},))
        n5 = {n5}
        n3 = {n3}
        err = 0.0 if n5 == 0.0 and n3 == 0.0 else hh * n5 / math.sqrt((n5 + 0.01 * n3) * {n}.0)
        if not math.isfinite(err):
            h = hh * 0.2
            rejected = True
            if h < 1e-14 * max(1.0, abs(t)):
                raise IntegrationError(f"state blew up: non-finite rates at t = {{t!r}}, state {{({Y},)!r}}")
            continue
        if err > 1.0:
            h = hh * max(MIN_FACTOR, SAFETY * err ** -0.125)
            rejected = True
            if h < 1e-14 * max(1.0, abs(t)):
                raise IntegrationError(f"step size underflow (state blew up?) at t = {{t!r}}, "
                                       f"state {{({Y},)!r}}")
            continue
        if not ({bounded}):
            raise IntegrationError(f"state blew up at t = {{t_new!r}}: {{({N},)!r}} (|y| > {{y_max:g}})")
        if j < m and times[j] < t_new:
{extra}
{F}
            while j < m and times[j] < t_new:
                x = (times[j] - t) / hh
                x1 = 1.0 - x
                out.append(({dense},))
                j += 1
            steps = 0
        while j < m and times[j] == t_new:
            out.append(({N},))
            j += 1
            steps = 0
        if last:
            return out
        factor = MAX_FACTOR if err == 0.0 else min(MAX_FACTOR, SAFETY * err ** -0.125)
        if rejected:
            factor = min(1.0, factor)
        rejected = False
        t = t_new
        {Y}, = {N},
        {K0}, = {K12},
        h = hh * factor
"""
_CACHE: dict[int, tuple[object, str]] = {}  # states -> (integrate_dense, its source)


def _generated(n):
    """:func:`integrate_dense` for ``n`` states, unrolled (one name per stage and component,
    the coefficients as literals); returns ``(function, source)``."""
    if n not in _CACHE:
        names = lambda stem: ", ".join(f"{stem}{i}" for i in range(n))  # noqa: E731
        k = lambda s: ", ".join(f"K{s}_{i}" for i in range(n))  # noqa: E731
        stages = []
        for s in range(1, N_STAGES):
            args = ", ".join(f"Y{i} + hh * ({_combo(A[s], i, s)})" for i in range(n))
            stages.append(f"        {k(s)}, = f(t + {C[s]!r} * hh, ({args},))")
        extra = []
        for s in range(N_STAGES + 1, len(A)):
            args = ", ".join(f"Y{i} + hh * ({_combo(A[s], i, s)})" for i in range(n))
            extra.append(f"            {k(s)}, = f(t + {C[s]!r} * hh, ({args},))")
        F = []
        for i in range(n):
            F.append(f"            F0_{i} = N{i} - Y{i}")
            F.append(f"            F1_{i} = hh * K0_{i} - F0_{i}")
            F.append(f"            F2_{i} = 2.0 * F0_{i} - hh * (K12_{i} + K0_{i})")
            for r, row in enumerate(D):
                F.append(f"            F{3 + r}_{i} = hh * ({_combo(row, i, len(row))})")
        dense = ", ".join(
            f"((((((F6_{i} * x + F5_{i}) * x1 + F4_{i}) * x + F3_{i}) * x1 + F2_{i}) * x + F1_{i}) * x1"
            f" + F0_{i}) * x + Y{i}"
            for i in range(n)
        )
        scale = lambda i: f"(atol + rtol * max(abs(Y{i}), abs(N{i})))"  # noqa: E731
        fields = dict(
            Y=names("Y"),
            N=names("N"),
            n=n,
            K0=k(0),
            K12=k(12),
            stages="\n".join(stages),
            extra="\n".join(extra),
            F="\n".join(F),
            dense=dense,
            yn=", ".join(f"Y{i} + hh * ({_combo(B, i, N_STAGES)})" for i in range(n)),
            n5=" + ".join(f"(({_combo(E5, i, N_STAGES + 1)}) / {scale(i)}) ** 2" for i in range(n)),
            n3=" + ".join(f"(({_combo(E3, i, N_STAGES + 1)}) / {scale(i)}) ** 2" for i in range(n)),
            bounded=" and ".join(f"abs(N{i}) <= y_max" for i in range(n)),
        )
        src = _TEMPLATE.format(**fields)
        ns = {
            "math": math,
            "IntegrationError": IntegrationError,
            "MAX_STEPS": MAX_STEPS,
            "Y_MAX": Y_MAX,
            "SAFETY": SAFETY,
            "MIN_FACTOR": MIN_FACTOR,
            "MAX_FACTOR": MAX_FACTOR,
        }
        exec(compile_source(src, f"cstr_sfl.dop853 integrate_dense, {n} states"), ns)
        _CACHE[n] = ns["integrate_dense"], src
    return _CACHE[n]


def _norm(v, scale):
    return math.sqrt(math.fsum((a / s) ** 2 for a, s in zip(v, scale)) / len(v))


def initial_step(f, t0, y0, f0, t_end, rtol, atol):
    """The first step (Hairer, Norsett & Wanner, II.4; scipy's ``select_initial_step`` for
    an 8th-order method), never past ``t_end``."""
    span = t_end - t0
    scale = [atol + rtol * abs(v) for v in y0]
    d0, d1 = _norm(y0, scale), _norm(f0, scale)
    h0 = 1e-6 if d0 < 1e-5 or d1 < 1e-5 else 0.01 * d0 / d1
    h0 = min(h0, span)
    y1 = tuple(v + h0 * d for v, d in zip(y0, f0))
    f1 = f(t0 + h0, y1)
    d2 = _norm([a - b for a, b in zip(f1, f0)], scale) / h0
    if not math.isfinite(d2):
        return min(h0, span)
    h1 = max(1e-6, h0 * 1e-3) if d1 <= 1e-15 and d2 <= 1e-15 else (0.01 / max(d1, d2)) ** (1 / 8)
    return min(100 * h0, h1, span)


def integrate_dense(f, t0, y0, times, rtol, atol, *, max_steps=MAX_STEPS, y_max=Y_MAX):
    """DOP853 for ``y' = f(t, y)`` (any number of states, plain floats) from ``(t0, y0)``
    through the increasing ``times`` (each >= t0): the states at ``times`` from the dense
    output, the last one landed on exactly. ``f(t, y)`` takes and returns a tuple. Raises
    :class:`~cstr_sfl.rk45.IntegrationError` naming the time and the state when a state
    escapes (``|y| > y_max``, non-finite rates, or more than ``max_steps`` steps between two
    times)."""
    y0 = tuple(float(v) for v in y0)
    times = [float(v) for v in times]
    if not times or times[-1] <= t0:
        return [y0 for _ in times]
    h0 = initial_step(f, float(t0), y0, tuple(f(float(t0), y0)), times[-1], rtol, atol)
    return _generated(len(y0))[0](f, t0, y0, times, rtol, atol, h0, max_steps=max_steps, y_max=y_max)
