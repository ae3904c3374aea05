"""Analysis of finished runs: statistics and figures that read run files only."""
