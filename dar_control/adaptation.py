"""Readings of the adaptation law (54) of Tuan & Ha (2024).

Eq. 54 as printed is an identity between two scalars,

    s^T D^{alpha-2} M^{-1} (U - Û) = -(U - Û)^T Upsilon (U̇ - Û̇),

not an update law. What it asks of Û̇ depends on how the operator
D^{alpha-2} is moved off ``s``. The readings we implement, by name (the
stability argument and the measured ablation: docs/paper_readings.md,
docs/ablation.md):

``torque_space`` (default; a DEVIATION from the paper's letter)
    Û̇ = Γ M(q) D^{1-alpha}(s_dot + c beta s) = Γ M (D^{2-alpha} s + c beta D^{1-alpha} s),
    Γ = diag(g / Upsilon) [1/s²], g = ``adaptation_gain``, c = ``integral_gain``.
    Written in torque units: the s-loop sees Û through M^{-1} Γ M, whose
    eigenvalues are Γ's whatever the arm's posture, and the order-(1-alpha)
    operator cancels the I^{1-alpha} through which Û - U reaches s, so the
    linearised loop is s''' + k s'' + Λ (s' + c beta s) = 0 for every alpha.
``torque_space_plain``
    Û̇ = Γ M (D^{2-alpha} s + c beta s): the integral term without the
    order-(1-alpha) operator (issue 12's scratch candidate); it keeps a phase
    lag of (1-alpha) 90° on that term.
``derivative_integral``
    Û̇ = Upsilon^{-1} M^{-1} (D^{2-alpha} s + c beta s), c = ``integral_gain``.
    Stable for both schemes under the paper's faults, but the s-loop gain
    M^{-1} Upsilon^{-1} M^{-1} spreads ~75:1 on arm 2 and its slow mode rings
    (damping ~0.14, period ~4.4 s).
``derivative``
    Û̇ = Upsilon^{-1} M^{-1} D^{2-alpha} s; D^{2-alpha} s = D^{1-alpha} s_dot
    from the analytic s_dot = D^alpha e + beta e (+ gamma e^zeta2). Û then
    follows s almost statically (Û ≈ s / (Upsilon M)), so carrying a large
    U needs |s| ≈ Upsilon M |U|: motor 3's 80 % loss needs |s3| ≈ 0.3, far
    outside the boundary layer epsilon = 0.05, where the loop loses the gain
    K/epsilon and scheme 2 goes unstable.
``literal``
    Û̇ = Upsilon^{-1} M^{-1} s: the reading that drops the operator.
``literal_integral``
    Û̇ = Upsilon^{-1} M^{-1} I^{2-alpha} s: the operator taken literally as a
    fractional integral of order 2 - alpha. The disturbance then reaches s_dot
    through I^{2-alpha}, adding phase lag past -180 degrees.
``none``
    Û = 0: the robust schemes (22) and (36), sat(s/ε) instead of sgn(s).

Simulation only (not in :data:`READINGS`, no node accepts it):

``oracle``
    Û is handed in from outside each tick (:meth:`AifoFtsmc.set_estimate`):
    the offline loop gives it the true U of the previous tick, the upper bound
    the adaptive readings are measured against (dar_sim/offline.py).

The signal the law integrates is chosen here; the controller integrates it.
"""
from __future__ import annotations

READINGS = ("torque_space", "torque_space_plain", "derivative", "derivative_integral", "literal",
            "literal_integral", "none")
ORACLE = "oracle"
DEFAULT_READING = "torque_space"


def check_reading(name: str) -> str:
    from .errors import DomainError

    if name not in READINGS and name != ORACLE:
        raise DomainError(f"adaptation = {name!r} is unknown; allowed {list(READINGS) + [ORACLE]}")
    return name


#: Switching functions replacing sgn(s) (eq. 22/36), by name.
SWITCHINGS = ("sat", "smooth")
DEFAULT_SWITCHING = "sat"


def check_switching(name: str) -> str:
    """``sat``: sat(s/ε), Table III's boundary layer (a kink at |s| = ε);
    ``smooth``: s/(|s| + ε), C¹ (slope 1/ε at s = 0 like sat, no kink)."""
    from .errors import DomainError

    if name not in SWITCHINGS:
        raise DomainError(f"switching = {name!r} is unknown; allowed {list(SWITCHINGS)}")
    return name


def estimate_weight(reading: str, M, Upsilon, adaptation_gain: float = 4000.0):
    """The matrix X of Û̇ = X · drive for one arm's 2x2 inertia ``M`` [kg m²]:
    Υ⁻¹ M⁻¹ for the readings of eq. 54 as printed, Γ M = diag(g/Υ) M for
    ``torque_space`` and ``torque_space_plain``. The s-loop sees M⁻¹ X."""
    import numpy as np

    M = np.asarray(M, dtype=float)
    inv_ups = np.diag(1.0 / np.asarray(Upsilon, dtype=float))
    if reading in ("torque_space", "torque_space_plain"):
        return adaptation_gain * inv_ups @ M
    if reading in ("derivative", "derivative_integral", "literal", "literal_integral"):
        return inv_ups @ np.linalg.inv(M)
    raise ValueError(f"reading {reading!r} has no estimate weight")


def linear_s_loop(M, X, k, beta, c: float, keep=None):
    """State matrix of the linearised s-loop of one arm (docs/paper_readings.md):
    states (s, ṡ, ν = M⁻¹(U − Û)), frozen M, α → 1 (exact for torque_space
    at any α inside the boundary layer), constant U::

        s̈ = −N k ṡ + ν,   ν̇ = −M⁻¹ B X (ṡ + c β s),   N = M⁻¹ B M

    ``k`` = β + K/ε inside the boundary layer (β outside it), ``keep`` the
    share of torque each motor delivers (B = diag(keep); 1 − loss under a
    loss of effectiveness, default all 1)."""
    import numpy as np

    M = np.asarray(M, dtype=float)
    B = np.diag(np.ones(2) if keep is None else np.asarray(keep, dtype=float))
    Mi = np.linalg.inv(M)
    A = np.zeros((6, 6))
    A[0:2, 2:4] = np.eye(2)
    A[2:4, 2:4] = -Mi @ B @ M @ np.diag(k)
    A[2:4, 4:6] = np.eye(2)
    L = Mi @ B @ np.asarray(X, dtype=float)
    A[4:6, 0:2] = -L @ np.diag(c * np.asarray(beta, dtype=float))
    A[4:6, 2:4] = -L
    return A
