"""The whole study in one document, every stage's tables and figures in the paper's order.

:func:`e2e_scale.report.document.write` turns a :class:`~e2e_scale.study.Study` (every artifact of one
composed config, found through the store) into a :class:`~e2e_scale.markdown.Doc` and the figures it shows
under ``<out>/figures/``: the protocol table (where this config departs from the paper's,
:mod:`e2e_scale.protocol`), dataset and ODD (Figure 2, ODD per split, speed and action-distance
histograms), schedules (Figure 3), open-loop FDE per rung against the constant-velocity baseline, scaling
curves per action type and backbone (Figure 1), fit-laws' selection, Tables 1-3, extrapolation, number of
points, model size and cameras, closed-loop MDBF against hours, then the hardware and wall time of every
stage. The ``report`` stage (:mod:`e2e_scale.report.stage`) writes it as ``report.md`` and ``report.html``;
the last section (hardware, wall time, build date) is the only one that changes between identical runs.

The package sits above the stages and :mod:`e2e_scale.study`: it reads the study through them, and nothing
below imports it. This file imports nothing, so registering the report stage (``e2e-scale --help``) does not
load the sections' libraries.
"""
