# Training rung of 16h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 16h       # rung name, as make-splits writes it; must be on the composed ladder
hours: 16       # nominal training hours of the rung [h]
