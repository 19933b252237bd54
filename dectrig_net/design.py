"""Design mathematics of the paper: the thresholds ``w_i`` and dwell times ``T_i``.

* :func:`tau` -- eq. (10): time for ``phi' = a0 + a1 phi + a2 phi^2``, ``phi(0) = 0``
  to reach ``w``, in closed form;
* :func:`Gamma` -- eq. (11): ``T_i = tau(w_i, a_{0,i}, a_{1,i}, a_{2,i})`` with the
  coefficients of Lemma 2 (Theorem 4 for LTI systems);
* :func:`compute_design` -- ``w = M(c)``, ``T = Gamma(w, c)``, packed in a :class:`Design`;
* :func:`quadratic_max_on_sphere` and :func:`update_bound` -- the controller's bound
  ``calV(x_s)`` on ``V`` (eqs. (17) and (40)-(42)) used by Theorem 3's update scheme.

Also the validation helpers shared by the systems (``Q``, ``theta``, ``sigma``, the
Lyapunov equation), so that every system reports bad input with the same keys.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from dectrig_net.scenario import ScenarioError

if TYPE_CHECKING:
    from dectrig_net.systems import ControlSystem

Vector = NDArray[np.float64]
Matrix = NDArray[np.float64]

_EPS = float(np.finfo(float).eps)


class DesignError(ScenarioError):
    """A system or design parameter the paper's construction cannot use.

    ``key`` names the scenario entry at fault (``"system.K"``, ``"design.Q"``, ...).
    """


# --------------------------------------------------------------------------------------
# validation helpers (shared by LinearSystem and the examples)
# --------------------------------------------------------------------------------------


def as_finite_array(value: ArrayLike, key: str, ndim: int | None = None) -> NDArray[np.float64]:
    """``value`` as a float array; DesignError(key) if not numeric, not finite or wrong ndim."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DesignError(key, f"expected numbers, got {value!r}") from exc
    if ndim is not None and arr.ndim != ndim:
        raise DesignError(key, f"expected a {ndim}-D array, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise DesignError(key, "contains non-finite values (nan or inf)")
    return arr


def validated_Q(Q: ArrayLike | None, n: int, key: str = "design.Q") -> Matrix:
    """Q as an n x n symmetric positive definite matrix (None -> identity)."""
    if Q is None:
        return np.eye(n)
    Qa = as_finite_array(Q, key)
    if Qa.shape != (n, n):
        raise DesignError(key, f"expected shape ({n}, {n}), got {Qa.shape}")
    # tolerance relative to the entries: Q typed in a TOML file with rounded decimals
    # must not be rejected for a last-digit asymmetry, but a real asymmetry must be.
    scale = max(1.0, float(np.max(np.abs(Qa))))
    if np.max(np.abs(Qa - Qa.T)) > 1e-12 * scale:
        raise DesignError(key, "must be symmetric")
    Qa = 0.5 * (Qa + Qa.T)
    q_min = float(np.linalg.eigvalsh(Qa)[0])
    if q_min <= 0.0:
        raise DesignError(key, f"must be positive definite (smallest eigenvalue {q_min:.6g})")
    return Qa


def validated_theta(theta: ArrayLike | None, n: int, key: str = "design.theta") -> Vector:
    """theta_i > 0 with sum theta_i <= 1 (eq. (26)); None -> 1/n each."""
    if theta is None:
        return np.full(n, 1.0 / n)
    th = as_finite_array(theta, key, ndim=1)
    if th.shape != (n,):
        raise DesignError(key, f"expected {n} values (one per sensor), got {th.size}")
    if np.any(th <= 0.0):
        raise DesignError(key, f"every theta_i must be positive, got {th.tolist()}")
    # a few ulps of slack so that e.g. [0.6, 0.17, 0.08, 0.15] (sum 1 up to rounding) passes
    if float(np.sum(th)) > 1.0 + 8 * n * _EPS:
        raise DesignError(key, f"sum of theta_i must be <= 1, got {float(np.sum(th)):.6g}")
    return th


def validated_sigma(sigma: float, key: str = "design.sigma") -> float:
    """0 < sigma < 1."""
    try:
        s = float(sigma)
    except (TypeError, ValueError) as exc:
        raise DesignError(key, f"expected a number, got {sigma!r}") from exc
    if not (0.0 < s < 1.0):
        raise DesignError(key, f"must satisfy 0 < sigma < 1, got {s!r}")
    return s


def check_hurwitz(Abar: Matrix, key: str, what: str = "A + BK") -> NDArray[np.complex128]:
    """Eigenvalues of Abar; DesignError(key) naming the unstable ones if not Hurwitz."""
    eig = np.linalg.eigvals(Abar)
    bad = eig[eig.real >= 0.0]
    if bad.size:
        listed = ", ".join(_format_complex(z) for z in np.sort_complex(bad)[::-1])
        raise DesignError(
            key,
            f"{what} is not Hurwitz: eigenvalues with non-negative real part {listed}",
        )
    return eig


def lyapunov_P(Abar: Matrix, Q: Matrix) -> Matrix:
    """P solving P Abar + Abar' P = -Q (assumption A3), symmetrised."""
    # scipy solves a X + X a^H = q, so a = Abar' and q = -Q give Abar' P + P Abar = -Q.
    P = scipy.linalg.solve_continuous_lyapunov(Abar.T, -Q)
    return 0.5 * (P + P.T)


def _format_complex(z: complex) -> str:
    if abs(z.imag) <= 1e-12 * max(1.0, abs(z.real)):
        return f"{z.real:.4g}"
    return f"{z.real:.4g}{z.imag:+.4g}i"


# --------------------------------------------------------------------------------------
# tau and Gamma
# --------------------------------------------------------------------------------------


def tau(w: float, a0: float, a1: float, a2: float) -> float:
    """Time for ``phi' = a0 + a1 phi + a2 phi^2``, ``phi(0) = 0``, to reach ``w`` (eq. (10)).

    This is ``int_0^w dphi / (a0 + a1 phi + a2 phi^2)`` in closed form. With
    ``Delta = a1^2 - 4 a0 a2``, ``q = sqrt(|Delta|)``:

    * ``Delta < 0``: ``(2/q) atan(q w / (2 a0 + a1 w))``
    * ``Delta = 0``: ``2 w / (2 a0 + a1 w)``
    * ``Delta > 0``: ``(1/q) log1p(q w (a1 + q) / (a0 (a1 + q + 2 a2 w)))``

    The difference of two arctangents (resp. logarithms) in the textbook antiderivative
    has been combined into one, so nothing cancels; all three are the same analytic
    function of ``Delta`` and their limits agree at ``Delta = 0``. ``a2 = 0`` is the
    ``Delta > 0`` case with ``q = a1`` (``log1p(a1 w / a0) / a1``), and ``a1 = a2 = 0``
    gives ``w / a0``. Returns ``inf`` when ``a0 = 0`` (then ``phi`` stays at 0) and
    ``w > 0``; ``0`` when ``w = 0``. Non-negative finite arguments only.
    """
    w, a0, a1, a2 = float(w), float(a0), float(a1), float(a2)
    for name, v in (("w", w), ("a0", a0), ("a1", a1), ("a2", a2)):
        if not math.isfinite(v) or v < 0.0:
            raise ValueError(f"tau: {name} must be finite and non-negative, got {v!r}")
    if w == 0.0:
        return 0.0
    if a0 == 0.0:
        return math.inf
    delta = a1 * a1 - 4.0 * a0 * a2
    # delta carries an absolute rounding error of a few ulps of a1^2; the formulas depend
    # on q only through q^2 = |delta| to leading order (x -> atan(q x)/q and
    # x -> log1p(q x)/q are even in q up to O(q^2 x^2)), so that error only perturbs the
    # result by a relative O(eps): no special treatment near delta = 0 is needed.
    if delta < 0.0:
        q = math.sqrt(-delta)
        z = w / (2.0 * a0 + a1 * w)
        qz = q * z
        # atan(qz)/q -> z as q -> 0; atan is accurate for tiny arguments
        return 2.0 * math.atan(qz) / q if qz != 0.0 else 2.0 * z
    if delta == 0.0:
        return 2.0 * w / (2.0 * a0 + a1 * w)
    q = math.sqrt(delta)
    # a1 - q = 4 a0 a2 / (a1 + q) has been substituted into the argument so that it is
    # computed without the cancellation of a1 - q when a0 a2 << a1^2.
    y = (w / a0) * ((a1 + q) / (a1 + q + 2.0 * a2 * w))
    qy = q * y
    return math.log1p(qy) / q if qy != 0.0 else y


def gamma_coefficients(
    system: ControlSystem, w: ArrayLike, c: float
) -> tuple[Vector, Vector, Vector, float]:
    """``(W, a0, a1, a2)`` of eq. (11) for thresholds ``w`` on the level ``c``.

    ``W_i = sqrt(sum_j w_j^2 - w_i^2)``, ``a_{0,i} = L_i + D_i W_i``,
    ``a_{1,i} = L + D_i + D W_i``, ``a_2 = D``.
    """
    wv = np.asarray(w, dtype=float).reshape(-1)
    n = wv.size
    if n != system.n:
        raise DesignError("design", f"expected {system.n} thresholds w_i, got {n}")
    if not np.all(np.isfinite(wv)) or np.any(wv <= 0.0):
        raise DesignError("design", f"thresholds w_i must be positive and finite, got {wv}")
    # W_i from the other components directly: sum(w^2) - w_i^2 would cancel (and can
    # come out negative) when w_i dominates.
    sq = wv * wv
    W = np.array([math.sqrt(float(np.sum(np.delete(sq, i)))) for i in range(n)])
    L = float(system.L(c))
    D = float(system.D(c))
    Li = np.asarray(system.L_i(c), dtype=float).reshape(-1)
    Di = np.asarray(system.D_i(c), dtype=float).reshape(-1)
    for name, v in (("L", np.array([L])), ("D", np.array([D])), ("L_i", Li), ("D_i", Di)):
        if not np.all(np.isfinite(v)) or np.any(v < 0.0):
            raise DesignError("system", f"bound {name}({c}) must be non-negative, got {v}")
    if Li.size != n or Di.size != n:
        raise DesignError("system", f"L_i and D_i must have {n} components")
    a0 = Li + Di * W
    a1 = L + Di + D * W
    return W, a0, a1, D


def Gamma(system: ControlSystem, w: ArrayLike, c: float) -> Vector:
    """Dwell times ``T_i = Gamma_i(w_i, W_i, c)`` (eq. (11); eq. (28) of Theorem 4 for LTI)."""
    wv = np.asarray(w, dtype=float).reshape(-1)
    _, a0, a1, a2 = gamma_coefficients(system, wv, c)
    return np.array([tau(wv[i], a0[i], a1[i], a2) for i in range(wv.size)])


# --------------------------------------------------------------------------------------
# the design record
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Design:
    """Everything the sensors and the controller need for one level ``c``.

    ``w``: thresholds ``w_i = M_i(c)``; ``W``: ``W_i``; ``T``: dwell times (s);
    ``a0``, ``a1``, ``a2``: coefficients of eq. (11); ``P``: the quadratic form of
    ``V`` if the system has one (else None); ``eigenvalues``: of the closed-loop
    linearisation at the origin.
    """

    c: float
    w: Vector
    W: Vector
    T: Vector
    a0: Vector
    a1: Vector
    a2: float
    P: Matrix | None
    eigenvalues: NDArray[np.complex128]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: plain floats and lists; eigenvalues as ``{"re": .., "im": ..}``."""
        return {
            "c": float(self.c),
            "w": [float(v) for v in self.w],
            "W": [float(v) for v in self.W],
            "T": [float(v) for v in self.T],
            "a0": [float(v) for v in self.a0],
            "a1": [float(v) for v in self.a1],
            "a2": float(self.a2),
            "P": None if self.P is None else [[float(v) for v in row] for row in self.P],
            "eigenvalues": [
                {"re": float(np.real(z)), "im": float(np.imag(z))} for z in self.eigenvalues
            ],
        }


def closed_loop_eigenvalues(system: ControlSystem) -> NDArray[np.complex128]:
    """Eigenvalues of the closed loop linearised at 0, sorted by real then imaginary part.

    LinearSystem: eig(A + BK) exactly. Otherwise the Jacobian of ``x -> f(x, k(x))``
    at 0 by central differences.
    """
    from dectrig_net.systems import LinearSystem  # local: systems imports this module

    if isinstance(system, LinearSystem):
        return np.sort_complex(np.linalg.eigvals(system.A + system.B @ system.K))
    n = system.n
    # central differences: truncation O(h^2) against rounding O(eps/h) -> h ~ eps^(1/3)
    h = _EPS ** (1.0 / 3.0)
    J = np.empty((n, n))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        fp = np.asarray(system.f(e, system.k(e)), dtype=float)
        fm = np.asarray(system.f(-e, system.k(-e)), dtype=float)
        J[:, j] = (fp - fm) / (2.0 * h)
    return np.sort_complex(np.linalg.eigvals(J))


def compute_design(system: ControlSystem, c: float) -> Design:
    """The paper's design on ``S(c)``: ``w = M(c)``, ``T = Gamma(system, w, c)``."""
    c = float(c)
    if not (math.isfinite(c) and c > 0.0):
        raise DesignError("design.c", f"the level c must be positive and finite, got {c!r}")
    w = np.asarray(system.M(c), dtype=float).reshape(-1).copy()
    W, a0, a1, a2 = gamma_coefficients(system, w, c)
    T = np.array([tau(w[i], a0[i], a1[i], a2) for i in range(w.size)])
    P = getattr(system, "P", None)
    P = None if P is None else np.array(P, dtype=float)
    return Design(
        c=c,
        w=w,
        W=W,
        T=T,
        a0=a0,
        a1=a1,
        a2=float(a2),
        P=P,
        eigenvalues=closed_loop_eigenvalues(system),
    )


# --------------------------------------------------------------------------------------
# max of a quadratic form on a sphere, and the update bound of Theorem 3
# --------------------------------------------------------------------------------------


def quadratic_max_on_sphere(P: ArrayLike, center: ArrayLike, R: float) -> float:
    """Exact ``max x'Px`` over the sphere ``|x - center| = R`` (P symmetric PSD, any n).

    With ``y = x - center`` and ``b = P center`` the problem is
    ``max y'Py + 2 b'y + center'P center`` s.t. ``|y| = R``: a trust-region problem whose
    global solution satisfies ``(lambda I - P) y = b`` with ``lambda >= lambda_max(P)``.
    In the eigenbasis ``P = U diag(d) U'`` and with ``s = lambda - d_max >= 0``,
    ``delta_i = d_max - d_i``: ``y_i = b_i / (s + delta_i)`` and ``s`` is the root of the
    secular equation ``1/|y(s)| = 1/R``. ``1/|y(s)|`` is concave and increasing, so a
    Newton iteration safeguarded by bisection in a bracket converges to machine
    precision. Working in ``s`` rather than ``lambda`` avoids the cancellation in
    ``lambda - d_max`` when the root is close to the top eigenvalue.

    Hard case: ``b`` has no component along the top eigenspace and the remaining
    ``|y(0)|`` is ``<= R``; then ``lambda = d_max`` and the missing length is taken along
    a top eigenvector.
    """
    Pa = np.asarray(P, dtype=float)
    xc = np.asarray(center, dtype=float).reshape(-1)
    n = xc.size
    if Pa.shape != (n, n):
        raise ValueError(f"P has shape {Pa.shape}, center has {n} components")
    R = float(R)
    if not math.isfinite(R) or R < 0.0:
        raise ValueError(f"radius must be finite and non-negative, got {R!r}")
    Pa = 0.5 * (Pa + Pa.T)
    if R == 0.0:
        return float(xc @ Pa @ xc)
    d, U = np.linalg.eigh(Pa)  # ascending
    ct = U.T @ xc
    bt = d * ct
    d_max = float(d[-1])
    delta = d_max - d
    # eigenvalues equal to d_max up to rounding form the top eigenspace: treat them as
    # exactly equal, so a repeated top eigenvalue is not split by eigh's rounding noise.
    top = delta <= 8.0 * n * _EPS * max(abs(d_max), float(np.max(np.abs(d))))
    delta[top] = 0.0
    b_norm = float(np.linalg.norm(bt))
    b_top = float(np.linalg.norm(bt[top]))

    def value(y: Vector) -> float:
        x = ct + y
        return float(np.sum(d * x * x))

    if b_norm == 0.0 or b_top <= 8.0 * n * _EPS * b_norm:
        # (near) hard case: b has no top component. If the rest of y fits inside the
        # sphere at s = 0, fill up along a top eigenvector.
        rest = ~top
        y = np.zeros(n)
        y[rest] = bt[rest] / delta[rest]
        g0 = float(np.sum(y * y))
        if g0 <= R * R:
            k = int(np.flatnonzero(top)[-1])
            # the sign is free in the exact hard case; follow b's (tiny) top component
            y[k] = math.copysign(math.sqrt(R * R - g0), bt[k] if bt[k] != 0.0 else 1.0)
            return value(y)
        bt = bt.copy()
        bt[top] = 0.0
        b_top = 0.0
    # bracket for s: |y(s)| <= |b|/s gives s <= |b|/R; |y(s)| >= |b|/(s + delta_max) and
    # |y(s)| >= b_top/s give the lower bounds.
    s_hi = b_norm / R
    s_lo = max(0.0, s_hi - float(np.max(delta)), b_top / R)

    def phi(s: float) -> tuple[float, float]:
        den = s + delta
        with np.errstate(divide="ignore", invalid="ignore"):
            y = np.where(bt != 0.0, bt / den, 0.0)
            ynorm = float(np.linalg.norm(y))
            # d/ds (1/|y|) = |y|^-3 sum b_i^2/(s+delta_i)^3
            dphi = float(np.sum(np.where(bt != 0.0, y * y / den, 0.0))) / ynorm**3
        return 1.0 / ynorm - 1.0 / R, dphi

    s = s_lo
    if s == 0.0:
        # y(0) is finite only in the excluded hard case, so start inside the bracket
        s = 0.5 * (s_lo + s_hi)
    for _ in range(200):
        f_s, df_s = phi(s)
        if f_s == 0.0:
            break
        if f_s < 0.0:
            s_lo = s
        else:
            s_hi = s
        s_new = s - f_s / df_s if df_s > 0.0 and math.isfinite(df_s) else math.nan
        if not (s_lo < s_new < s_hi):
            s_new = 0.5 * (s_lo + s_hi)
        if abs(s_new - s) <= 2.0 * _EPS * s or s_hi - s_lo <= 2.0 * _EPS * s_hi:
            s = s_new
            break
        s = s_new
    y = np.where(bt != 0.0, bt / (s + delta), 0.0)
    return value(y)


def update_bound(system: ControlSystem, x_s: ArrayLike, w: ArrayLike) -> float:
    """The controller's bound ``calV(x_s) >= max{V(x) : x in R(x_s)}`` (Theorem 3).

    ``R(x_s)`` (eq. (16)) lies in the ball ``|x - x_c| <= R`` with
    ``x_c = x_s/(1 - W^2)``, ``R = W |x_s|/(1 - W^2)``, ``W^2 = sum w_i^2`` (eqs.
    x_sphere, xc_R); the max of V over the ball is on its boundary, so this returns
    ``system.V_max_on_sphere(x_c, R)``.
    """
    xs = np.asarray(x_s, dtype=float).reshape(-1)
    wv = np.asarray(w, dtype=float).reshape(-1)
    W2 = float(np.sum(wv * wv))
    if not W2 < 1.0:
        raise DesignError("design", f"W^2 = {W2:.6g} >= 1; the update scheme needs W^2 < 1")
    one_minus = 1.0 - W2
    x_c = xs / one_minus
    R = math.sqrt(W2) * float(np.linalg.norm(xs)) / one_minus
    return float(system.V_max_on_sphere(x_c, R))


def check_update_scheme(system: ControlSystem, c: float) -> None:
    """DesignError unless ``W^2 = sum M_i^2 < 1`` at ``c`` and at ``c * 1e-9``.

    The updates only ever lower the level (``V_s`` is non-increasing) and ``M`` is
    non-increasing in ``c``, so the largest thresholds the updates can reach are
    approximated by ``M`` on a tiny level.
    """
    for level in (float(c), float(c) * 1e-9):
        w = np.asarray(system.M(level), dtype=float).reshape(-1)
        W2 = float(np.sum(w * w))
        if not W2 < 1.0:
            raise DesignError(
                "design",
                f"W^2 = {W2:.6g} >= 1 at w = M({level:.6g}); the update scheme "
                "(controller.updates) needs W^2 < 1",
            )
