# Training rung of 0.0625h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 0.0625h   # rung name, as make-splits writes it; must be on the composed ladder
hours: 0.0625   # nominal training hours of the rung [h]
