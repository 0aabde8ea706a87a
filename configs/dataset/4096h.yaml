# Training rung of 4096h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 4096h     # rung name, as make-splits writes it; must be on the composed ladder
hours: 4096     # nominal training hours of the rung [h]
