"""`moedp sweep`: grids of training + evaluation runs on Ray Tune. `grid` is what a sweep is and
where its runs live, `cell` brings one cell to done, `tune` runs the cells as Tune trials."""
