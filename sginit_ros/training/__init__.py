"""Training the priors without labels: view-synthesis losses, triplet datasets, zero-shot
guidance, the trainer and the short adaptation `sginit run --adapt-priors` runs."""
