# Training rung of 8h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 8h        # rung name, as make-splits writes it; must be on the composed ladder
hours: 8        # nominal training hours of the rung [h]
