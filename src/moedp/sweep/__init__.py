"""`moedp sweep`: grids of training + evaluation runs on Ray Tune. `grid` is what a sweep is and
where its runs live, `cell` brings one cell to done, `tune` runs the cells (or the --auto-moe
search) as Tune trials, `auto_moe` is that search's space, rungs and best.set file."""
