# Training rung of 1h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 1h        # rung name, as make-splits writes it; must be on the composed ladder
hours: 1        # nominal training hours of the rung [h]
