"""Output: rendering, movies, series and state files, run directories."""
