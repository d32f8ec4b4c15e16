"""The test world and its scoring: skies, synthetic frames, references by differential rendering,
metrics, lighting states, the frame score."""
