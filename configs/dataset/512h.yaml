# Training rung of 512h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 512h      # rung name, as make-splits writes it; must be on the composed ladder
hours: 512      # nominal training hours of the rung [h]
