"""Baseline controllers on the same plant, limit and tick interface as
AIFO-FTSMC (issue 14): ``pd-ctc``, ``smc``, ``asmc`` (:mod:`.ctc`),
``rbf-smc`` (:mod:`.rbf`) and ``itsmc`` (:mod:`.itsmc`). Build them by name
through :mod:`dar_control.registry`; equations in docs/controllers.md."""
from ._common import BaselineConfig, BaselineController
from .ctc import AdaptiveGainSmc, AsmcGains, PdCtc, PdCtcGains, Smc, SmcGains
from .itsmc import IntegerOrderBank, Itsmc, ItsmcConfig
from .rbf import RbfSmc, RbfSmcGains

__all__ = ["AdaptiveGainSmc", "AsmcGains", "BaselineConfig", "BaselineController", "IntegerOrderBank", "Itsmc",
           "ItsmcConfig", "PdCtc", "PdCtcGains", "RbfSmc", "RbfSmcGains", "Smc", "SmcGains"]
