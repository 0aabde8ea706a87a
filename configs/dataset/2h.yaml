# Training rung of 2h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 2h        # rung name, as make-splits writes it; must be on the composed ladder
hours: 2        # nominal training hours of the rung [h]
