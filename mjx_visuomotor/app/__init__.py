"""The application layer: run folders and the drivers that fill them, between `learn` (algorithms) and the
command line. `runs` (the run-folder contract: config, lock, resume, metrics files), `baseline` (train-baseline's
run and `BaselineRun`, the typed finished run every later stage loads and scores through), `meta_train`,
`adaptation` (every adaptation arm), `evaluation`, `study` (the paper's Figure 2 end to end, and its report).

Imports `learn` and below; `presets`, `commands` and `cli` import it, nothing here imports them.
"""
