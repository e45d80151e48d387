"""Readings of the adaptation law (54) of Tuan & Ha (2024).

Eq. 54 as printed is an identity between two scalars,

    s^T D^{alpha-2} M^{-1} (U - Û) = -(U - Û)^T Upsilon (U̇ - Û̇),

not an update law. What it asks of Û̇ depends on how the operator
D^{alpha-2} is moved off ``s``. The readings we implement, by name:

``derivative_integral`` (default; a DEVIATION from the paper's letter)
    Û̇ = Upsilon^{-1} M^{-1} (D^{2-alpha} s + c beta s), c = ``integral_gain``
    (1 by default; c = 2 already diverges for scheme 2 at alpha = 0.8). The ``derivative`` reading plus an integral term: the
    only reading stable for both schemes under the paper's faults
    (docs/ablation.md).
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
    Û = 0: the robust schemes (22) and (36).

The signal the law integrates is chosen here; the controller integrates it.
"""
from __future__ import annotations

READINGS = ("derivative", "derivative_integral", "literal", "literal_integral", "none")
DEFAULT_READING = "derivative_integral"


def check_reading(name: str) -> str:
    from .errors import DomainError

    if name not in READINGS:
        raise DomainError(f"adaptation = {name!r} is unknown; allowed {list(READINGS)}")
    return name
