"""dar-tune: Optuna tuning of alpha and the gains of any controller (docs/tuning.md).

Modules: :mod:`.space` (search spaces, config/tune_spaces.yaml),
:mod:`.scenarios` (the paper's and random fault scenarios), :mod:`.objective`
(the cost), :mod:`.study` (storage, worker processes, budget), :mod:`.runner`
(the flow and result files), :mod:`.report`, :mod:`.cli`.
"""
