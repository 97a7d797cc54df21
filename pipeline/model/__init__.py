"""The pure model (numpy/scipy only): theory, statistics, flow laws, fits, forecasts, design, synthetic records."""
