"""The fall hazard in one home: budget, crossing tables and intervals, the learned model, the rule.

- :mod:`~panos.hazard.intervals`: the Wilson interval of every fall figure.
- :mod:`~panos.hazard.crossings`: per-crossing tables (terrain × speed × payload), one
  :class:`~panos.hazard.crossings.HazardCell`, from run records, run metrics or bags.
- :mod:`~panos.hazard.evidence`: the references' per-crossing hazard from such a table (Jeffreys
  posterior pooled upwards; the old isotonic rule for comparison).
- the visual contexts it is keyed by (pooled tokens, their standardised PCA, k-means) are the
  dataset's: :mod:`panos.data.contexts`.
- :mod:`~panos.hazard.model`: the learned hazard per metre ``λ(context, v, payload)`` and its fit
  (``HazardConfig`` holds the one budget setting, ``fall_budget``, and the price ``fall_cost_s``).
- :mod:`~panos.hazard.rule`: the decision rule, least ``time + C·falls``, and the price a budget
  implies; :mod:`~panos.hazard.speeds` applies it to ``λ`` (the learned targets) and the references
  apply it per patch.
- :mod:`~panos.hazard.fit`: a training run's payload estimator, hazard and targets, and their report.
- :mod:`~panos.hazard.online`: the hazard along a run as it is driven (``predicted_fall_prob``).

What the numbers mean on the benchmark's data: docs/model.md (learned targets) and
docs/evaluation.md (references).
"""
