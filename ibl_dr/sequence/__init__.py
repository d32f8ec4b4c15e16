"""Image sequences under changing light: the folder format and its generator, the replay, the
demo's report."""
