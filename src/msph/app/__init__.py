"""The application around the solver: running a case (the run loop, its files, progress and
signals), the command line, the benchmarks and the verification cases."""
