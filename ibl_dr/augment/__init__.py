"""One augmented frame end to end (estimate → relight basis → probes → render → composite) and the
effect planner."""
