# Training rung of 32h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 32h       # rung name, as make-splits writes it; must be on the composed ladder
hours: 32       # nominal training hours of the rung [h]
