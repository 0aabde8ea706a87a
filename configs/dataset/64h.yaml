# Training rung of 64h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 64h       # rung name, as make-splits writes it; must be on the composed ladder
hours: 64       # nominal training hours of the rung [h]
