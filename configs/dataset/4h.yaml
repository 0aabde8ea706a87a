# Training rung of 4h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 4h        # rung name, as make-splits writes it; must be on the composed ladder
hours: 4        # nominal training hours of the rung [h]
