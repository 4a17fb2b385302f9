"""The study: `reproduce` (the paper's Figure 2 end to end: baseline, meta-training, the arms over an episode grid
and seeds) and `report` (its tables, figure and report.md, read from the run's own files)."""
