"""`bpc sweep`: a program checked and run over a grid of consts and a set of models, on local processes
or a Ray cluster, into one table and its figures (docs/sweep.md).

Modules: :mod:`.grid` (the `--grid` options and their product), :mod:`.work` (what a worker does: one
check, one run), :mod:`.backend` (local processes, Ray; a dead worker's task sent again),
:mod:`.folder` (the `--out` folder: identity, verdicts, one `bpc run` folder per run, --resume),
:mod:`.table` (the tidy table: CSV, Parquet), :mod:`.figures` (heat maps, the Pareto plot) and
:mod:`.body` (the command's body).
"""
