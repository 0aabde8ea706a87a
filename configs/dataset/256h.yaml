# Training rung of 256h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 256h      # rung name, as make-splits writes it; must be on the composed ladder
hours: 256      # nominal training hours of the rung [h]
