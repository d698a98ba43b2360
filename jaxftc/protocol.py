"""The isolation protocol's windows (reference §6), shared by the Monte Carlo studies and the
tuning losses.

A fault's decision statistic is the mean ``|r_j|`` of each residual channel over the
decision window ``[onset + a, onset + b)`` s, :data:`DECISION_WINDOW`; the studies' threshold
of a channel is its largest ``|r_j|`` after the first :data:`TRANSIENT` seconds of a
fault-free run.
"""

from __future__ import annotations

#: (a, b) s after the onset: the decision window [onset + a, onset + b) (reference §6)
DECISION_WINDOW: tuple[float, float] = (5.0, 15.0)
#: s ignored at the start of a fault-free run when setting thresholds (reference §6)
TRANSIENT = 10.0
