"""Statistics used by the fits: censored likelihoods and interval estimates (numpy/scipy only)."""
