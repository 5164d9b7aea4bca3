"""The study built on the engine: sweeps on Dask, reference phases, figures, renders, movies, status,
benchmarks and the one-command reproduction of the whole study."""
