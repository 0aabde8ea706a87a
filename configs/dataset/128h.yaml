# Training rung of 128h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 128h      # rung name, as make-splits writes it; must be on the composed ladder
hours: 128      # nominal training hours of the rung [h]
