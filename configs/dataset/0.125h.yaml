# Training rung of 0.125h of the cumulative ladder (`e2e-scale make-splits`); later stages train on it.
name: 0.125h    # rung name, as make-splits writes it; must be on the composed ladder
hours: 0.125    # nominal training hours of the rung [h]
