"""The paper's protocol (§5.2) and every analysis of §6.2 and appendices C-E, on curves in memory.

One module per step: :mod:`.selection` (fit the first 6 rungs, score the next 2), :mod:`.holdout`
(Table 1), :mod:`.table2`, :mod:`.metrics` (Table 3), :mod:`.extrapolation`, :mod:`.points` (appendix
Table 4), :mod:`.model_size`, :mod:`.cameras`, :mod:`.comparison`; :mod:`.runner` holds their shared state
and :mod:`.protocol` runs them in order. Rungs are indexed by the ladder's hours, never by position in a
curve, so a missing run is named instead of shifting the protocol to other sizes.
"""

from e2e_scale.laws.analyses.protocol import TABLES, run_protocol
from e2e_scale.laws.analyses.runner import PARAM_ORDER, Analysis, Runner, group_label
from e2e_scale.laws.analyses.selection import choose, rule_text
from e2e_scale.laws.settings import BootstrapSpec, ProtocolSettings

__all__ = [
    "PARAM_ORDER",
    "TABLES",
    "Analysis",
    "BootstrapSpec",
    "ProtocolSettings",
    "Runner",
    "choose",
    "group_label",
    "rule_text",
    "run_protocol",
]
