"""Fractional operators of Tuan & Ha (2024), Sec. 2: Caputo derivatives,
Riemann-Liouville integrals and the Mittag-Leffler function (eq. 1-3).

Two forms of each operator:

* batch functions over uniform samples ``x[k] = x(k dt)`` from ``t = 0``
  (:func:`caputo_derivative`, :func:`fractional_integral`), for analysis and
  tests;
* streaming banks with explicit state and O(1) work per tick
  (:class:`CaputoBank`, :class:`FractionalIntegralBank`), for the controller
  and the plant: C channels, one (C x K+1) state array (K SOE histories and
  the last interval), ``step()`` the only mutator, ``reset()`` back to the
  initial state.

Both use the fast L1 / product-trapezoid schemes with a sum-of-exponentials
(SOE) history (Jiang et al. 2017); the batch functions run the same
recurrences with :func:`scipy.signal.lfilter`, so they agree with the banks
to rounding. :class:`FullMemoryGL` is the plain O(N)-per-tick Grünwald-Letnikov
reference. Method, accuracy and cost figures: ``docs/numerics.md``.

Conventions: Caputo derivatives with lower limit 0 (``D^r c = 0``); fractional
integrals are Riemann-Liouville with lower limit 0; the output at t = 0 is 0.

Bad input (an order outside its range, ``dt <= 0``, NaN/Inf, a wrong shape)
raises :class:`~dar_control.errors.DomainError` or
:class:`~dar_control.errors.DimensionError` naming the argument.

Modules: :mod:`.soe` (the kernel fit), :mod:`.banks` (streaming),
:mod:`.batch`, :mod:`.gl` (the reference), :mod:`.special` (Mittag-Leffler),
``_checks`` (defaults and argument checks). Every public name is importable
from this package.

References
----------
.. [1] L. A. Tuan, Q. P. Ha, "Adaptive fractional-order integral fast terminal
   sliding mode and fault-tolerant control of dual-arm robots", Robotica 42
   (2024) 1476-1499, doi:10.1017/S0263574724000328; Sec. 2, eq. 1-3.
.. [2] S. Jiang, J. Zhang, Q. Zhang, Z. Zhang, "Fast evaluation of the Caputo
   fractional derivative and its applications to fractional diffusion
   equations", Commun. Comput. Phys. 21 (2017) 650-678, arXiv:1511.03453.
.. [3] R. Garrappa, "Numerical evaluation of two and three parameter
   Mittag-Leffler functions", SIAM J. Numer. Anal. 53 (2015) 1350-1369.
.. [4] R. Garrappa, "Numerical solution of fractional differential equations:
   a survey and a software tutorial", Mathematics 6 (2018) 16.
"""
from __future__ import annotations

from ._checks import DEFAULT_HORIZON, DEFAULT_TOL, DT_MIN_FRACTION, FloatArray  # noqa: F401  (public settings)
from .banks import CaputoBank, FractionalIntegralBank
from .batch import caputo_derivative, fractional_integral
from .gl import FullMemoryGL
from .soe import SoeKernel, sum_of_exponentials
from .special import mittag_leffler

__all__ = [
    "SoeKernel", "sum_of_exponentials", "mittag_leffler",
    "caputo_derivative", "fractional_integral",
    "CaputoBank", "FractionalIntegralBank", "FullMemoryGL",
]
