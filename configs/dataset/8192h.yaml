# Training rung of 8192h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 8192h     # rung name, as make-splits writes it; must be on the composed ladder
hours: 8192     # nominal training hours of the rung [h]
