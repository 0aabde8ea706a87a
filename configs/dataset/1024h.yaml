# Training rung of 1024h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 1024h     # rung name, as make-splits writes it; must be on the composed ladder
hours: 1024     # nominal training hours of the rung [h]
